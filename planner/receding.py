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
is certified (:func:`planner.certify.certify`) before it may be used. It is
accepted only when certified feasible and its J is below the old plan's J on
the same map and horizon; otherwise the old plan stays.

Plans are seen through :class:`PlanCurve`, a small seam (position and
velocity at plan times ``(m,)`` -> ``(m, 2)``): a single-segment
``planner.trajectory.Trajectory`` is one; a composite plan is another.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from estimator import motion
from planner import bernstein
from planner.build import PRUNE, violations
from planner.certify import certify
from planner.constraints import Clearance, Dynamics
from planner.frame_objective import FrameMissObjective
from planner.layout import Layout
from planner.mission import UnknownTarget
from planner.objective import DetectionObjective
from planner.problem import Context
from planner.solver import Program, solve
from planner.trajectory import CompositeTrajectory, Trajectory

PLAN_MAPS = ("undetected", "posterior")  # ReplanSettings.plan_on
OBJECTIVES = ("frames", "rate")  # ReplanSettings.objective
GRID_PATH_CELLS = 256  # as planner.api: above this many weighted cells, the windowed pair search


class ReplanError(ValueError):
    """Bad replanning input (settings, map, switch time): the message names what is wrong."""


class PlanCurve(Protocol):
    """What a replan needs of the plan being flown: its length and its state at plan times."""

    @property
    def duration_s(self) -> float: ...

    def position(self, t_s: np.ndarray) -> np.ndarray: ...

    def velocity(self, t_s: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True, kw_only=True)
class ReplanSettings:
    """When and how to replan. Times in seconds, entropy in nats, peak as a probability.

    A replan is due every ``period_s``, or earlier (but not within
    ``min_interval_s`` of the last one) when the map's entropy has changed by
    ``entropy_change_nats`` or its peak probability by ``peak_change`` since
    the last replan. None within ``min_horizon_s`` of the mission's end.

    ``plan_on`` is the map a replan's J is computed on (and the triggers
    watch): ``"undetected"`` (default), where the target is given that it has
    not been detected yet (:mod:`planner.searchmap`), which maximises the
    chance of a first detection and does not chase false detections; or
    ``"posterior"``, the live map itself, which flies back over detections to
    confirm them.

    ``objective`` is the J a replan minimises over its horizon: ``"frames"``
    (default), the map's own forecast of a miss over the remaining frames, a
    moving target random-walking between them (:mod:`planner.frame_objective`);
    or ``"rate"``, the planner's J (thesis eq. 4.17, a target held still).

    ``rejoin_s`` (frames objective only): each replan also tries a piece of
    that length that rejoins the plan with its position and velocity and keeps
    the plan's tail (so a composite plan's coverage is kept where one curve
    cannot follow it); the better J over the remaining time is taken. None:
    only the curve to the horizon's end. Not with a ``horizon_s`` short of the
    mission's end (its J would not cover the same time).
    """

    period_s: float = 4.0
    min_interval_s: float = 1.0
    entropy_change_nats: float = 0.5
    peak_change: float = 0.05
    horizon_s: float | None = None
    min_horizon_s: float = 3.0
    degree: int = 6
    hull_degree: int | None = None
    max_evaluations: int = 120
    time_budget_s: float = 0.08
    lead_s: float = 0.0
    accel_max_m_s2: float | None = None
    rejoin_s: float | None = 4.0
    plan_on: str = "undetected"
    objective: str = "frames"

    def __post_init__(self) -> None:
        for name in ("period_s", "min_interval_s", "entropy_change_nats", "peak_change", "min_horizon_s",
                     "time_budget_s", "lead_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
                raise ReplanError(f"{name} must be a finite number >= 0, got {value!r}")
        if self.period_s <= 0:
            raise ReplanError(f"period_s must be > 0 s, got {self.period_s}")
        if self.accel_max_m_s2 is not None and not (
                isinstance(self.accel_max_m_s2, int | float) and math.isfinite(self.accel_max_m_s2)
                and self.accel_max_m_s2 > 0):
            raise ReplanError(f"accel_max_m_s2 must be > 0 m/s^2 or None, got {self.accel_max_m_s2!r}")
        if self.rejoin_s is not None and not (isinstance(self.rejoin_s, int | float) and not isinstance(self.rejoin_s, bool)
                                              and math.isfinite(self.rejoin_s) and self.rejoin_s > 0):
            raise ReplanError(f"rejoin_s must be > 0 s or None, got {self.rejoin_s!r}")
        if self.horizon_s is not None and not (math.isfinite(self.horizon_s) and self.horizon_s > 0):
            raise ReplanError(f"horizon_s must be > 0 s or None (to the mission's end), got {self.horizon_s!r}")
        if isinstance(self.degree, bool) or not isinstance(self.degree, int) or not 3 <= self.degree <= 30:
            raise ReplanError(f"degree must be an integer from 3 to 30, got {self.degree!r}")
        if self.hull_degree is not None and (
                isinstance(self.hull_degree, bool) or not isinstance(self.hull_degree, int)
                or self.hull_degree < 2 * self.degree - 2):
            raise ReplanError(f"hull_degree must be None or an integer >= 2 * degree - 2 = {2 * self.degree - 2}, "
                              f"got {self.hull_degree!r}")
        if self.objective not in OBJECTIVES:
            raise ReplanError(f"objective must be one of {list(OBJECTIVES)}, got {self.objective!r}")
        if self.plan_on not in PLAN_MAPS:
            raise ReplanError(f"plan_on must be one of {list(PLAN_MAPS)}, got {self.plan_on!r}")
        if isinstance(self.max_evaluations, bool) or not isinstance(self.max_evaluations, int) or self.max_evaluations < 1:
            raise ReplanError(f"max_evaluations must be an integer >= 1, got {self.max_evaluations!r}")

    @classmethod
    def from_dict(cls, data: dict) -> ReplanSettings:
        """Settings from a dict (e.g. a JSON file); a misspelled key is rejected by name."""
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(data) - known)
        if unknown:
            raise ReplanError(f"unknown replan setting(s) {unknown}; known: {sorted(known)}")
        return cls(**data)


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
    certificate: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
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


