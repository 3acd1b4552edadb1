"""The map a search plans on: where the target is, given that it has not been detected yet.

The live map (:class:`estimator.map.ProbabilityMap`) is the posterior of the
target's cell given every scan. A detection raises it ten-fold at the detected
cell (``p_D / p_F`` with ``p_F = 0.1 p_D``), so a plan optimised on it flies
back to look again: it confirms detections. A search is judged by its *first*
true detection, though. Once the target has been detected the search has
succeeded whatever it flies next, so the rest of the flight only matters in
the runs where it has not, and there the target is distributed as

    u(j) ∝ P(target in j, no true detection so far | scans)

With the camera model of thesis figure 4.1 (a cell in view reports a
detection with ``p_D`` if it holds the target, ``p_F`` otherwise), a frame
multiplies ``u`` on the cells in view by ``(1 - p_D) / (1 - p_F)`` where
nothing was reported and by 0 where a detection was reported (had the target
been there, that was its detection); cells out of view keep their value. The
false detections elsewhere have the same likelihood wherever the target is,
so they drop out: ``u`` does not chase them. A moving target is predicted
between frames by the live map's own random walk (eq. 4.11, one step every
``dx / v_max``). ``u`` is kept normalised; :attr:`UndetectedMap.flat` is what
a replan's J is computed on (``planner.replanning.adaptive``).

Shapes: maps are flat ``(N,)``, ``N = n * n``, in the grid's flat order.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

from estimator import motion
from estimator.correction import footprints
from estimator.errors import ScanError
from estimator.grid import Grid
from estimator.obstacles import Obstacles
from estimator.scan import Scan
from estimator.sensor import SensorModel


def undetected_factors(p_d: np.ndarray, p_f: np.ndarray, detected: np.ndarray) -> np.ndarray:
    """Factors ``(v,)`` on the cells in view: ``(1 - p_D) / (1 - p_F)`` where nothing was seen, 0 where something was.

    ``p_F = 1`` (every cell always reports) leaves a no-detection impossible
    off the target: the factor is then ``1 - p_D``, the miss probability alone.
    """
    miss_f = 1.0 - p_f
    ratio = np.divide(1.0 - p_d, miss_f, out=1.0 - p_d, where=miss_f > 0.0)
    return np.where(detected, 0.0, ratio)


class UndetectedMap:
    """Where the target is given no true detection so far: a flat map ``(N,)`` summing to 1.

    Built from a prior (or a live map's values) at ``time_s``; fed the same
    scans as the live map, in time order. ``target_speed_max_m_s`` None is a
    fixed target. ``p_detect`` / ``p_false`` are the live map's constant
    overrides of ``p_D = r``, ``p_F = ratio * p_D`` (None: the sensor's).
    """

    def __init__(
        self,
        grid: Grid,
        prior: np.ndarray,
        *,
        sensor: SensorModel,
        obstacles: Obstacles,
        target_speed_max_m_s: float | None = None,
        p_detect: float | None = None,
        p_false: float | None = None,
        time_s: float = 0.0,
    ) -> None:
        flat = np.array(prior, dtype=float).reshape(-1)
        if flat.size != grid.size or not np.isfinite(flat).all() or np.any(flat < 0) or not flat.sum() > 0:
            raise ScanError(f"an undetected map needs a finite non-negative prior of {grid.size} cells with mass")
        self.grid, self.sensor, self.obstacles = grid, sensor, obstacles
        self.speed = target_speed_max_m_s
        self.p_detect, self.p_false = p_detect, p_false
        self.time_s = float(time_s)
        self._flat = flat / flat.sum()
        self._operator: sp.csr_matrix | None = None

    @property
    def flat(self) -> np.ndarray:
        """The map ``(N,)``, a read-only copy."""
        out = self._flat.copy()
        out.setflags(write=False)
        return out

    def advance_to(self, time_s: float) -> int:
        """Predict a moving target up to mission time ``time_s`` (not before the map's clock); returns the steps."""
        if not math.isfinite(time_s) or time_s < self.time_s:
            raise ScanError(f"cannot advance an undetected map at t = {self.time_s} s to {time_s!r} s")
        steps = 0
        if self.speed is not None:
            steps = motion.steps_between(self.time_s, time_s, dx_m=min(self.grid.dx_m, self.grid.dy_m),
                                         speed_max_m_s=self.speed)
            if steps:
                if self._operator is None:
                    self._operator = motion.transition_matrix(self.obstacles.free_mask(self.grid))
                stepped = motion.apply(self._operator, self._flat, steps=steps)
                self._flat = stepped / stepped.sum()
        self.time_s = float(time_s)
        return steps

    def assimilate(self, scan: Scan) -> None:
        """Predict up to ``scan.time_s``, then apply the frame's factors. Nothing changes if the scan is bad."""
        det = self.grid.cell_index(scan.detections_xy_m)
        if np.any(det < 0):
            raise ScanError("a detection is outside the grid")
        if scan.time_s < self.time_s:
            raise ScanError(f"scan at t = {scan.time_s} s is older than the undetected map (t = {self.time_s} s)")
        self.advance_to(scan.time_s)
        fp = footprints(self.sensor, self.obstacles, self.grid, scan.vehicle_xy_m[None, :],
                        np.array([scan.psi_rad]), p_detect=self.p_detect, p_false=self.p_false)[0]
        detected = np.zeros(self.grid.size, dtype=bool)
        detected[det] = True
        updated = self._flat.copy()
        updated[fp.cells] *= undetected_factors(fp.p_d, fp.p_f, detected[fp.cells])
        total = float(updated.sum())
        if total > 0.0:  # else every cell with mass was seen with p_D = 1 or reported: keep the map (as the live map)
            self._flat = updated / total
