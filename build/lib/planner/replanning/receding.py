"""Receding-horizon replanning: a new certified curve from a point on the current plan.

A replan at mission time ``t_s`` (the *switch time*) replaces the rest of the
plan being flown by a new Bernstein curve over the horizon ``[t_s, t_end]``
(``t_end = min(t_s + horizon_s, t_f)``; ``horizon_s=None`` means to the
mission's end). The join is C1 by construction, not by a solver row: with
``T = t_end - t_s`` and degree ``n`` the first two control points are fixed,
``P_0 = x(t_s)`` and ``P_1 = x(t_s) + v(t_s) T / n`` (eq. 2.12: the velocity of
a BP at ``s = 0`` is ``n (P_1 - P_0) / T``). When the horizon reaches ``t_f``
and the mission has a goal, ``P_n`` is the goal.

The objective is J (thesis eq. 4.17) over the *current* map instead of the
prior, on time samples at the mission's own spacing ``t_f / (K - 1)``. The
solve is warm-started from the old plan over the same horizon (sampled and
fitted to degree ``n`` with the same fixed points: exact when the degrees
agree), is capped by ``max_evaluations`` and ``time_budget_s``, and the result
is certified (:func:`planner.curves.certify.certify`) before it may be used. It is
accepted only when certified feasible and its J is below the old plan's J on
the same map and horizon; otherwise the old plan stays.

By default J is the map's own frame-by-frame forecast of a miss
(:mod:`planner.program.frame_objective`) on the map given no detection yet
(:mod:`planner.replanning.searchmap`, chosen by :class:`planner.replanning.adaptive.AdaptiveSearch`),
and each replan also tries a short piece that rejoins the old plan with its
position and velocity and keeps the old plan's tail (``rejoin_s``): its J
covers the same remaining time, and the better certified one is taken. The
certificate is then the piece's; the tail is the old, certified plan's.
Settings: :mod:`planner.replanning.settings`; the pieces of one solve:
:mod:`planner.replanning.problem`.

Plans are seen through :class:`PlanCurve`, a small seam (position and
velocity at plan times ``(m,)`` -> ``(m, 2)``): a single-segment
``planner.curves.trajectory.Trajectory`` is one; a composite plan is another.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planner.curves.certify import Bounds
from planner.curves.trajectory import CompositeTrajectory, Trajectory
from planner.errors import ReplanError
from planner.program.context import Context
from planner.program.objective import DetectionObjective
from planner.program.solver import one_blas_thread
from planner.replanning.problem import (
    JoinLayout,
    build_program,
    fit_fixed,
    frame_objective_on_map,
    objective_on_map,
    rejoin_piece,
    solve_and_certify,
)
from planner.replanning.settings import (
    OBJECTIVES,
    PLAN_MAPS,
    PlanCurve,
    ReplanSettings,
)
from planner.replanning.window import polynomial_plan, replan_window

__all__ = ["OBJECTIVES", "PLAN_MAPS", "JoinLayout", "PlanCurve", "Replan", "ReplanError", "ReplanRecord",
           "ReplanSettings", "fit_fixed", "horizon_end_s", "replan"]


@dataclass(frozen=True)
class ReplanRecord:
    """One replan: why, when, J before (old plan) and after (new plan) on the same map, and its cost.

    ``accepted`` is True when the new plan replaced the old one; ``message``
    says why not otherwise. ``join_position_error_m`` and
    ``join_velocity_error_m_s`` are the measured gaps at the switch time
    between the old plan and the new one (rounding only when accepted).
    """

    time_s: float
    reason: str
    j_before: float
    j_after: float
    elapsed_s: float
    accepted: bool
    certified: bool
    message: str
    degree: int
    duration_s: float
    evaluations: int
    join_position_error_m: float
    join_velocity_error_m_s: float
    certificate: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class Replan:
    """Outcome of :func:`replan`: the new curve (plan time 0 is mission time ``start_s``) and its record."""

    trajectory: Trajectory | CompositeTrajectory  # a rejoining piece carries the old plan's tail
    start_s: float
    record: ReplanRecord

    @property
    def accepted(self) -> bool:
        return self.record.accepted


def horizon_end_s(t_s: float, *, duration_s: float, settings: ReplanSettings) -> float:
    """Mission time where a replan at ``t_s`` ends: ``min(t_s + horizon_s, duration_s)``."""
    if settings.horizon_s is None:
        return duration_s
    return min(t_s + settings.horizon_s, duration_s)


def replan(
    ctx: Context,
    map_flat: np.ndarray,
    current: PlanCurve,
    *,
    plan_start_s: float,
    switch_s: float,
    reason: str,
    settings: ReplanSettings,
) -> Replan:
    """Replan from ``current`` (flown since mission time ``plan_start_s``) at mission time ``switch_s``.

    ``map_flat`` ``(n * n,)``: the current target map (sums to 1). Returns the
    new curve and the record; the caller flies the new curve only when
    ``accepted`` (certified, lower J than the old plan on this map).
    """
    with one_blas_thread():
        return _replan(ctx, map_flat, current, plan_start_s=plan_start_s, switch_s=switch_s, reason=reason,
                       settings=settings)


def _replan(
    ctx: Context, map_flat: np.ndarray, current: PlanCurve, *, plan_start_s: float, switch_s: float, reason: str,
    settings: ReplanSettings,
) -> Replan:
    """:func:`replan` with BLAS single-threaded (its matrices are small: threads only add scheduling on 2 cores)."""
    started = time.perf_counter()
    mission = ctx.mission
    t_f = mission.nominal_duration_s
    weights = _check_map(ctx, map_flat)
    if not (math.isfinite(switch_s) and plan_start_s <= switch_s < t_f):
        raise ReplanError(f"switch time must be in [{plan_start_s}, {t_f}) s of the mission, got {switch_s}")
    # a window needs the plan as polynomial segments; a plan rebased on the vehicle's measured state (a flight
    # off its plan) is not, and gets the one-curve replan
    pieces = polynomial_plan(current) if settings.window_segments is not None and settings.horizon_s is None else None
    if pieces is not None:
        return _replan_window(ctx, weights, pieces, plan_start_s=plan_start_s, switch_s=switch_s, reason=reason,
                              settings=settings, started=started)
    t_end = horizon_end_s(switch_s, duration_s=t_f, settings=settings)
    horizon = t_end - switch_s
    n = settings.degree
    local = np.array([switch_s - plan_start_s])
    p0 = np.asarray(current.position(local), dtype=float)[0]
    v0 = np.asarray(current.velocity(local), dtype=float)[0]
    goal = ctx.goal if t_end >= t_f else None
    layout = JoinLayout(degree=n, start_m=p0, psi0_rad=None, goal_m=goal, free_duration=False,
                        second_m=p0 + v0 * horizon / n)
    k = max(5, round((mission.planner.time_samples - 1) * horizon / t_f) + 1)
    objective: DetectionObjective
    if settings.objective == "frames":
        objective = frame_objective_on_map(ctx, weights, degree=n, frame_times_s=switch_s + np.linspace(0.0, horizon, k))
    else:
        objective = objective_on_map(ctx, weights, degree=n, time_samples=k)
    program = build_program(ctx, layout, objective, horizon, settings)

    # the old plan over the same horizon: its J (the bar to beat) and the warm start
    t_old = (switch_s - plan_start_s) + np.linspace(0.0, horizon, k)
    old_xy = np.asarray(current.position(t_old), dtype=float)
    old_v = np.asarray(current.velocity(t_old), dtype=float)
    j_before = float(objective.value_of_poses(old_xy, np.arctan2(old_v[:, 1], old_v[:, 0]), horizon))
    warm = fit_fixed(old_xy, layout)
    deadline = started + settings.time_budget_s if settings.time_budget_s > 0 else None
    first = solve_and_certify(ctx, program, layout, warm, horizon, settings, deadline)
    out, cpts, failed, bounds, j_after = first.outcome, first.cpts, first.violations, first.bounds, first.objective
    new: Trajectory | CompositeTrajectory = Trajectory(cpts, horizon)
    rejoin_s = None
    piece = None
    if t_end >= t_f:  # the rejoining piece's J is over the rest of the mission: comparable only with J to t_f
        piece = rejoin_piece(ctx, weights, current, plan_start_s=plan_start_s, switch_s=switch_s,
                              settings=settings, p0=p0, v0=v0)
    if piece is not None and (deadline is None or time.perf_counter() < deadline):
        r_program = build_program(ctx, piece.layout, piece.objective, piece.horizon_s, settings)
        r_warm = fit_fixed(np.asarray(current.position((switch_s - plan_start_s) + np.linspace(
            0.0, piece.horizon_s, piece.objective.time_samples)), dtype=float), piece.layout)
        r = solve_and_certify(ctx, r_program, piece.layout, r_warm, piece.horizon_s, settings, deadline)
        evaluations = out.evaluations + r.outcome.evaluations
        if not r.violations and (failed or r.objective < j_after):  # certified, and better over the same remaining time
            out, cpts, failed, bounds, j_after = r.outcome, r.cpts, r.violations, r.bounds, r.objective
            new = CompositeTrajectory((Trajectory(cpts, piece.horizon_s), *piece.tail))
            rejoin_s = piece.rejoin_at_s
        out = dataclasses.replace(out, evaluations=evaluations)
    pos_err = float(np.linalg.norm(new.position(np.zeros(1))[0] - p0))
    vel_err = float(np.linalg.norm(new.velocity(np.zeros(1))[0] - v0))
    if failed:
        accepted, message = False, "not certified: " + "; ".join(failed)
    elif not j_after < j_before:
        accepted, message = False, f"no gain: J {j_after:.6f} is not below the old plan's {j_before:.6f}"
    else:
        accepted, message = True, f"certified; {out.status} ({out.message})"
        if rejoin_s is not None:
            message += f"; rejoins the plan at {rejoin_s:.2f} s"
    record = ReplanRecord(
        time_s=float(switch_s), reason=reason, j_before=j_before, j_after=j_after,
        elapsed_s=time.perf_counter() - started, accepted=accepted, certified=not failed, message=message,
        degree=n, duration_s=float(new.duration_s), evaluations=out.evaluations,
        join_position_error_m=pos_err, join_velocity_error_m_s=vel_err,
        certificate=_certificate(bounds, failed),
    )
    return Replan(new, float(switch_s), record)


def _replan_window(
    ctx: Context, weights: np.ndarray, current: PlanCurve, *, plan_start_s: float, switch_s: float, reason: str,
    settings: ReplanSettings, started: float,
) -> Replan:
    """:func:`replan` by a window of the committed plan (:mod:`planner.replanning.window`)."""
    deadline = started + settings.time_budget_s if settings.time_budget_s > 0 else None
    got = replan_window(ctx, weights, current, plan_start_s=plan_start_s, switch_s=switch_s, settings=settings,
                        deadline=deadline)
    new, out, bounds, failed = got.trajectory, got.outcome, got.bounds, got.violations
    local = np.array([switch_s - plan_start_s])
    pos_err = float(np.linalg.norm(new.position(np.zeros(1))[0] - np.asarray(current.position(local))[0]))
    vel_err = float(np.linalg.norm(new.velocity(np.zeros(1))[0] - np.asarray(current.velocity(local))[0]))
    span = f"a window of {got.segments} segment(s) to {got.end_s:.2f} s"
    span += "" if got.end_s >= ctx.mission.nominal_duration_s - 1e-9 else ", rejoining the plan there"
    if failed:
        accepted, message = False, f"not certified ({span}): " + "; ".join(failed) + "; the plan is kept"
    elif not got.improved:
        accepted, message = False, (f"no gain ({span}): J {got.j_after:.6f} is not below the committed plan's "
                                    f"{got.j_before:.6f} over the remaining time; the plan is kept")
    else:
        accepted, message = True, f"certified; {span}; {out.status} ({out.message})"
    record = ReplanRecord(
        time_s=float(switch_s), reason=reason, j_before=got.j_before, j_after=got.j_after,
        elapsed_s=time.perf_counter() - started, accepted=accepted, certified=not failed, message=message,
        degree=got.degree, duration_s=float(new.duration_s), evaluations=out.evaluations,
        join_position_error_m=pos_err, join_velocity_error_m_s=vel_err,
        certificate=_certificate(bounds, failed),
    )
    return Replan(new, float(switch_s), record)


def _certificate(bounds: Bounds, violations: list[str]) -> dict[str, Any]:
    """A replan's certificate as its record keeps it."""
    return {"speed_max_m_s": bounds.speed_max_m_s, "speed_min_m_s": bounds.speed_min_m_s,
            "turn_rate_max_deg_s": None if bounds.turn_rate_max_rad_s is None
            else math.degrees(bounds.turn_rate_max_rad_s),
            "clearance_min_m": bounds.clearance_min_m, "in_area": bounds.in_area,
            "accel_max_m_s2": bounds.accel_max_m_s2, "violations": violations}


def _check_map(ctx: Context, map_flat: np.ndarray) -> np.ndarray:
    try:
        flat = np.array(map_flat, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ReplanError("map must be an array of numbers") from None
    if flat.size != ctx.grid.size:
        raise ReplanError(f"map must have {ctx.grid.size} cells ({ctx.grid.n} x {ctx.grid.n}), got {flat.size}")
    if not np.isfinite(flat).all() or np.any(flat < 0) or abs(float(np.sum(flat)) - 1.0) > 1e-6:
        raise ReplanError("map must be finite, non-negative and sum to 1")
    return flat