@dataclass(frozen=True)
class JoinLayout(Layout):
    """Variables of a replan: ``P_0`` and ``P_1`` fixed (position and velocity at the join).

    ``start_m`` is ``P_0``, ``second_m`` is ``P_1``, ``goal_m`` (or None) is
    ``P_n``; the free points are ``P_2 .. P_{n-1}`` (and ``P_n`` without a
    goal). ``psi0_rad`` must be None: the heading is fixed by ``P_1``.
    ``penultimate_m`` (with a ``goal_m``) also fixes ``P_{n-1}``: a piece that
    rejoins a plan with its position and velocity at its end.
    """

    second_m: np.ndarray
    penultimate_m: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = self.degree
        if self.psi0_rad is not None or self.free_duration:
            raise ReplanError("a join layout has a fixed duration and no separate start heading")
        if self.penultimate_m is not None and (self.goal_m is None or n < 4):
            raise ReplanError(f"a rejoining piece needs its end point and degree >= 4, got degree {n}")
        rows = 2 * (n + 1)
        b = np.zeros(rows)
        b[0:2] = self.start_m
        b[2:4] = self.second_m
        last = n if self.goal_m is None else n - 1 if self.penultimate_m is None else n - 2
        if self.goal_m is not None:
            b[2 * n: 2 * n + 2] = self.goal_m
        if self.penultimate_m is not None:
            b[2 * n - 2: 2 * n] = self.penultimate_m
        free = np.arange(4, 2 * last + 2)
        a = np.zeros((rows, free.size))
        a[free, np.arange(free.size)] = 1.0
        a.setflags(write=False)
        b.setflags(write=False)
        object.__setattr__(self, "A", a)
        object.__setattr__(self, "b", b)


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
    started = time.perf_counter()
    mission = ctx.mission
    t_f = mission.nominal_duration_s
    weights = _check_map(ctx, map_flat)
    if not (math.isfinite(switch_s) and plan_start_s <= switch_s < t_f):
        raise ReplanError(f"switch time must be in [{plan_start_s}, {t_f}) s of the mission, got {switch_s}")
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
    if settings.objective == "frames":
        objective = _frame_objective(ctx, weights, degree=n, frame_times_s=switch_s + np.linspace(0.0, horizon, k))
    else:
        objective = _objective(ctx, weights, degree=n, time_samples=k)
    program = _program(ctx, layout, objective, horizon, settings)

    # the old plan over the same horizon: its J (the bar to beat) and the warm start
    t_old = (switch_s - plan_start_s) + np.linspace(0.0, horizon, k)
    old_xy = np.asarray(current.position(t_old), dtype=float)
    old_v = np.asarray(current.velocity(t_old), dtype=float)
    j_before = float(objective.value_of_poses(old_xy, np.arctan2(old_v[:, 1], old_v[:, 0]), horizon))
    warm = fit_fixed(old_xy, layout)
    deadline = started + settings.time_budget_s if settings.time_budget_s > 0 else None
    out, cpts, failed, bounds, j_after = _solve_and_certify(ctx, program, layout, warm, horizon, settings, deadline)
    new: Trajectory | CompositeTrajectory = Trajectory(cpts, horizon)
    rejoin_s = None
    piece = None
    if t_end >= t_f:  # the rejoining piece's J is over the rest of the mission: comparable only with J to t_f
        piece = _rejoin_piece(ctx, weights, current, plan_start_s=plan_start_s, switch_s=switch_s,
                              settings=settings, p0=p0, v0=v0)
    if piece is not None and (deadline is None or time.perf_counter() < deadline):
        r_layout, r_objective, r_horizon, tail, rejoin_at = piece
        r_program = _program(ctx, r_layout, r_objective, r_horizon, settings)
        r_warm = fit_fixed(np.asarray(current.position((switch_s - plan_start_s) + np.linspace(
            0.0, r_horizon, r_objective.time_samples)), dtype=float), r_layout)
        r = _solve_and_certify(ctx, r_program, r_layout, r_warm, r_horizon, settings, deadline)
        evaluations = out.evaluations + r[0].evaluations
        if not r[2] and (failed or r[4] < j_after):  # certified, and better over the same remaining time
            out, cpts, failed, bounds, j_after = r
            new = CompositeTrajectory((Trajectory(cpts, r_horizon), *tail))
            rejoin_s = rejoin_at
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
        certificate={"speed_max_m_s": bounds.speed_max_m_s, "speed_min_m_s": bounds.speed_min_m_s,
                     "turn_rate_max_deg_s": None if bounds.turn_rate_max_rad_s is None
                     else math.degrees(bounds.turn_rate_max_rad_s),
                     "clearance_min_m": bounds.clearance_min_m, "in_area": bounds.in_area,
                     "accel_max_m_s2": bounds.accel_max_m_s2, "violations": failed},
    )
    return Replan(new, float(switch_s), record)


