"""The window replan: the next segments of the committed plan, re-optimised on the live map, rejoining its tail.

A replan at mission time ``t_s`` (the switch) takes the committed plan's
next stretch ``[t_s, t_b]``, ``window_segments`` segments of ``segment_s``
seconds (the offline planner's segment length for the mission by default, so
a long remainder gets as many segments as the offline ladder would give it),
and re-expresses it *exactly* as segments of degree ``n`` (the committed plan
is cut at its own joins and every piece is fitted at degree ``n`` >= its own:
the fit of a polynomial by one of higher degree is the polynomial). The
window's variables are every control point of those segments under linear
equality rows, eliminated once through the rows' null space
(``vec(P) = x_p + N w``, so every iterate meets them):

- the switch keeps the committed plan's position, velocity and acceleration
  (C2: the vehicle flying the committed plan sees no jump);
- each join inside the window keeps the continuity the committed plan has
  there (C2 for the offline planner's joins and for cuts inside one
  polynomial, C1 where an earlier replan rejoined it);
- the window's end rejoins the committed tail with the tail's position,
  velocity and acceleration (C2, C1 where the committed plan is only C1),
  or, when the window reaches the mission's end, ends at the goal (or free).

J is the chance the target is still undetected at the mission's end on the
current map: the window's frames, and the tail's frames as the terminal
weights of the window's objective (:class:`planner.program.frame_objective.FrameMissObjective`),
so it is over the whole remaining time. The solve starts from the committed
stretch itself and keeps the best feasible iterate it met. The result is
spliced in only when the window's segments are certified
(:func:`planner.curves.certify.certify_pieces`, independent of the solver) and its
J, evaluated on poses sampled from the new plan, is below the committed plan's
J evaluated on poses sampled from it in the same way; otherwise the vehicle
keeps its plan. The cost of one replan grows with the window, not with the
remaining flight: only the tail's miss weights (one pass over its frames)
see the rest.

Shapes: control points ``(n + 1, 2)``; stacked ``(m (n + 1), 2)`` for ``m``
segments; maps flat ``(N,)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from planner.curves import bernstein
from planner.curves.certify import Bounds, certify_pieces
from planner.curves.trajectory import CompositeTrajectory, Trajectory
from planner.errors import ReplanError
from planner.planning.composite_plan import AUTO_SEGMENT_PATH_M, auto_composite_count
from planner.planning.windowed import FEASIBLE, dynamics_rows
from planner.program.assemble import violations
from planner.program.constraints import Clearance, Dynamics
from planner.program.context import Context
from planner.program.objective import DetectionObjective
from planner.program.solver import Outcome, solve
from planner.replanning.problem import frame_objective_on_map, objective_on_map
from planner.replanning.settings import PlanCurve, ReplanSettings

GAIN_RTOL = 1e-9  # a replan must lower J by more than this share of it: the committed stretch refitted is no gain
C2_RTOL = 1e-6  # a committed join is C2 when the accelerations on its two sides agree to this (relative)
SPLIT_ABOVE = 1.5  # a committed piece longer than this many segment_s is cut into pieces of segment_s at most
MIN_PIECE_SHARE = 0.02  # a committed join closer than this share of segment_s to a window end is not cut at


def replan_segment_s(ctx: Context, settings: ReplanSettings) -> float:
    """A window segment's duration: ``settings.segment_s``, or the offline planner's for the mission.

    The offline ladder gives a flight ``auto_composite_count`` segments of
    ``t_f / count`` seconds (one per lane or turn of path); a mission it plans
    as one curve still gets one segment per ``AUTO_SEGMENT_PATH_M`` of path.
    """
    if settings.segment_s is not None:
        return float(settings.segment_s)
    m = ctx.mission
    t_f = m.nominal_duration_s
    count = auto_composite_count(ctx)
    if count <= 1:
        count = max(2, round(m.limits.v_max_m_s * t_f / AUTO_SEGMENT_PATH_M))
    return t_f / count


@dataclass(frozen=True)
class Stretch:
    """The committed plan over ``[switch_s, end_s]`` as ``m`` segments of one degree, and what holds them.

    ``cpts (m, n + 1, 2)`` and ``durations_s (m,)``: the committed stretch (the warm start);
    ``join_orders (m - 1,)``: 2 where a join is C2, 1 where only C1; ``start`` and ``end``:
    position, velocity and acceleration ``(3, 2)`` at the switch and at ``end_s`` on the
    committed plan; ``end_order``: how many of them the window keeps at its end (-1: none, a
    free end; 0: the goal only); ``tail``: the committed plan after ``end_s`` (empty at t_f).
    """

    cpts: np.ndarray
    durations_s: np.ndarray
    join_orders: np.ndarray
    start: np.ndarray
    start_order: int
    end: np.ndarray
    end_order: int
    switch_s: float
    end_s: float
    tail: tuple[Trajectory, ...]

    @property
    def degree(self) -> int:
        return int(self.cpts.shape[1] - 1)

    @property
    def segments(self) -> int:
        return int(self.cpts.shape[0])


def _pieces_of(current: PlanCurve) -> list[tuple[Trajectory, float]]:
    """The committed plan's polynomial pieces and their plan start times."""
    if isinstance(current, CompositeTrajectory):
        return list(zip(current.segments, (float(s) for s in current.starts_s), strict=True))
    if isinstance(current, Trajectory):
        return [(current, 0.0)]
    raise ReplanError(f"a window replan needs a Trajectory or CompositeTrajectory plan, got {type(current).__name__}")


