"""From a mission to the numerical pieces the planner needs: grid, prior, sensor, obstacles."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from estimator import priors
from estimator.grid import Grid
from estimator.obstacles import Obstacles
from estimator.sensor import SensorModel
from planner.errors import PlannerError
from planner.formats.mission import (
    BetaAreaTarget,
    BetaTarget,
    GridTarget,
    KnownTarget,
    Mission,
    PolygonArea,
    UnknownTarget,
)

AREA_NODE_TOL = 0.05  # of a grid step: how far outside a polygon area a grid node still counts as in it


@dataclass(frozen=True)
class Context:
    """Everything derived once per mission (grid values ``(n, n)``, y rows)."""

    mission: Mission
    grid: Grid
    obstacles: Obstacles
    free: np.ndarray
    prior: np.ndarray | None
    sensor: SensorModel
    area: tuple[float, float, float, float]
    outside: tuple[np.ndarray, ...] = ()  # convex parts of the area's box outside a polygon area
    cache: dict[tuple[str, bytes], np.ndarray] = field(default_factory=dict, compare=False, repr=False)  # derived once per context (grid paths)

    @property
    def start(self) -> np.ndarray:
        return np.asarray(self.mission.start.position_m, dtype=float)

    @property
    def goal(self) -> np.ndarray | None:
        g = self.mission.goal
        return None if g is None else np.asarray(g.position_m, dtype=float)

    def target_prior(self) -> np.ndarray:
        """The prior ``(n, n)``, for what needs a target (the detection objective, its seeds)."""
        if self.prior is None:
            raise PlannerError("the mission has no target: detection needs a prior")
        return self.prior

    def weighted_cells(self, *, prune: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Cells with prior mass ``(c, 2)`` and their masses ``(c,)``.

        ``prune`` drops the cells lighter than ``prune * max``: the solver's
        objective then differs from J by at most their total mass (the
        planner reports J on every cell).
        """
        if self.prior is None:
            return np.zeros((0, 2)), np.zeros(0)
        flat = self.prior.ravel()
        keep = flat > max(prune * float(flat.max()), 0.0)
        return self.grid.cells_xy[keep], flat[keep]


def build_context(mission: Mission) -> Context:
    a = mission.area
    grid = Grid(a.x_min_m, a.x_max_m, a.y_min_m, a.y_max_m, mission.planner.grid_points)
    obstacles = Obstacles(circles=mission.circles(), polygons=mission.polygons())
    free = obstacles.free_mask(grid)
    if isinstance(a, PolygonArea):
        # cells outside the polygon or in a hole are not searched; a node within 5 % of a grid
        # step counts as in (an imported edge along the box is straight only to the projection)
        step = min(a.x_max_m - a.x_min_m, a.y_max_m - a.y_min_m) / (mission.planner.grid_points - 1)
        free = free & a.contains_points(grid.cells_xy, tol_m=AREA_NODE_TOL * step).reshape(grid.shape)
    s = mission.sensor
    sensor = SensorModel.from_degrees(
        fov_deg=s.fov_deg, range_min_m=s.range_min_m, range_max_m=s.range_max_m,
        shape_alpha=s.shape_alpha, false_alarm_ratio=s.false_alarm_ratio,
    )
    return Context(
        mission=mission, grid=grid, obstacles=obstacles, free=free,
        prior=build_prior(mission, grid, free), sensor=sensor,
        area=(a.x_min_m, a.x_max_m, a.y_min_m, a.y_max_m), outside=mission.area_outside(),
    )


def build_prior(mission: Mission, grid: Grid, free: np.ndarray) -> np.ndarray | None:
    """The normalised prior map ``(n, n)`` of the mission's target (docs/formats.md#targets)."""
    t = mission.target
    if t is None:
        return None
    if isinstance(t, KnownTarget):
        return priors.known(grid, free, position_m=t.position_m)
    if isinstance(t, BetaTarget):
        return priors.beta(grid, free, center_m=t.center_m, extent_m=t.extent_m, alpha=t.alpha)
    if isinstance(t, BetaAreaTarget):
        return priors.beta_area(grid, free, mode_m=t.mode_m, alpha=t.alpha)
    if isinstance(t, UnknownTarget):
        return priors.uniform(grid, free)
    if isinstance(t, GridTarget):
        return priors.from_values(grid, free, values=t.values)
    raise TypeError(f"unknown target kind {type(t).__name__}")