def _solve_and_certify(
    ctx: Context, program: Program, layout: JoinLayout, cpts0: np.ndarray, horizon_s: float,
    settings: ReplanSettings, deadline: float | None,
) -> tuple:
    """One solve from control points ``cpts0``: (outcome, control points, violations, bounds, J)."""
    mission = ctx.mission
    out = solve(program, layout.pack(cpts0), max_evaluations=settings.max_evaluations, deadline=deadline)
    cpts = layout.control_points(out.z)
    bounds = certify(cpts, horizon_s, hull_degree=_hull(settings), circles=mission.circles(),
                     polygons=mission.polygons(), area=ctx.area)
    failed = violations(mission, bounds)
    cap = settings.accel_max_m_s2
    if cap is not None and bounds.accel_max_m_s2 > cap * (1 + 1e-9):
        failed.append(f"acceleration up to {bounds.accel_max_m_s2:.3f} m/s^2 exceeds accel_max_m_s2 {cap} m/s^2")
    return out, cpts, failed, bounds, float(program.objective.value(cpts, horizon_s))


def _rejoin_piece(
    ctx: Context, flat: np.ndarray, current: PlanCurve, *, plan_start_s: float, switch_s: float,
    settings: ReplanSettings, p0: np.ndarray, v0: np.ndarray,
) -> tuple | None:
    """A piece over ``[t_s, t_s + rejoin_s]`` that rejoins ``current`` (C1) and keeps its tail, or None.

    Its J is over the whole remaining time: the tail's frames enter as the
    terminal weights of the piece's frame objective (the chance each cell is
    then missed by the tail), so it compares with the full replan's J and the
    old plan's on the same map. None without ``rejoin_s``, for the ``rate``
    objective, when the rest is too short, or for a plan without ``tail``.
    """
    mission = ctx.mission
    t_f = mission.nominal_duration_s
    if settings.rejoin_s is None or settings.objective != "frames" or not hasattr(current, "tail"):
        return None
    dt = t_f / (mission.planner.time_samples - 1)
    frames = max(2, round(settings.rejoin_s / dt))  # frames at the mission's spacing, as the full replan's
    r_horizon = frames * dt
    rejoin_at = switch_s + r_horizon
    if rejoin_at > t_f - 2 * dt:
        return None
    tail = current.tail(rejoin_at - plan_start_s)
    tail_segments = tail.segments if isinstance(tail, CompositeTrajectory) else (tail,)
    t_tail = np.linspace(0.0, t_f - rejoin_at, max(2, round((t_f - rejoin_at) / dt) + 1))
    tail_objective = _frame_objective(ctx, flat, degree=settings.degree, frame_times_s=rejoin_at + t_tail)
    terminal = tail_objective.miss_weights_of_poses(np.asarray(tail.position(t_tail)), np.asarray(tail.heading_psi(t_tail)))
    end_xy = np.asarray(tail.position(np.zeros(1)), dtype=float)[0]
    end_v = np.asarray(tail.velocity(np.zeros(1)), dtype=float)[0]
    n = settings.degree
    layout = JoinLayout(degree=n, start_m=p0, psi0_rad=None, goal_m=end_xy, free_duration=False,
                        second_m=p0 + v0 * r_horizon / n, penultimate_m=end_xy - end_v * r_horizon / n)
    objective = _frame_objective(ctx, flat, degree=n, frame_times_s=switch_s + np.linspace(0.0, r_horizon, frames + 1),
                                 terminal=terminal)
    return layout, objective, r_horizon, tail_segments, rejoin_at


