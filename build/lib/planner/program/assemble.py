"""What the planner builds from a mission for one degree: objectives, hull degree, and the readable limits check.

Shared by the single-curve ladder (:mod:`planner.planning.ladder`) and composite plans
(:mod:`planner.planning.composite_plan`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from planner.curves.certify import Bounds, certify
from planner.formats.mission import Mission
from planner.program.context import Context
from planner.program.objective import DetectionObjective, LengthObjective, NoObjective, Objective
from planner.program.solver import Outcome, Program

GRID_PATH_CELLS = 256  # above this many weighted cells the objective searches pairs on the grid
PRUNE = 1e-4  # cells lighter than this fraction of the heaviest are left out of the solver's J


@dataclass(frozen=True)
class Candidate:
    """One solved and certified trajectory."""

    degree: int
    guess: str
    cpts: np.ndarray
    duration_s: float
    objective: float
    cost: float
    bounds: Bounds
    violations: list[str]
    outcome: Outcome
    fractions: tuple[float, ...] = (1.0,)  # segment durations / t_f; ``cpts`` stacks every segment's

    @property
    def segments(self) -> int:
        return len(self.fractions)

    @property
    def feasible(self) -> bool:
        return not self.violations


def hull_degree(mission: Mission, n: int) -> int:
    """The hull degree the certificate and the speed rows use for a degree-n curve."""
    e = mission.planner.elevation_degree
    return max(e, 2 * n - 2) if e else 2 * n - 2


def objective_for(
    ctx: Context, n: int, *, stage: str, sample_bases: tuple[np.ndarray, np.ndarray] | None = None,
) -> Objective:
    """The objective for ``stage``: ``final`` (the solver's), ``report`` (J on every cell) or ``odo`` (wide footprint)."""
    m = ctx.mission
    kind = m.planner.objective
    if kind == "length":
        return LengthObjective(degree=n)
    if kind != "detection":
        return NoObjective(degree=n)
    cells, weights = ctx.weighted_cells(prune=PRUNE if stage != "report" else 0.0)
    radius = None
    if stage == "odo":  # the wide virtual footprint is smooth: coarse cells carry the same pull
        diagonal = math.hypot(ctx.area[1] - ctx.area[0], ctx.area[3] - ctx.area[2])
        cells, weights = coarsen(cells, weights, block_m=0.1 * diagonal)
        radius = 0.5 * diagonal
    grid = None
    if radius is None and len(weights) > GRID_PATH_CELLS:
        # many weighted cells: search pose/cell pairs on the whole grid by window instead
        grid, cells = ctx.grid, ctx.grid.cells_xy
        flat = ctx.target_prior().ravel()
        weights = np.where(flat > (PRUNE * float(flat.max()) if stage != "report" else 0.0), flat, 0.0)
    return DetectionObjective(
        degree=n, time_samples=m.planner.time_samples, sensor=ctx.sensor, obstacles=ctx.obstacles,
        cells_xy=cells, weights=weights, start_psi_rad=m.start_psi_rad, virtual_radius_m=radius, grid=grid,
        sample_bases=sample_bases,
    )


def coarsen(cells: np.ndarray, weights: np.ndarray, *, block_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Merge cells into square blocks: mass-weighted centroids ``(b, 2)`` and summed masses ``(b,)``."""
    if len(cells) == 0:
        return cells, weights
    keys = np.floor((cells - cells.min(axis=0)) / block_m).astype(np.int64)
    _, block = np.unique(keys, axis=0, return_inverse=True)
    block = block.ravel()
    mass = np.bincount(block, weights=weights)
    cx = np.bincount(block, weights=weights * cells[:, 0]) / mass
    cy = np.bincount(block, weights=weights * cells[:, 1]) / mass
    return np.stack([cx, cy], axis=1), mass


def objective_scale(ctx: Context) -> float:
    if ctx.mission.planner.objective != "length":
        return 1.0
    end = ctx.goal if ctx.goal is not None else ctx.start + 1.0
    return 1.0 / max(float(np.linalg.norm(end - ctx.start)), 1.0)


def wide_prior(ctx: Context) -> bool:
    """True when the prior spreads over more cells than the camera sees at once (sweeping pays)."""
    if ctx.prior is None:
        return False
    p = ctx.prior.ravel()
    effective_cells = 1.0 / max(float(p @ p), 1e-300)  # inverse participation ratio
    footprint_cells = 0.5 * ctx.sensor.fov_rad * ctx.sensor.range_max_m**2 / (ctx.grid.dx_m * ctx.grid.dy_m)
    return effective_cells > 4.0 * footprint_cells


def violations(m: Mission, b: Bounds) -> list[str]:
    """Which limits the certified bounds fail, as readable sentences (empty when feasible)."""
    lim = m.limits
    rel = 1e-9
    out = []
    if b.speed_max_m_s > lim.v_max_m_s * (1 + rel):
        out.append(f"speed up to {b.speed_max_m_s:.3f} m/s exceeds v_max {lim.v_max_m_s} m/s")
    if b.speed_min_m_s < lim.v_min_m_s * (1 - rel):
        out.append(f"speed down to {b.speed_min_m_s:.3f} m/s is below v_min {lim.v_min_m_s} m/s")
    omega_max = math.radians(lim.turn_rate_max_deg_s)
    if b.turn_rate_max_rad_s is not None and b.turn_rate_max_rad_s > omega_max * (1 + rel):
        shown = "unbounded" if not math.isfinite(b.turn_rate_max_rad_s) else f"up to {math.degrees(b.turn_rate_max_rad_s):.2f} deg/s"
        out.append(f"turn rate {shown} exceeds {lim.turn_rate_max_deg_s} deg/s")
    if b.clearance_min_m is not None and b.clearance_min_m < m.safety_distance_m * (1 - rel) - 1e-9:
        out.append(f"obstacle clearance {b.clearance_min_m:.3f} m is below safety_distance_m {m.safety_distance_m} m")
    if m.planner.keep_in_area and b.in_area is False:
        out.append("the curve may leave the area polygon (keep_in_area)" if b.area_clearance_min_m is not None
                   else "control points leave the area (keep_in_area)")
    return out


def stopped(should_stop: Callable[[], bool] | None) -> bool:
    """True when the caller's cancellation callback asks the planner to stop."""
    return should_stop is not None and should_stop()


def candidate(ctx: Context, n: int, label: str, program: Program, out: Outcome) -> Candidate:
    """Certify one solver outcome and score it: J on every cell, cost with the duration weight."""
    m = ctx.mission
    cpts, tf = program.split(out.z)
    bounds = certify(
        cpts, tf, hull_degree=hull_degree(m, n), circles=m.circles(), polygons=m.polygons(),
        area=ctx.area, outside=ctx.outside,
    )
    objective = float(program.objective.value(cpts, tf))
    if m.planner.objective == "detection":  # report J on every cell, not the pruned set
        objective = float(objective_for(ctx, n, stage="report").value(cpts, tf))
    cost = objective + program.duration_weight * tf * program.layout.free_duration
    return Candidate(n, label, cpts, tf, objective, cost, bounds, violations(m, bounds), out)