def _head(curve: Trajectory | CompositeTrajectory, duration_s: float) -> list[Trajectory]:
    """The segments of ``curve`` over its times ``[0, duration_s]`` (the last one cut there)."""
    segments = curve.segments if isinstance(curve, CompositeTrajectory) else (curve,)
    out: list[Trajectory] = []
    start = 0.0
    for seg in segments:
        if start >= duration_s - 1e-12:
            break
        keep = min(seg.duration_s, duration_s - start)
        if keep >= seg.duration_s * (1 - 1e-12):
            out.append(seg)
        else:
            left, _ = bernstein.split(seg.cpts, keep / seg.duration_s)
            out.append(Trajectory(left, keep))
        start += seg.duration_s
    return out


def polynomial_plan(current: PlanCurve) -> Trajectory | CompositeTrajectory | None:
    """``current`` as polynomial segments: itself, or a spliced plan's pieces (``pieces``: ``(start_s, curve)``) cut
    where each next one starts; None when it is not made of them (a plan rebased on a measured state)."""
    if isinstance(current, Trajectory | CompositeTrajectory):
        return current
    pieces = getattr(current, "pieces", None)
    if not isinstance(pieces, tuple | list) or not pieces:
        return None
    segments: list[Trajectory] = []
    for k, item in enumerate(pieces):
        start, curve = item
        if not isinstance(curve, Trajectory | CompositeTrajectory):
            return None
        end = float(pieces[k + 1][0]) if k + 1 < len(pieces) else float(start) + float(curve.duration_s)
        segments += _head(curve, end - float(start))
    return CompositeTrajectory(tuple(segments))


def _state(piece: Trajectory, local_s: float) -> np.ndarray:
    t = np.array([local_s])
    return np.stack([piece.position(t)[0], piece.velocity(t)[0], piece.acceleration(t)[0]])


def _c2(left: Trajectory, right: Trajectory) -> bool:
    a = left.acceleration(np.array([left.duration_s]))[0]
    b = right.acceleration(np.zeros(1))[0]
    scale = max(1.0, float(np.linalg.norm(a)), float(np.linalg.norm(b)))
    return bool(np.linalg.norm(a - b) <= C2_RTOL * scale)