def fit_fixed(samples_xy: np.ndarray, layout: Layout) -> np.ndarray:
    """Control points ``(n + 1, 2)`` obeying ``layout`` closest (least squares) to equally timed samples ``(k, 2)``.

    Exact when the samples lie on a curve of degree <= n with the layout's fixed points.
    """
    k_pts, _ = samples_xy.shape
    basis = bernstein.basis_matrix(layout.degree, np.linspace(0.0, 1.0, k_pts))  # (k, n + 1)
    # vec(B P) = kron(B, I2) vec(P) with vec(P) = A z + b
    big = np.kron(basis, np.eye(2))
    z, *_ = np.linalg.lstsq(big @ layout.A, samples_xy.ravel() - big @ layout.b, rcond=None)
    return layout.control_points(z)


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


def _objective(ctx: Context, flat: np.ndarray, *, degree: int, time_samples: int) -> DetectionObjective:
    """J over the current map: the cells above ``PRUNE`` of the peak (all cells, windowed, when many)."""
    keep = flat > PRUNE * float(flat.max())
    cells, weights, grid = ctx.grid.cells_xy[keep], flat[keep], None
    if np.count_nonzero(keep) > GRID_PATH_CELLS:
        cells, weights, grid = ctx.grid.cells_xy, np.where(keep, flat, 0.0), ctx.grid
    return DetectionObjective(
        degree=degree, time_samples=time_samples, sensor=ctx.sensor, obstacles=ctx.obstacles,
        cells_xy=cells, weights=weights, grid=grid,
    )


