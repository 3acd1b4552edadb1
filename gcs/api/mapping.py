"""The seam between a mission (planner.formats.mission) and its probability map (estimator).

Builds the estimator's grid, obstacles, sensor and prior from the mission file v1
(docs/formats.md#mission-file-v1, docs/maths.md#grid-and-priors), and converts API scans (compass degrees) to the
estimator's :class:`~estimator.map.Scan` (psi radians CCW from +x).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from estimator import priors
from estimator.map import ProbabilityMap, Scan
from planner import Mission, UnknownTarget, build_context


def new_map(mission: Mission) -> ProbabilityMap:
    """The mission's map before any scan: its prior, moving-target prediction for ``unknown``.

    The grid, obstacles, camera and prior are the planner's own (``planner.program.context``), so
    the map the service updates is the map the plan was optimised on. A mission without a
    target starts from a uniform prior.
    """
    ctx = build_context(mission)
    prior = ctx.prior if ctx.prior is not None else priors.uniform(ctx.grid, ctx.free)
    speed = mission.target.speed_max_m_s if isinstance(mission.target, UnknownTarget) else None
    return ProbabilityMap.from_prior(
        ctx.grid, prior, sensor=ctx.sensor, obstacles=ctx.obstacles, target_speed_max_m_s=speed,
    )


def to_scan(*, time_s: float, position_m: tuple[float, float], heading_deg: float,
            detections_m: list[Any]) -> Scan:
    """An estimator Scan from the API's units (compass heading -> psi = radians(90 - heading))."""
    det = np.asarray(detections_m, dtype=float).reshape(-1, 2)
    return Scan(time_s=time_s, vehicle_xy_m=np.asarray(position_m, dtype=float),
                psi_rad=math.radians(90.0 - heading_deg), detections_xy_m=det)