def committed_stretch(
    ctx: Context, current: PlanCurve, *, plan_start_s: float, switch_s: float, end_s: float, degree: int,
    segment_s: float,
) -> Stretch:
    """The committed plan over mission times ``[switch_s, end_s]`` at degree ``degree`` (see :class:`Stretch`)."""
    t_f = ctx.mission.nominal_duration_s
    pieces = _pieces_of(current)
    a, b = switch_s - plan_start_s, end_s - plan_start_s
    if not (0.0 <= a < b <= current.duration_s + 1e-9):
        raise ReplanError(f"the window [{switch_s}, {end_s}] s is not inside the plan flown since {plan_start_s} s")
    n = max(degree, max(p.degree for p, _ in pieces))
    # cuts: the window's ends and the committed joins inside it, not within a sliver of an end
    sliver = MIN_PIECE_SHARE * segment_s
    joins = [s for _, s in pieces[1:] if a + sliver < s < b - sliver]
    bounds = [a, *joins, b]
    cuts: list[float] = [a]
    for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
        parts = 1 if hi - lo <= SPLIT_ABOVE * segment_s else math.ceil((hi - lo) / segment_s - 1e-9)
        cuts += [lo + (hi - lo) * k / parts for k in range(1, parts)] + [hi]  # hi itself: a join is matched exactly
    starts = np.array([s for _, s in pieces])

    def piece_at(t: float, side: str) -> int:
        """The committed piece that flies plan time ``t`` (``right``: the later one at a join)."""
        if side == "right":
            return int(np.clip(np.searchsorted(starts, t + 1e-12, side="right") - 1, 0, len(pieces) - 1))
        return int(np.clip(np.searchsorted(starts, t - 1e-12, side="left") - 1, 0, len(pieces) - 1))

    cpts = np.empty((len(cuts) - 1, n + 1, 2))
    s_fit = np.linspace(0.0, 1.0, 3 * (n + 1))
    basis = bernstein.basis_matrix(n, s_fit)
    for i, (lo, hi) in enumerate(zip(cuts[:-1], cuts[1:], strict=True)):
        seg, s0 = pieces[piece_at(0.5 * (lo + hi), "right")]
        xy = seg.position(lo - s0 + s_fit * (hi - lo))  # the piece's own polynomial, even a sliver past its ends
        cpts[i], *_ = np.linalg.lstsq(basis, xy, rcond=None)
    # a cut inside one committed polynomial is C-infinity; a committed join keeps its own continuity
    orders = [2 if t not in joins or _c2(pieces[piece_at(t, "left")][0], pieces[piece_at(t, "right")][0]) else 1
              for t in cuts[1:-1]]
    k0 = piece_at(a, "right")
    start = _state(pieces[k0][0], a - pieces[k0][1])
    start_order = 2
    if a - pieces[k0][1] <= 1e-9 and k0 > 0 and not _c2(pieces[k0 - 1][0], pieces[k0][0]):
        start_order = 1
    at_end = end_s >= t_f - 1e-9
    tail: tuple[Trajectory, ...] = ()
    kb = piece_at(b, "right")
    end = _state(pieces[kb][0], min(b - pieces[kb][1], pieces[kb][0].duration_s))
    if at_end:
        end_order = 0 if ctx.goal is not None else -1
    else:
        if not isinstance(current, Trajectory | CompositeTrajectory):  # _pieces_of refused any other
            raise ReplanError("a window replan needs a Trajectory or CompositeTrajectory plan")
        rest = current.tail(b)
        tail = rest.segments if isinstance(rest, CompositeTrajectory) else (rest,)
        end_order = 2
        if b - pieces[kb][1] <= 1e-9 and kb > 0 and not _c2(pieces[kb - 1][0], pieces[kb][0]):
            end_order = 1
    if at_end and ctx.goal is not None:
        end[0] = np.asarray(ctx.goal, dtype=float)
    return Stretch(cpts=cpts, durations_s=np.diff(np.array(cuts)), join_orders=np.array(orders, dtype=int),
                   start=start, start_order=start_order, end=end, end_order=end_order, switch_s=float(switch_s),
                   end_s=float(end_s), tail=tuple(tail))


def _derivative_rows(n: int, duration_s: float, at_end: bool) -> np.ndarray:
    """Rows ``(3, n + 1)``: position, velocity and acceleration at a segment's start (or end) from its points."""
    rows = np.zeros((3, n + 1))
    if not at_end:
        rows[0, 0] = 1.0
        rows[1, :2] = np.array([-1.0, 1.0]) * n / duration_s
        rows[2, :3] = np.array([1.0, -2.0, 1.0]) * n * (n - 1) / duration_s**2
    else:
        rows[0, n] = 1.0
        rows[1, n - 1:] = np.array([-1.0, 1.0]) * n / duration_s
        rows[2, n - 2:] = np.array([1.0, -2.0, 1.0]) * n * (n - 1) / duration_s**2
    return rows


