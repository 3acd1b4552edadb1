"""Long composite plans, optimised a window of segments at a time (docs/maths.md#long-plans).

A plan of ``S`` C2-joined segments (:class:`planner.planning.composite.CompositeLayout`,
equal durations) has about ``4 S`` free control points: hundreds for a
30-minute flight. One program over all of them is too large for a dense SQP
(its Jacobian alone is ``164 S x 8 S`` numbers), but J and every constraint are
local in time: segment ``k``'s points move only the samples of segments ``k``
and ``k + 1`` (the C2 join fixes the next segment's first three points), and
the camera at those samples sees a few dozen cells. So the plan is optimised
as a receding horizon flies it: the variables of segments ``[k, k + w)`` with
the rest fixed, the joins kept C2 exactly (the window's variables are columns
of the global layout), then the window slides by ``step`` and the sweeps
repeat while the budget lasts.

Within a window J is exact, not a surrogate: with ``E_j`` the exposure of cell
``j`` from the samples the window does not move,
``J = sum_j (f_j e^{-E_j}) e^{-E'_j}`` with ``E'_j`` the window's own
exposure, so the window's objective is the detection objective on its own
samples with weights ``f_j e^{-E_j}``. The start is the best sweep of the
likeliest part of the prior (:mod:`planner.planning.long_starts`), fitted to
the layout by sparse least squares. The result is certified segment by
segment (:func:`planner.planning.composite.certify_segments`), independently
of the solver.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from planner.curves import bernstein
from planner.curves.trajectory import CompositeTrajectory
from planner.errors import PlannerError
from planner.planning.composite import CompositeLayout, certify_segments
from planner.planning.long_starts import best_sweeps, timed_poses
from planner.program.assemble import PRUNE, Candidate, hull_degree, objective_for, violations
from planner.program.constraints import Clearance, Dynamics
from planner.program.context import Context
from planner.program.objective import DetectionObjective
from planner.program.solver import Outcome, solve

Pieces = list[tuple[np.ndarray, float]]  # (control points (n + 1, 2), duration_s) per segment

WINDOW_SEGMENTS = 4  # segments a window optimises
WINDOW_STEP = 2  # segments a window slides by
WINDOW_EVALUATIONS = 150  # SLSQP evaluations per window
SWEEP_SPEED = 0.95  # the start sweep is flown at this share of v_max (the fit cuts its corners)
START_FITS = 6  # the best sweeps fitted to the layout; the best fitted one starts the windows
CERTIFY_RESERVE = 0.08  # share of the budget kept for the certificate and the report
ROW_HULL_DEGREE = 20  # the hull degree of the solver's speed and turn-rate rows (at most the certificate's)
FEASIBLE = 1e-6  # scaled rows: the solver's tolerance, well inside the rows' margins from the limits


@dataclass
class Long:
    """The whole plan: its layout, the sample matrices of J, and the per-sample exposure."""

    ctx: Context
    layout: CompositeLayout
    dynamics: Dynamics
    clearance: Clearance | None
    area: tuple[float, float, float, float] | None
    times_s: np.ndarray  # (K,)
    sample_segment: np.ndarray  # (K,) the segment of each sample
    big_b: np.ndarray  # (K, S (n + 1)) positions
    big_d: np.ndarray  # (K, S (n + 1)) velocities
    weights: np.ndarray  # (N,) the solver's prior on every grid node (pruned)
    bounds: list[tuple[float | None, float | None]]
    col_segment: np.ndarray = field(init=False)  # (nz,) the first segment each variable moves

    def __post_init__(self) -> None:
        n1 = self.layout.degree + 1
        moved = np.abs(self.layout.A).reshape(self.layout.segments, 2 * n1, -1).max(axis=1) > 0.0  # (S, nz)
        self.col_segment = moved.argmax(axis=0)
        self._moved = moved

    @property
    def dt(self) -> float:
        return float(self.times_s[1] - self.times_s[0])

    def objective(self, rows: np.ndarray, points: np.ndarray, weights: np.ndarray) -> DetectionObjective:
        """J on the samples ``rows`` as a function of the control points ``points`` (indices into P's rows)."""
        m = self.ctx.mission
        psi0 = m.start_psi_rad if len(rows) and rows[0] == 0 else None
        return DetectionObjective(
            degree=self.layout.degree, time_samples=len(rows), sensor=self.ctx.sensor,
            obstacles=self.ctx.obstacles, cells_xy=self.ctx.grid.cells_xy, weights=weights, start_psi_rad=psi0,
            grid=self.ctx.grid, sample_bases=(self.big_b[np.ix_(rows, points)], self.big_d[np.ix_(rows, points)]),
        )

    def exposure(self, cpts: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Exposure ``(N,)`` of every node from the samples ``rows`` of the stacked points ``cpts``."""
        if len(rows) < 2:
            rows = np.unique(np.concatenate([rows, [0, 1]]))
        obj = self.objective(rows, np.arange(len(cpts)), self.weights)
        _i, j, r, *_ = obj.rates(cpts)
        return self.dt * np.bincount(j, weights=r, minlength=len(self.weights))

    def window(self, z: np.ndarray, first: int, count: int, exposure: np.ndarray) -> Window:
        """The program of segments ``[first, first + count)`` at the plan ``z`` with total ``exposure``."""
        lay = self.layout
        n1 = lay.degree + 1
        cols = np.nonzero((self.col_segment >= first) & (self.col_segment < first + count))[0]
        segs = np.nonzero(self._moved[:, cols].any(axis=1))[0]
        point_idx = (segs[:, None] * n1 + np.arange(n1)[None, :]).ravel()
        vec_rows = (2 * point_idx[:, None] + np.arange(2)[None, :]).ravel()
        a = lay.A[vec_rows][:, cols]
        rest = np.delete(np.arange(lay.n_points_vars), cols)
        b = lay.A[vec_rows][:, rest] @ z[rest] + lay.b[vec_rows]
        rows = np.nonzero(np.isin(self.sample_segment, segs))[0]
        cpts = lay.control_points(z)
        own = self.exposure(cpts, rows) if len(rows) else np.zeros_like(exposure)
        fixed = np.maximum(exposure - own, 0.0)
        objective = self.objective(rows, point_idx, self.weights * np.exp(-fixed))
        joined = lay.joined_rows
        seg_of_row = joined // (2 * n1)
        area_rows = None
        if self.area is not None:
            keep = np.isin(seg_of_row, segs)
            local = np.searchsorted(vec_rows, joined[keep])
            area_rows = (local, joined[keep] % 2)
        return Window(
            long=self, cols=cols, segs=segs, a=a, b=b, objective=objective, fixed=fixed, rows=rows,
            area_rows=area_rows, bounds=[self.bounds[c] for c in cols],
        )


@dataclass
class Window:
    """The program of one window: the interface :func:`planner.program.solver.solve` needs."""

    long: Long
    cols: np.ndarray  # the global variables it moves
    segs: np.ndarray  # the segments whose points they move
    a: np.ndarray  # (2 len(segs) (n + 1), len(cols)): vec(P of segs) = a @ w + b
    b: np.ndarray
    objective: DetectionObjective  # J on the samples of segs, the rest's exposure in its weights
    fixed: np.ndarray  # (N,) exposure from the other samples
    rows: np.ndarray  # the samples of segs
    area_rows: tuple[np.ndarray, np.ndarray] | None  # joined points (local vec rows, axis) kept in the area
    bounds: list[tuple[float | None, float | None]]
    objective_scale: float = 1.0
    best: tuple[float, np.ndarray] | None = None  # the lowest J among the feasible iterates the solver tried
    _last_f: tuple[bytes, float] | None = None

    def points(self, w: np.ndarray) -> np.ndarray:
        return (self.a @ w + self.b).reshape(-1, 2)

    def duration(self) -> float:
        return self.long.dt * (len(self.rows) - 1)

    def fun(self, w: np.ndarray) -> tuple[float, np.ndarray]:
        if len(self.rows) < 2:
            return 0.0, np.zeros(len(w))
        ov = self.objective.evaluate(self.points(w), self.duration())
        self._last_f = (w.tobytes(), ov.value)
        return ov.value, ov.grad_cpts.ravel() @ self.a

    def value(self, w: np.ndarray) -> float:
        """J of the whole plan with this window's variables at ``w``."""
        if len(self.rows) < 2:
            return float(self.long.weights @ np.exp(-self.fixed))
        return float(self.objective.value(self.points(w), self.duration()))

    def cons(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Dynamics and clearance rows of every moved segment, and the joined points inside the area."""
        lg = self.long
        n1 = lg.layout.degree + 1
        pts = self.points(w)
        durations = lg.layout.durations(lg.ctx.mission.nominal_duration_s)
        segs = pts.reshape(len(self.segs), n1, 2)
        a_s = self.a.reshape(len(self.segs), 2 * n1, -1)
        g, dg = dynamics_rows(lg.dynamics, segs, durations[self.segs])
        gs, js = [g.ravel()], [np.einsum("srp,spc->src", dg.reshape(*g.shape, -1), a_s).reshape(g.size, -1)]
        if lg.clearance is not None and lg.clearance.count:
            for i in range(len(self.segs)):  # a loop over the window's few segments
                gc, dgc = lg.clearance.rows(segs[i])
                gs.append(gc)
                js.append(dgc.reshape(len(gc), -1) @ a_s[i])
        if self.area_rows is not None and len(self.area_rows[0]):
            local, axis = self.area_rows
            if lg.area is None:
                raise PlannerError("a window has area rows only when the plan keeps in an area")
            x0, x1, y0, y1 = lg.area
            lo, hi = np.where(axis == 0, x0, y0), np.where(axis == 0, x1, y1)
            flat = pts.ravel()[local]
            scale = 0.1
            gs += [(flat - lo) * scale, (hi - flat) * scale]
            js += [self.a[local] * scale, -self.a[local] * scale]
        g = np.concatenate(gs)
        # SLSQP evaluates J and the rows at the same iterates: remember the best feasible one, which a
        # solve stopped by its evaluation budget may have left for an infeasible last iterate
        if self._last_f is not None and self._last_f[0] == w.tobytes() and (not g.size or g.min() >= -FEASIBLE):
            if self.best is None or self._last_f[1] < self.best[0]:
                self.best = (self._last_f[1], np.array(w, dtype=float))
        return g, np.concatenate(js, axis=0)


def dynamics_rows(dyn: Dynamics, segs: np.ndarray, durations_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`Dynamics.rows` of many segments at once: values ``(S, r)`` and ``dg/dP`` ``(S, r, n + 1, 2)``.

    ``segs`` ``(S, n + 1, 2)`` are the segments' control points, ``durations_s`` ``(S,)`` their durations.
    """
    c0, cv, cc = dyn._blocks
    k = dyn.q.shape[0]
    blocks = len(c0) // k
    px, py = segs[:, :, 0], segs[:, :, 1]
    inv2 = 1.0 / durations_s[:, None] ** 2
    qx = np.einsum("kab,sb->ska", dyn.q, px)  # (S, k, n + 1)
    qy = np.einsum("kab,sb->ska", dyn.q, py)
    v2 = (np.einsum("ska,sa->sk", qx, px) + np.einsum("ska,sa->sk", qy, py)) * inv2
    dv2 = np.stack([qx, qy], axis=-1) * (2.0 * inv2)[:, :, None, None]
    values = c0[None, :] + cv[None, :] * np.tile(v2, (1, blocks))
    grads = cv[None, :, None, None] * np.tile(dv2, (1, blocks, 1, 1))
    if dyn._has_turn:
        inv3 = inv2 / durations_s[:, None]
        sy = np.einsum("kab,sb->ska", dyn.s, py)  # d cross / d px
        sx = np.einsum("kab,sa->skb", dyn.s, px)  # d cross / d py
        cross = np.einsum("ska,sa->sk", sy, px) * inv3
        dcross = np.stack([sy, sx], axis=-1) * inv3[:, :, None, None]
        values = values + cc[None, :] * np.tile(cross, (1, blocks))
        grads = grads + cc[None, :, None, None] * np.tile(dcross, (1, blocks, 1, 1))
    return values, grads


def long_plan(ctx: Context, layout: CompositeLayout) -> Long:
    m = ctx.mission
    n = layout.degree
    lim = m.limits
    # the rows at a lower hull degree than the certificate's: fewer rows for SLSQP, and stricter (a hull
    # of lower degree is looser), so rows met imply the certificate's bounds are met
    dyn = Dynamics(degree=n, hull_degree=min(hull_degree(m, n), max(ROW_HULL_DEGREE, 2 * n - 2)), v_min_m_s=lim.v_min_m_s, v_max_m_s=lim.v_max_m_s,
                   omega_max_rad_s=math.radians(lim.turn_rate_max_deg_s))
    clearance = None
    if m.obstacles:
        clearance = Clearance(degree=n, circles=m.circles(), polygons=m.polygons(), safety_m=m.safety_distance_m)
    area = ctx.area if m.planner.keep_in_area else None
    tf = m.nominal_duration_s
    times = np.linspace(0.0, tf, m.planner.time_samples)
    big_b, big_d = layout.sample_matrices(times, tf)
    ends = np.cumsum(layout.durations(tf))
    sample_segment = np.minimum(np.searchsorted(ends, times, side="right"), layout.segments - 1)
    flat = ctx.target_prior().ravel()
    weights = np.where(flat > PRUNE * float(flat.max()), flat, 0.0)
    bounds = layout.bounds(area)
    if bounds is None:
        raise PlannerError("a composite layout gives variable bounds, got None")
    return Long(ctx=ctx, layout=layout, dynamics=dyn, clearance=clearance, area=area, times_s=times,
                sample_segment=sample_segment, big_b=big_b, big_d=big_d, weights=weights, bounds=bounds)


def fit_sparse(layout: CompositeLayout, times_s: np.ndarray, points_m: np.ndarray, duration_s: float) -> np.ndarray:
    """Least-squares ``z`` whose curve passes nearest ``points_m`` ``(m, 2)`` at ``times_s``.

    The same problem as :meth:`CompositeLayout.fit`, solved on its sparse
    normal equations: each sample sees the ``n + 1`` points of its segment, and
    each variable a few segments, so the system is banded.
    """
    n, segs = layout.degree, layout.segments
    n1 = n + 1
    durations = layout.durations(duration_s)
    ends = np.cumsum(durations)
    k = np.minimum(np.searchsorted(ends, times_s, side="right"), segs - 1)
    s = np.clip((times_s - (ends[k] - durations[k])) / durations[k], 0.0, 1.0)
    basis = bernstein.basis_matrix(n, s)  # (m, n + 1)
    m = len(times_s)
    rows = np.repeat(np.arange(m), n1)
    cols = (k[:, None] * n1 + np.arange(n1)[None, :]).ravel()
    big_b = sp.csr_matrix((basis.ravel(), (rows, cols)), shape=(m, segs * n1))
    lhs = sp.kron(big_b, sp.identity(2), format="csr") @ sp.csr_matrix(layout.A)
    rhs = np.asarray(points_m, dtype=float).ravel() - sp.kron(big_b, sp.identity(2), format="csr") @ layout.b
    normal = (lhs.T @ lhs + 1e-6 * sp.identity(layout.n_points_vars)).tocsc()
    # imported on use: 0.08 s at import, which every service start would pay
    from scipy.sparse.linalg import spsolve

    z = np.atleast_1d(spsolve(normal, lhs.T @ rhs))
    if layout.has_heading:
        z[0] = max(z[0], 0.0)
    return z


def _score(long: Long, z: np.ndarray) -> tuple[float, float]:
    """(worst scaled constraint violation, J) of the plan ``z``."""
    everything = long.window(z, 0, long.layout.segments, np.zeros_like(long.weights))
    g, _ = everything.cons(z[everything.cols])
    return float(max(0.0, -g.min())), everything.value(z[everything.cols])


def start_of(long: Long, *, deadline: float, warm: Pieces | None = None) -> tuple[str, np.ndarray]:
    """The best of the sweeps (and of ``warm``, an earlier plan) fitted to the layout: feasible first, then by J."""
    ctx = long.ctx
    m = ctx.mission
    speed = SWEEP_SPEED * m.limits.v_max_m_s
    omega = math.radians(m.limits.turn_rate_max_deg_s)
    scorer = objective_for(ctx, 1, stage="report")
    if not isinstance(scorer, DetectionObjective):
        raise PlannerError(f"a windowed plan needs planner.objective 'detection', got {m.planner.objective!r}")
    sweeps = best_sweeps(ctx, scorer, speed_m_s=speed)
    tf = m.nominal_duration_s
    dense = np.linspace(0.0, tf, 8 * long.layout.segments * (long.layout.degree + 1))
    fits = []
    if warm is not None:
        traj = CompositeTrajectory.from_pieces(warm)
        fits.append(("warm start", traj.position(dense * (traj.duration_s / tf))))
    for sw in sweeps[:START_FITS]:
        label = f"{sw.kind} sweep {sw.fraction:.0%} along {sw.along} {sw.spacing_m:.0f} m"
        fits.append((label, timed_poses(sw.path_m, speed, omega, dense)))
    best: tuple[tuple[bool, float, float], str, np.ndarray] | None = None
    for label, poses in fits:
        z = fit_sparse(long.layout, dense, poses, tf)
        violation, value = _score(long, z)
        key = (violation > FEASIBLE, violation if violation > FEASIBLE else 0.0, value)
        if best is None or key < best[0]:
            best = (key, label, z)
        if time.perf_counter() > deadline:
            break
    if best is None:
        raise PlannerError("no start to fit: the layout has no sweep and no warm start")
    return best[1], best[2]


def optimise(long: Long, z0: np.ndarray, *, deadline: float, should_stop: Callable[[], bool] | None,
             width: int = WINDOW_SEGMENTS, step: int = WINDOW_STEP) -> tuple[np.ndarray, dict[str, Any]]:
    """Slide windows of ``width`` segments by ``step`` over the plan, sweep after sweep, until ``deadline``.

    A window's result replaces its variables only when it is no worse: less
    violation of its rows, or as little and a lower J.
    """
    z = np.array(z0, dtype=float)
    segs = long.layout.segments
    cpts = long.layout.control_points(z)
    exposure = long.exposure(cpts, np.arange(len(long.times_s)))
    stats: dict[str, Any] = {"sweeps": 0, "windows": 0, "evaluations": 0, "accepted": 0,
                   "j_after_sweep": [float(long.weights @ np.exp(-exposure))]}
    offset = 0
    while time.perf_counter() < deadline and not (should_stop is not None and should_stop()):
        firsts = list(range(-offset if offset else 0, segs, step))
        for first in firsts:
            lo, hi = max(first, 0), min(first + width, segs)
            if hi <= lo:
                continue
            if time.perf_counter() > deadline or (should_stop is not None and should_stop()):
                break
            win = long.window(z, lo, hi - lo, exposure)
            w0 = z[win.cols]
            g0, _ = win.cons(w0)
            v0, j0 = float(max(0.0, -g0.min())), win.value(w0)
            out = solve(win, w0, max_evaluations=WINDOW_EVALUATIONS, deadline=deadline, should_stop=should_stop)
            w1, j1, v1 = out.z, win.value(out.z), out.max_violation
            if win.best is not None and (v1 > FEASIBLE or win.best[0] < j1):
                j1, w1, v1 = win.best[0], win.best[1], 0.0
            stats["windows"] += 1
            stats["evaluations"] += out.evaluations
            feasible0, feasible1 = v0 <= FEASIBLE, v1 <= FEASIBLE
            better = (feasible1 and (not feasible0 or j1 < j0)) or (not feasible0 and v1 < v0)
            if better:
                z[win.cols] = w1
                new_pts = long.layout.control_points(z)
                exposure = win.fixed + long.exposure(new_pts, win.rows)
                stats["accepted"] += 1
        stats["sweeps"] += 1
        stats["j_after_sweep"].append(float(long.weights @ np.exp(-exposure)))
        offset = (offset + 1) % step if step > 1 else 0
    return z, stats


def candidate(long: Long, z: np.ndarray, label: str, outcome: Outcome) -> Candidate:
    """Certify every segment (independently of the solver) and report J on every cell."""
    ctx, lay = long.ctx, long.layout
    m = ctx.mission
    tf = m.nominal_duration_s
    cpts = lay.control_points(z)
    bounds, _ = certify_segments(lay.split_segments(cpts), lay.durations(tf), hull_degree=hull_degree(m, lay.degree),
                                 circles=m.circles(), polygons=m.polygons(), area=ctx.area)
    report = objective_for(ctx, lay.degree, stage="report", sample_bases=(long.big_b, long.big_d))
    objective = float(report.value(cpts, tf))
    return Candidate(lay.degree, label, cpts, tf, objective, objective, bounds, violations(m, bounds), outcome,
                     fractions=lay.fractions)


def plan_windowed(ctx: Context, layout: CompositeLayout, *, deadline: float,
                  should_stop: Callable[[], bool] | None, warm: Pieces | None = None) -> list[Candidate]:
    """The certified start (the best fitted sweep, or ``warm``) and its windowed optimum (the latter first)."""
    t0 = time.perf_counter()
    long = long_plan(ctx, layout)
    reserve = CERTIFY_RESERVE * max(deadline - t0, 0.0)
    label, z0 = start_of(long, deadline=deadline - reserve, warm=warm)
    segs = layout.segments
    start_out = Outcome(z0, "start", "fitted sweep", 0, 0, time.perf_counter() - t0, _score(long, z0)[0])
    z, stats = optimise(long, z0, deadline=deadline - reserve, should_stop=should_stop)
    violation, _ = _score(long, z)
    message = (f"{stats['sweeps']} sweeps of {stats['windows']} windows ({WINDOW_SEGMENTS} of {segs} segments), "
               f"{stats['accepted']} accepted")
    out = Outcome(z, "converged" if violation <= FEASIBLE else "stopped", message, stats["windows"],
                  stats["evaluations"], time.perf_counter() - t0, violation)
    return [candidate(long, z, f"windowed from {label} ({segs} segments)", out),
            candidate(long, z0, f"{label} ({segs} segments)", start_out)]