def _frame_objective(ctx: Context, flat: np.ndarray, *, degree: int, frame_times_s: np.ndarray,
                     terminal: np.ndarray | None = None) -> FrameMissObjective:
    """The map's forecast of a miss over the frames at mission times ``frame_times_s (K,)``.

    ``terminal``: what a miss at the last frame is worth, per cell of the
    objective (the pruning depends on ``flat`` only, so it matches another call's).
    """
    target = ctx.mission.target
    common = {"degree": degree, "time_samples": frame_times_s.size, "sensor": ctx.sensor, "obstacles": ctx.obstacles}
    if not isinstance(target, UnknownTarget):  # a fixed target: only the cells with mass, as J
        keep = flat > PRUNE * float(flat.max())
        cells, weights, grid = ctx.grid.cells_xy[keep], flat[keep], None
        if np.count_nonzero(keep) > GRID_PATH_CELLS:
            cells, weights, grid = ctx.grid.cells_xy, np.where(keep, flat, 0.0), ctx.grid
        return FrameMissObjective(**common, cells_xy=cells, weights=weights, grid=grid,
                                  steps=np.zeros(frame_times_s.size, dtype=np.int64), terminal=terminal)
    steps = motion.steps_at(frame_times_s, dx_m=min(ctx.grid.dx_m, ctx.grid.dy_m), speed_max_m_s=target.speed_max_m_s)
    return FrameMissObjective(**common, cells_xy=ctx.grid.cells_xy, weights=flat, grid=ctx.grid, steps=steps,
                              free=ctx.free, terminal=terminal)


def _hull(settings: ReplanSettings) -> int:
    n = settings.degree
    return settings.hull_degree if settings.hull_degree is not None else max(20, 2 * n - 2)


@dataclass
class _AccelProgram(Program):
    """A :class:`Program` with acceleration rows: ``|a_k| <= accel_max`` for every control point of C''.

    ``a_k = n (n - 1) / T^2 (P_{k+2} - 2 P_{k+1} + P_k)``; the curve's acceleration lies in
    their hull, so the rows imply the certificate's bound. Rows are
    ``1 - |a_k|^2 / amax^2`` (order 1), aimed 1e-3 inside.
    """

    accel_max_m_s2: float = math.inf

    def cons(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        g, jac = super().cons(z)
        cpts = self.layout.control_points(z)
        n = self.layout.degree
        d2 = n * (n - 1) / self.fixed_duration_s**2 * np.diff(np.eye(n + 1), n=2, axis=0)  # (n - 1, n + 1)
        acc = d2 @ cpts  # (n - 1, 2)
        limit2 = (self.accel_max_m_s2 * (1 - 1e-3)) ** 2
        rows = 1.0 - np.sum(acc**2, axis=1) / limit2
        grad_p = -2.0 / limit2 * acc[:, None, :] * d2[:, :, None]  # (n - 1, n + 1, 2)
        return np.concatenate([g, rows]), np.concatenate([jac, self.layout.grad_to_z(grad_p)], axis=0)


def _program(ctx: Context, layout: JoinLayout, objective: DetectionObjective, horizon_s: float,
             settings: ReplanSettings) -> Program:
    m = ctx.mission
    lim = m.limits
    n = layout.degree
    dyn = Dynamics(degree=n, hull_degree=_hull(settings), v_min_m_s=lim.v_min_m_s, v_max_m_s=lim.v_max_m_s,
                   omega_max_rad_s=math.radians(lim.turn_rate_max_deg_s))
    clearance = None
    if m.obstacles:
        clearance = Clearance(degree=n, circles=m.circles(), polygons=m.polygons(), safety_m=m.safety_distance_m)
    area = ctx.area if m.planner.keep_in_area else None
    if settings.accel_max_m_s2 is not None:
        return _AccelProgram(layout=layout, objective=objective, dynamics=dyn, clearance=clearance,
                             fixed_duration_s=horizon_s, bounds=layout.bounds(area, tf_range=None),
                             accel_max_m_s2=settings.accel_max_m_s2)
    return Program(layout=layout, objective=objective, dynamics=dyn, clearance=clearance,
                   fixed_duration_s=horizon_s, bounds=layout.bounds(area, tf_range=None))
