"""The seam between a mission (planner.mission) and its probability map (estimator).

Builds the estimator's grid, obstacles, sensor and prior from the mission file v1
(DESIGN.md "Mission file", "Grid"), and converts API scans (compass degrees) to the
estimator's :class:`~estimator.map.Scan` (psi radians CCW from +x).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from estimator import Grid, Obstacles, SensorModel, priors
from estimator.map import ProbabilityMap, Scan
from planner.mission import (
    BetaAreaTarget,
    BetaTarget,
    GridTarget,
    KnownTarget,
    Mission,
    UnknownTarget,
)


def mission_grid(mission: Mission) -> Grid:
    a = mission.area
    return Grid(a.x_min_m, a.x_max_m, a.y_min_m, a.y_max_m, mission.planner.grid_points)


def mission_obstacles(mission: Mission) -> Obstacles:
    return Obstacles(circles=mission.circles(), polygons=mission.polygons())


def mission_sensor(mission: Mission) -> SensorModel:
    s = mission.sensor
    return SensorModel.from_degrees(
        fov_deg=s.fov_deg, range_min_m=s.range_min_m, range_max_m=s.range_max_m,
        shape_alpha=s.shape_alpha, false_alarm_ratio=s.false_alarm_ratio,
    )


def prior_map(mission: Mission, grid: Grid, free: np.ndarray) -> np.ndarray:
    """The normalised prior ``(n, n)`` of the mission's target (uniform when it has none)."""
    t = mission.target
    if isinstance(t, KnownTarget):
        return priors.known(grid, free, position_m=t.position_m)
    if isinstance(t, BetaTarget):
        return priors.beta(grid, free, center_m=t.center_m, extent_m=t.extent_m, alpha=t.alpha)
    if isinstance(t, BetaAreaTarget):
        return priors.beta_area(grid, free, mode_m=t.mode_m, alpha=t.alpha)
    if isinstance(t, GridTarget):
        return priors.from_values(grid, free, values=t.values)
    return priors.uniform(grid, free)  # UnknownTarget, or no target at all


def new_map(mission: Mission) -> ProbabilityMap:
    """The mission's map before any scan: its prior, moving-target prediction for ``unknown``."""
    grid = mission_grid(mission)
    obstacles = mission_obstacles(mission)
    speed = mission.target.speed_max_m_s if isinstance(mission.target, UnknownTarget) else None
    return ProbabilityMap.from_prior(
        grid, prior_map(mission, grid, obstacles.free_mask(grid)),
        sensor=mission_sensor(mission), obstacles=obstacles, target_speed_max_m_s=speed,
    )


def to_scan(*, time_s: float, position_m: tuple[float, float], heading_deg: float,
            detections_m: list[Any]) -> Scan:
    """An estimator Scan from the API's units (compass heading -> psi = radians(90 - heading))."""
    det = np.asarray(detections_m, dtype=float).reshape(-1, 2)
    return Scan(time_s=time_s, vehicle_xy_m=np.asarray(position_m, dtype=float),
                psi_rad=math.radians(90.0 - heading_deg), detections_xy_m=det)