@dataclass(frozen=True)
class WindowLayout:
    """``P = x_p + N W``: the stacked points ``(m (n + 1), 2)`` of the window from ``W (q, 2)``.

    Every ``W`` meets the stretch's equality rows (start, joins, end) exactly. ``z`` is
    ``W`` flattened row-major, the solver's variables.
    """

    degree: int
    durations_s: np.ndarray
    particular: np.ndarray  # (m (n + 1), 2)
    null: np.ndarray  # (m (n + 1), q)

    @property
    def size(self) -> int:
        return 2 * self.null.shape[1]

    def points(self, z: np.ndarray) -> np.ndarray:
        return self.particular + self.null @ np.asarray(z, dtype=float).reshape(-1, 2)

    def segments(self, z: np.ndarray) -> np.ndarray:
        return self.points(z).reshape(len(self.durations_s), self.degree + 1, 2)

    def pack(self, stacked: np.ndarray) -> np.ndarray:
        """The ``z`` nearest stacked points (exact when they meet the rows: ``N`` is orthonormal)."""
        return (self.null.T @ (np.asarray(stacked, dtype=float) - self.particular)).ravel()

    def grad_to_z(self, grad_points: np.ndarray) -> np.ndarray:
        """``dJ/dz`` from ``dJ/dP`` ``(m (n + 1), 2)``."""
        return (self.null.T @ grad_points).ravel()


def window_layout(stretch: Stretch) -> WindowLayout:
    """The null-space layout of a stretch's rows; refuses a window left with no freedom."""
    n, m = stretch.degree, stretch.segments
    size = m * (n + 1)
    rows: list[np.ndarray] = []
    rhs: list[np.ndarray] = []

    def block(seg: int, local: np.ndarray) -> np.ndarray:
        out = np.zeros((local.shape[0], size))
        out[:, seg * (n + 1):(seg + 1) * (n + 1)] = local
        return out

    d = stretch.durations_s
    first = _derivative_rows(n, float(d[0]), at_end=False)
    for q in range(stretch.start_order + 1):
        rows.append(block(0, first[q:q + 1]))
        rhs.append(stretch.start[q:q + 1])
    for k, order in enumerate(stretch.join_orders):
        left = _derivative_rows(n, float(d[k]), at_end=True)
        right = _derivative_rows(n, float(d[k + 1]), at_end=False)
        for q in range(int(order) + 1):
            rows.append(block(k, left[q:q + 1]) - block(k + 1, right[q:q + 1]))
            rhs.append(np.zeros((1, 2)))
    last = _derivative_rows(n, float(d[-1]), at_end=True)
    for q in range(stretch.end_order + 1):
        rows.append(block(m - 1, last[q:q + 1]))
        rhs.append(stretch.end[q:q + 1])
    c = np.concatenate(rows)
    e = np.concatenate(rhs)
    norms = np.linalg.norm(c, axis=1, keepdims=True)
    c, e = c / norms, e / norms
    u, s, vt = np.linalg.svd(c, full_matrices=True)
    rank = int(np.count_nonzero(s > 1e-10 * s[0]))
    if rank >= size:
        raise ReplanError(f"a window of {m} segment(s) of degree {n} has no free control point")
    particular = vt[:rank].T @ ((u[:, :rank].T @ e) / s[:rank, None])
    if not np.allclose(c @ particular, e, atol=1e-7 * max(1.0, float(np.abs(e).max()))):
        raise ReplanError(f"a window of {m} segment(s) of degree {n} cannot meet its joins")
    null = vt[rank:].T.copy()
    particular.setflags(write=False)
    null.setflags(write=False)
    return WindowLayout(degree=n, durations_s=np.array(d, dtype=float), particular=particular, null=null)


