"""The plan's detection over time: one function for every consumer (the CLI, the demo, tests).

With the K time samples ``t_k`` of J (docs/maths.md#objective), the exposure of
cell ``j`` up to ``t_k`` is ``dt * sum_{i <= k} r(x(t_i), psi(t_i), cell_j)``,
occlusion by obstacles included, and J at ``t_f`` uses every sample.
"""

from __future__ import annotations

import numpy as np

from estimator.obstacles import Obstacles
from estimator.sensor import SensorModel
from planner.curves.trajectory import CompositeTrajectory, Trajectory


def exposure_by_time(
    trajectory: Trajectory | CompositeTrajectory, times_s: np.ndarray, *, sensor: SensorModel, obstacles: Obstacles, cells_xy: np.ndarray,
    start_psi_rad: float | None = None,
) -> np.ndarray:
    """Cumulative exposure ``(K, c)`` of every cell up to each of the uniform ``times_s`` ``(K,)``.

    ``trajectory`` is any plan curve (``position`` and ``heading_psi`` at times:
    a single or a composite trajectory); ``start_psi_rad`` is the heading at
    ``t = 0`` when the mission gives one (a standing vehicle has no velocity
    heading). The miss probability of a prior ``f`` is
    ``np.exp(-exposure) @ f`` and the detection probability of a cell by
    ``t_f`` is ``1 - np.exp(-exposure[-1])``.
    """
    times = np.asarray(times_s, dtype=float)
    if times.ndim != 1 or len(times) < 2:
        raise ValueError(f"times_s must hold at least 2 uniform samples, got shape {times.shape}")
    poses = trajectory.position(times)
    psi = trajectory.heading_psi(times)
    if start_psi_rad is not None:
        psi[0] = start_psi_rad
    cells = np.asarray(cells_xy, dtype=float)
    rate = sensor.rate(poses, psi, cells, visible=~obstacles.blocks(poses, cells) if not obstacles.empty else None)
    return (times[1] - times[0]) * np.cumsum(rate, axis=0)
