"""The pieces of one replan (:mod:`planner.replanning.receding`): its layout, J on the map, program, solve and certificate.

Shapes as in the planner: control points ``(n + 1, 2)``, maps flat ``(N,)``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from estimator import motion
from planner.curves import bernstein
from planner.curves.certify import Bounds, certify
from planner.curves.trajectory import CompositeTrajectory, Trajectory
from planner.errors import ReplanError
from planner.formats.mission import UnknownTarget
from planner.program.assemble import GRID_PATH_CELLS, PRUNE, violations
from planner.program.constraints import Clearance, Dynamics
from planner.program.context import Context
from planner.program.frame_objective import FrameMissObjective
from planner.program.objective import DetectionObjective
from planner.program.solver import Outcome, Program, solve
from planner.program.variables import Layout
from planner.replanning.settings import PlanCurve, ReplanSettings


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


@dataclass(frozen=True)
class CertifiedSolve:
    """One solve of a replan and its certificate.

    ``cpts`` ``(n + 1, 2)`` over ``[0, horizon_s]``; ``violations`` empty when every limit
    holds; ``objective`` J of the new curve over the horizon on the map.
    """

    outcome: Outcome
    cpts: np.ndarray
    violations: list[str]
    bounds: Bounds
    objective: float


@dataclass(frozen=True)
class RejoinPiece:
    """A piece that rejoins the current plan: its layout and J, and the tail it hands over to.

    The piece flies ``[switch_s, rejoin_at_s]`` (``horizon_s`` long); ``tail`` is the rest of
    the current plan from ``rejoin_at_s``, as segments.
    """

    layout: JoinLayout
    objective: FrameMissObjective
    horizon_s: float
    tail: tuple[Trajectory, ...]
    rejoin_at_s: float


def solve_and_certify(
    ctx: Context, program: Program, layout: JoinLayout, cpts0: np.ndarray, horizon_s: float,
    settings: ReplanSettings, deadline: float | None,
) -> CertifiedSolve:
    """One solve from control points ``cpts0``, certified against the mission and the settings."""
    mission = ctx.mission
    out = solve(program, layout.pack(cpts0), max_evaluations=settings.max_evaluations, deadline=deadline)
    cpts = layout.control_points(out.z)
    bounds = certify(cpts, horizon_s, hull_degree=hull_degree(settings), circles=mission.circles(),
                     polygons=mission.polygons(), area=ctx.area, outside=ctx.outside)
    failed = violations(mission, bounds)
    cap = settings.accel_max_m_s2
    if cap is not None and bounds.accel_max_m_s2 > cap * (1 + 1e-9):
        failed.append(f"acceleration up to {bounds.accel_max_m_s2:.3f} m/s^2 exceeds accel_max_m_s2 {cap} m/s^2")
    return CertifiedSolve(out, cpts, failed, bounds, float(program.objective.value(cpts, horizon_s)))


def rejoin_piece(
    ctx: Context, flat: np.ndarray, current: PlanCurve, *, plan_start_s: float, switch_s: float,
    settings: ReplanSettings, p0: np.ndarray, v0: np.ndarray,
) -> RejoinPiece | None:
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
    tail_objective = frame_objective_on_map(ctx, flat, degree=settings.degree, frame_times_s=rejoin_at + t_tail)
    terminal = tail_objective.miss_weights_of_poses(np.asarray(tail.position(t_tail)), np.asarray(tail.heading_psi(t_tail)))
    end_xy = np.asarray(tail.position(np.zeros(1)), dtype=float)[0]
    end_v = np.asarray(tail.velocity(np.zeros(1)), dtype=float)[0]
    n = settings.degree
    layout = JoinLayout(degree=n, start_m=p0, psi0_rad=None, goal_m=end_xy, free_duration=False,
                        second_m=p0 + v0 * r_horizon / n, penultimate_m=end_xy - end_v * r_horizon / n)
    objective = frame_objective_on_map(ctx, flat, degree=n, frame_times_s=switch_s + np.linspace(0.0, r_horizon, frames + 1),
                                 terminal=terminal)
    return RejoinPiece(layout, objective, r_horizon, tuple(tail_segments), rejoin_at)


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


def objective_on_map(ctx: Context, flat: np.ndarray, *, degree: int, time_samples: int) -> DetectionObjective:
    """J over the current map: the cells above ``PRUNE`` of the peak (all cells, windowed, when many)."""
    keep = flat > PRUNE * float(flat.max())
    cells, weights, grid = ctx.grid.cells_xy[keep], flat[keep], None
    if np.count_nonzero(keep) > GRID_PATH_CELLS:
        cells, weights, grid = ctx.grid.cells_xy, np.where(keep, flat, 0.0), ctx.grid
    return DetectionObjective(
        degree=degree, time_samples=time_samples, sensor=ctx.sensor, obstacles=ctx.obstacles,
        cells_xy=cells, weights=weights, grid=grid,
    )


def frame_objective_on_map(ctx: Context, flat: np.ndarray, *, degree: int, frame_times_s: np.ndarray,
                     terminal: np.ndarray | None = None,
                     sample_bases: tuple[np.ndarray, np.ndarray] | None = None) -> FrameMissObjective:
    """The map's forecast of a miss over the frames at mission times ``frame_times_s (K,)``.

    ``terminal``: what a miss at the last frame is worth, per cell of the
    objective (the pruning depends on ``flat`` only, so it matches another call's).
    ``sample_bases``: positions and velocities ``(K, p)`` of ``p`` control points at the
    frames (a composite curve, :mod:`planner.replanning.window`); None: one degree-``degree`` curve.
    """
    target = ctx.mission.target
    common = functools.partial(FrameMissObjective, degree=degree, time_samples=frame_times_s.size, sensor=ctx.sensor,
                               obstacles=ctx.obstacles, sample_bases=sample_bases)
    if not isinstance(target, UnknownTarget):  # a fixed target: only the cells with mass, as J
        keep = flat > PRUNE * float(flat.max())
        cells, weights, grid = ctx.grid.cells_xy[keep], flat[keep], None
        if np.count_nonzero(keep) > GRID_PATH_CELLS:
            cells, weights, grid = ctx.grid.cells_xy, np.where(keep, flat, 0.0), ctx.grid
        return common(cells_xy=cells, weights=weights, grid=grid,
                      steps=np.zeros(frame_times_s.size, dtype=np.int64), terminal=terminal)
    steps = motion.steps_at(frame_times_s, dx_m=min(ctx.grid.dx_m, ctx.grid.dy_m), speed_max_m_s=target.speed_max_m_s)
    return common(cells_xy=ctx.grid.cells_xy, weights=flat, grid=ctx.grid, steps=steps,
                  free=ctx.free, terminal=terminal)


def hull_degree(settings: ReplanSettings) -> int:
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


def build_program(ctx: Context, layout: JoinLayout, objective: DetectionObjective, horizon_s: float,
             settings: ReplanSettings) -> Program:
    m = ctx.mission
    lim = m.limits
    n = layout.degree
    dyn = Dynamics(degree=n, hull_degree=hull_degree(settings), v_min_m_s=lim.v_min_m_s, v_max_m_s=lim.v_max_m_s,
                   omega_max_rad_s=math.radians(lim.turn_rate_max_deg_s))
    clearance = None
    outside = ctx.outside if m.planner.keep_in_area else ()
    if m.obstacles or outside:
        clearance = Clearance(degree=n, circles=m.circles(), polygons=m.polygons(), safety_m=m.safety_distance_m,
                              outside=outside)
    area = ctx.area if m.planner.keep_in_area else None
    if settings.accel_max_m_s2 is not None:
        return _AccelProgram(layout=layout, objective=objective, dynamics=dyn, clearance=clearance,
                             fixed_duration_s=horizon_s, bounds=layout.bounds(area, tf_range=None),
                             accel_max_m_s2=settings.accel_max_m_s2)
    return Program(layout=layout, objective=objective, dynamics=dyn, clearance=clearance,
                   fixed_duration_s=horizon_s, bounds=layout.bounds(area, tf_range=None))