def sample_bases(layout: WindowLayout, times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions and velocities (m/s) ``(K, m (n + 1))`` of the stacked points at window times ``times_s``."""
    return bernstein.segment_bases(layout.degree, layout.durations_s, times_s)


@dataclass
class WindowProgram:
    """The window's program for :func:`planner.program.solver.solve`: J, dynamics, clearance, area, acceleration."""

    layout: WindowLayout
    objective: DetectionObjective
    objective_duration_s: float  # dt (K - 1): a rate objective's exposure uses it
    dynamics: Dynamics
    clearance: Clearance | None
    area: tuple[float, float, float, float] | None
    accel_max_m_s2: float | None
    bounds: list[tuple[float | None, float | None]] | None = None
    best: tuple[float, np.ndarray] | None = None  # the lowest J among the feasible iterates the solver tried
    _last_f: tuple[bytes, float] | None = field(default=None, repr=False)
    _moved: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._moved = np.abs(self.layout.null).max(axis=1) > 1e-12  # the points some variable moves

    def fun(self, z: np.ndarray) -> tuple[float, np.ndarray]:
        ov = self.objective.evaluate(self.layout.points(z), self.objective_duration_s)
        self._last_f = (z.tobytes(), ov.value)
        return ov.value, self.layout.grad_to_z(ov.grad_cpts)

    def value(self, z: np.ndarray) -> float:
        return float(self.objective.value(self.layout.points(z), self.objective_duration_s))

    def cons(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lay = self.layout
        n1 = lay.degree + 1
        m = len(lay.durations_s)
        q = lay.null.shape[1]
        segs = lay.segments(z)
        null_s = lay.null.reshape(m, n1, q)
        g, dg = dynamics_rows(self.dynamics, segs, lay.durations_s)  # (m, r), (m, r, n + 1, 2)
        gs = [g.ravel()]
        js = [_chain(dg, null_s).reshape(g.size, 2 * q)]
        if self.clearance is not None and self.clearance.count:
            for k in range(m):
                gc, dgc = self.clearance.rows(segs[k])
                gs.append(gc)
                js.append(_chain(dgc[None], null_s[k:k + 1]).reshape(len(gc), 2 * q))
        if self.accel_max_m_s2 is not None:
            n = lay.degree
            d2 = np.diff(np.eye(n1), n=2, axis=0)  # (n - 1, n + 1)
            limit2 = (self.accel_max_m_s2 * (1 - 1e-3)) ** 2
            for k in range(m):
                coef = n * (n - 1) / lay.durations_s[k] ** 2
                acc = coef * (d2 @ segs[k])  # (n - 1, 2)
                gs.append(1.0 - np.sum(acc**2, axis=1) / limit2)
                grad_p = -2.0 / limit2 * acc[:, None, :] * (coef * d2)[:, :, None]  # (n - 1, n + 1, 2)
                js.append(_chain(grad_p[None], null_s[k:k + 1]).reshape(n - 1, 2 * q))
        if self.area is not None:
            x0, x1, y0, y1 = self.area
            pts = lay.points(z)[self._moved]
            nul = lay.null[self._moved]  # (p, q)
            scale = 0.1
            zeros = np.zeros_like(nul)
            jx = np.stack([nul, zeros], axis=-1).reshape(len(nul), 2 * q)  # d x_p / dz
            jy = np.stack([zeros, nul], axis=-1).reshape(len(nul), 2 * q)
            gs += [(pts[:, 0] - x0) * scale, (x1 - pts[:, 0]) * scale, (pts[:, 1] - y0) * scale,
                   (y1 - pts[:, 1]) * scale]
            js += [jx * scale, -jx * scale, jy * scale, -jy * scale]
        out = np.concatenate(gs)
        # SLSQP evaluates J and the rows at the same iterates: remember the best feasible one (a solve cut by
        # its evaluation budget may end on an infeasible iterate)
        if self._last_f is not None and self._last_f[0] == z.tobytes() and (not out.size or out.min() >= -FEASIBLE):
            if self.best is None or self._last_f[1] < self.best[0]:
                self.best = (self._last_f[1], np.array(z, dtype=float))
        return out, np.concatenate(js, axis=0)


def _chain(grad_points: np.ndarray, null_s: np.ndarray) -> np.ndarray:
    """``d row / d z`` ``(m, r, q, 2)`` from ``d row / d P`` ``(m, r, n + 1, 2)`` and the segments' null rows ``(m, n + 1, q)``."""
    return np.matmul(null_s[:, None].transpose(0, 1, 3, 2), grad_points)  # (m, r, q, 2)


@dataclass(frozen=True)
class WindowResult:
    """A window replan's outcome before the caller's record: the plan from the switch, and its figures."""

    trajectory: CompositeTrajectory  # from the switch (plan time 0) to the plan's end: window, then the tail
    j_before: float
    j_after: float
    violations: list[str]  # empty when the window's plan is certified
    bounds: Bounds
    outcome: Outcome
    segments: int
    degree: int
    end_s: float
    improved: bool


def frame_times(ctx: Context, switch_s: float) -> np.ndarray:
    """The frames left from the switch: ``switch_s + k dt`` up to the mission's end, at its spacing."""
    m = ctx.mission
    t_f = m.nominal_duration_s
    dt = t_f / (m.planner.time_samples - 1)
    count = int(math.floor((t_f - switch_s) / dt + 1e-9))
    return switch_s + dt * np.arange(count + 1)


def window_end_s(ctx: Context, settings: ReplanSettings, switch_s: float, current: PlanCurve | None = None,
                 plan_start_s: float = 0.0) -> float:
    """Where a window from ``switch_s`` ends: ``window_segments`` segments on, or the mission's end when close.

    With the committed plan given, an end within half a segment of one of its joins
    moves to that join, so the tail the window rejoins is whole committed segments.
    """
    t_f = ctx.mission.nominal_duration_s
    seg = replan_segment_s(ctx, settings)
    if settings.window_segments is None:
        raise ReplanError("a window replan needs window_segments")
    end = switch_s + settings.window_segments * seg
    if end >= t_f - 0.5 * seg:
        return t_f
    if current is not None:
        joins = np.array([s for _, s in _pieces_of(current)[1:]]) + plan_start_s
        near = joins[(np.abs(joins - end) <= 0.5 * seg) & (joins > switch_s + 0.5 * seg)]
        if near.size:
            end = float(near[np.argmin(np.abs(near - end))])
    return end


def replan_window(
    ctx: Context, flat: np.ndarray, current: PlanCurve, *, plan_start_s: float, switch_s: float,
    settings: ReplanSettings, deadline: float | None,
) -> WindowResult:
    """One window replan on the map ``flat`` (checked by the caller); see the module docstring."""
    mission = ctx.mission
    seg = replan_segment_s(ctx, settings)
    end_s = window_end_s(ctx, settings, switch_s, current, plan_start_s)
    stretch = committed_stretch(ctx, current, plan_start_s=plan_start_s, switch_s=switch_s, end_s=end_s,
                                degree=settings.degree, segment_s=seg)
    layout = window_layout(stretch)
    n = layout.degree
    frames = frame_times(ctx, switch_s)
    inside = frames[frames <= end_s + 1e-9]
    after = frames[frames > end_s + 1e-9]
    dt = mission.nominal_duration_s / (mission.planner.time_samples - 1)
    if len(inside) < 2:
        raise ReplanError(f"the window from {switch_s:.2f} s to {end_s:.2f} s ({settings.window_segments} segments of "
                          f"{seg:.2f} s) holds {len(inside)} of the mission's frames, {dt:.2f} s apart: J needs two; "
                          "give more window_segments or a longer segment_s")
    local = inside - switch_s
    bases = sample_bases(layout, local)
    tail = CompositeTrajectory(stretch.tail) if stretch.tail else None
    objective: DetectionObjective
    if settings.objective == "frames":
        terminal = None
        if tail is not None and after.size:
            t_tail = np.concatenate([[inside[-1]], after]) - end_s  # its first frame (the window's last) is not counted
            tail_obj = frame_objective_on_map(ctx, flat, degree=n, frame_times_s=np.concatenate([[inside[-1]], after]))
            terminal = tail_obj.miss_weights_of_poses(np.asarray(tail.position(np.maximum(t_tail, 0.0))),
                                                      np.asarray(tail.heading_psi(np.maximum(t_tail, 0.0))))
        objective = frame_objective_on_map(ctx, flat, degree=n, frame_times_s=inside, terminal=terminal,
                                           sample_bases=bases)
    else:
        base = objective_on_map(ctx, flat, degree=n, time_samples=len(inside))
        weights = np.asarray(base.weights, dtype=float)
        if tail is not None and after.size:
            t_tail = after - end_s
            _i, j, r = base.pose_rates(np.asarray(tail.position(t_tail)), np.asarray(tail.heading_psi(t_tail)))
            weights = weights * np.exp(-dt * np.bincount(j, weights=r, minlength=len(weights)))
        objective = DetectionObjective(degree=n, time_samples=len(inside), sensor=ctx.sensor, obstacles=ctx.obstacles,
                                       cells_xy=base.cells_xy, weights=weights, grid=base.grid, sample_bases=bases)
    duration = dt * (len(inside) - 1)

    def j_of(curve: PlanCurve, start_s: float) -> float:
        """J of a plan (flown from mission time ``start_s``) on poses sampled at the window's frames."""
        t = inside - start_s
        xy = np.asarray(curve.position(t), dtype=float)
        v = np.asarray(curve.velocity(t), dtype=float)
        return float(objective.value_of_poses(xy, np.arctan2(v[:, 1], v[:, 0]), duration))

    j_before = j_of(current, plan_start_s)
    lim = mission.limits
    h = settings.hull_degree if settings.hull_degree is not None and settings.hull_degree >= 2 * n - 2 else max(20, 2 * n - 2)
    dyn = Dynamics(degree=n, hull_degree=h, v_min_m_s=lim.v_min_m_s, v_max_m_s=lim.v_max_m_s,
                   omega_max_rad_s=math.radians(lim.turn_rate_max_deg_s))
    outside = ctx.outside if mission.planner.keep_in_area else ()
    clearance = None
    if mission.obstacles or outside:
        clearance = Clearance(degree=n, circles=mission.circles(), polygons=mission.polygons(),
                              safety_m=mission.safety_distance_m, outside=outside)
    program = WindowProgram(layout=layout, objective=objective, objective_duration_s=duration, dynamics=dyn,
                            clearance=clearance, area=ctx.area if mission.planner.keep_in_area else None,
                            accel_max_m_s2=settings.accel_max_m_s2)
    z0 = layout.pack(stretch.cpts.reshape(-1, 2))
    out = solve(program, z0, max_evaluations=settings.max_evaluations, deadline=deadline)
    candidates = [out.z]
    if program.best is not None:
        candidates.append(program.best[1])

    def certificate(pieces: list[tuple[np.ndarray, float]]) -> tuple[list[str], Bounds]:
        bounds, _ = certify_pieces(pieces, hull_degree=h, circles=mission.circles(), polygons=mission.polygons(),
                                   area=ctx.area, outside=ctx.outside)
        failed = violations(mission, bounds)
        cap = settings.accel_max_m_s2
        if cap is not None and bounds.accel_max_m_s2 > cap * (1 + 1e-9):
            failed.append(f"acceleration up to {bounds.accel_max_m_s2:.3f} m/s^2 exceeds accel_max_m_s2 {cap} m/s^2")
        return failed, bounds

    # J of each candidate on sampled poses, then the certificate in order of J (usually only the first's)
    ranked: list[tuple[float, int, CompositeTrajectory, list[tuple[np.ndarray, float]]]] = []
    for z in candidates:
        segs = layout.segments(z)
        pieces = [(segs[k], float(layout.durations_s[k])) for k in range(len(segs))]
        traj = CompositeTrajectory((*(Trajectory(c, t) for c, t in pieces), *stretch.tail))
        ranked.append((j_of(traj, switch_s), len(ranked), traj, pieces))
    ranked.sort(key=lambda r: (r[0], r[1]))
    chosen = None
    for j_value, _, traj, pieces in ranked:
        failed, bounds = certificate(pieces)
        if chosen is None or not failed:
            chosen = (traj, j_value, failed, bounds)
        if not failed or not better(j_value, j_before):
            break  # certified, or no candidate left that could gain
    if chosen is None:
        raise ReplanError("a window replan produced no candidate")
    traj, j_after, failed, bounds = chosen
    return WindowResult(trajectory=traj, j_before=j_before, j_after=j_after, violations=failed,
                        bounds=bounds, outcome=out, segments=layout.durations_s.size, degree=n, end_s=end_s,
                        improved=not failed and better(j_after, j_before))


def better(j_new: float, j_old: float) -> bool:
    """True when ``j_new`` is below ``j_old`` by more than rounding (``GAIN_RTOL`` of it): a real gain."""
    return j_new < j_old - GAIN_RTOL * max(j_old, 1e-12)

