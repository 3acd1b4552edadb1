"""Plan a mission: choose degrees and initial guesses, solve, certify, keep the best certified plan."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from threadpoolctl import ThreadpoolController

from planner import bernstein, guesses
from planner.build import (
    Candidate,
    hull_degree,
    objective_for,
    objective_scale,
    violations,
    wide_prior,
)
from planner.certify import certify
from planner.composite_plan import Pieces, auto_composite_count, plan_segments, segment_count
from planner.constraints import Clearance, Dynamics
from planner.errors import PlanCancelled, WarmStartError
from planner.layout import Layout
from planner.mission import Mission
from planner.objective import ProximityObjective
from planner.planfile import Certificate, PlanFile, SolverReport, segment_of
from planner.problem import Context, build_context
from planner.solver import STALL_RTOL, Outcome, Program, solve

Progress = Callable[[float, str], None]

AUTO_DEGREES = (4, 6, 8, 10, 12)
AUTO_DEGREES_WIDE = (4, 8, 12, 16, 20, 24, 28)
FALLBACK_HULL_DEGREE = 40
COMPOSITE_SHARE_SINGLE = 0.4  # segments "auto": the single-curve ladder's share of the budget
SEED_FTOL = 1e-7  # the detection-first stage seeds the final solve: J to 1e-7 is plenty
PROJECTION_FTOL = 1e-4  # the projection's objective is a squared distance in (10 m)^2: 1e-4 is 10 cm^2
PROJECTION_EVALUATIONS = 500


@dataclass(frozen=True)
class PlanResult:
    """Result of :func:`plan_mission` (python-control ``optimal`` style).

    ``success`` is True only for a certified feasible plan; ``message`` says
    which limit fails otherwise. ``plan`` is the plan file v1 either way.
    """

    success: bool
    message: str
    plan: PlanFile
    objective: float | None
    tried: list[dict] = field(default_factory=list)


def plan_mission(
    mission: Mission,
    *,
    progress: Progress | None = None,
    should_stop: Callable[[], bool] | None = None,
    warm_start: Pieces | None = None,
) -> PlanResult:
    """Plan ``mission``: the certified plan with the lowest objective among all tries.

    ``warm_start`` is an earlier plan to start from (a receding-horizon replan
    passes what is left of the plan in flight): its ``(control points
    (n + 1, 2), duration_s)`` pieces, one for a single curve or one per
    segment (``PlanFile.pieces()`` gives them). It is tried first, refitted to
    the mission's segments and degree when they differ; it needs to start
    where the mission starts.

    ``planner.segments`` above 1 plans a composite plan (plan file v2); with
    ``"auto"`` the single-curve ladder runs on part of the budget and a
    composite plan started from its best curve (and the other composite
    starts) on the rest, and the better certified plan is kept.

    BLAS runs single-threaded meanwhile: the planner's matrices are small, and
    BLAS threads only add scheduling noise (measured: up to 2x on the median
    time on 2 cores) and compete with the service's other work.
    """
    with _blas_controller().limit(limits=1, user_api="blas"):
        return _plan_mission(mission, progress=progress, should_stop=should_stop, warm=_checked_warm(mission, warm_start))


@lru_cache(maxsize=1)
def _blas_controller() -> ThreadpoolController:
    return ThreadpoolController()


def _checked_warm(mission: Mission, warm: Pieces | None) -> Pieces | None:
    if warm is None:
        return None
    pieces = [(np.asarray(c, dtype=float), float(t)) for c, t in warm]
    if not pieces:
        raise WarmStartError("warm_start needs at least one (control points, duration_s) piece")
    for k, (c, t) in enumerate(pieces):
        if c.ndim != 2 or c.shape[1] != 2 or len(c) < 2 or not np.isfinite(c).all():
            raise WarmStartError(f"warm_start piece {k}: control points must be finite (n + 1, 2) with n >= 1, got {c.shape}")
        if not (math.isfinite(t) and t > 0):
            raise WarmStartError(f"warm_start piece {k}: duration_s must be > 0, got {t}")
    gap = float(np.linalg.norm(pieces[0][0][0] - np.asarray(mission.start.position_m, dtype=float)))
    if gap > 1e-6 * max(1.0, float(np.abs(pieces[0][0][0]).max())):
        raise WarmStartError(f"warm_start begins {gap:.3f} m from the mission's start position")
    return pieces


def _plan_mission(
    mission: Mission, *, progress: Progress | None, should_stop: Callable[[], bool] | None, warm: Pieces | None,
) -> PlanResult:
    t_start = time.perf_counter()
    opts = mission.planner
    deadline = t_start + opts.time_budget_s
    ctx = build_context(mission)
    segments = segment_count(ctx)
    if segments > 1:
        return _plan_composite(ctx, segments, None, [], 0, warm=warm, t_start=t_start, deadline=deadline,
                               progress=progress, should_stop=should_stop)
    composite_later = opts.segments == "auto" and auto_composite_count(ctx) > 1
    single_deadline = t_start + COMPOSITE_SHARE_SINGLE * opts.time_budget_s if composite_later else deadline
    degrees = _degrees(mission, ctx)
    report = progress or (lambda fraction, message: None)
    best: Candidate | None = None
    tried: list[dict] = []
    evaluations = 0
    for step, n in enumerate(degrees):
        if should_stop is not None and should_stop():
            break
        if time.perf_counter() > single_deadline and best is not None:
            break
        report(step / len(degrees), f"degree {n}")
        warm_n = _elevate(best, n) if best is not None else _warm_single(warm, n, mission)
        for cand in _solve_degree(ctx, n, warm=warm_n, deadline=single_deadline, should_stop=should_stop):
            evaluations += cand.outcome.evaluations
            tried.append({
                "degree": cand.degree, "guess": cand.guess, "objective": cand.objective,
                "feasible": cand.feasible, "status": cand.outcome.status,
            })
            if _better(cand, best):
                best = cand
    notes = []
    if (best is None or not best.feasible) and opts.elevation_degree < FALLBACK_HULL_DEGREE and not _stopped(should_stop):
        # Elevation only tightens the hull (never loosens the certificate): when the requested
        # hull degree is too conservative to certify any plan, retry once with a finer hull.
        notes.append(f"elevation_degree raised from {opts.elevation_degree} to {FALLBACK_HULL_DEGREE} to certify")
        report(0.9, notes[-1])
        finer = mission.model_copy(update={"planner": opts.model_copy(update={"elevation_degree": FALLBACK_HULL_DEGREE})})
        ctx_f = build_context(finer)
        for n in degrees:
            for cand in _solve_degree(ctx_f, n, warm=_elevate(best, n) if best else None, deadline=deadline + opts.time_budget_s, should_stop=should_stop):
                evaluations += cand.outcome.evaluations
                tried.append({"degree": cand.degree, "guess": cand.guess + " (hull 40)", "objective": cand.objective,
                              "feasible": cand.feasible, "status": cand.outcome.status})
                if _better(cand, best):
                    best = cand
                    mission_used = finer
        if best is not None and best.feasible:
            mission = mission_used
    if composite_later and not _stopped(should_stop):
        return _plan_composite(ctx, auto_composite_count(ctx), best, tried, evaluations, warm=warm, t_start=t_start,
                               deadline=deadline, progress=progress, should_stop=should_stop, notes=notes)
    report(1.0, "certified" if best is not None and best.feasible else "done")
    if best is None:
        raise PlanCancelled("planning was cancelled before the first solve finished")
    plan = _plan_file(mission, best, evaluations=evaluations, time_s=time.perf_counter() - t_start, notes=notes)
    message = "certified feasible" if best.feasible else "infeasible: " + "; ".join(best.violations)
    return PlanResult(best.feasible, message, plan, best.objective, tried)


def _plan_composite(
    ctx: Context, segments: int, single: Candidate | None, tried: list[dict], evaluations: int, *,
    warm: Pieces | None, t_start: float, deadline: float, progress: Progress | None,
    should_stop: Callable[[], bool] | None, notes: list[str] | None = None,
) -> PlanResult:
    """Composite plans of ``segments`` segments; the best certified of them and ``single`` is kept."""
    report = progress or (lambda fraction, message: None)
    report(0.5 if single is not None else 0.0, f"{segments} segments")
    best = single
    for cand in plan_segments(ctx, segments, single=single, warm=warm, deadline=deadline, should_stop=should_stop):
        evaluations += cand.outcome.evaluations
        tried.append({"degree": cand.degree, "segments": cand.segments, "guess": cand.guess,
                      "objective": cand.objective, "feasible": cand.feasible, "status": cand.outcome.status})
        if _better(cand, best):
            best = cand
    report(1.0, "certified" if best is not None and best.feasible else "done")
    if best is None:
        raise PlanCancelled("planning was cancelled before the first solve finished")
    plan = _plan_file(ctx.mission, best, evaluations=evaluations, time_s=time.perf_counter() - t_start, notes=notes or [])
    message = "certified feasible" if best.feasible else "infeasible: " + "; ".join(best.violations)
    return PlanResult(best.feasible, message, plan, best.objective, tried)


def _warm_single(warm: Pieces | None, n: int, mission: Mission) -> np.ndarray | None:
    """A one-piece warm start of degree <= n for the single-curve ladder (elevated), else None."""
    if warm is None or len(warm) != 1 or len(warm[0][0]) - 1 > n:
        return None
    return bernstein.elevate(warm[0][0], n)


def _stopped(should_stop: Callable[[], bool] | None) -> bool:
    return should_stop is not None and should_stop()


def _degrees(mission: Mission, ctx: Context) -> list[int]:
    """The degrees to try: the mission's, or for ``"auto"`` a ladder chosen by the prior's spread.

    A wide prior (much larger than the camera footprint) rewards long sweeping
    paths, which need high degrees; a concentrated one is served by low ones.
    """
    deg = mission.planner.degree
    if deg != "auto":
        return [int(deg)]
    if mission.planner.objective == "detection":
        return list(AUTO_DEGREES_WIDE if wide_prior(ctx) else AUTO_DEGREES)
    return [4, 6, 8]


def _better(a: Candidate, b: Candidate | None) -> bool:
    if b is None:
        return True
    if a.feasible != b.feasible:
        return a.feasible
    if a.feasible:
        return a.cost < b.cost - 1e-12
    return a.outcome.max_violation < b.outcome.max_violation


def _elevate(best: Candidate, n: int) -> np.ndarray | None:
    if best.degree > n:
        return None
    return bernstein.elevate(best.cpts, n)


def _layout(ctx: Context, n: int) -> Layout:
    m = ctx.mission
    return Layout(
        degree=n, start_m=ctx.start, psi0_rad=m.start_psi_rad, goal_m=ctx.goal,
        free_duration=m.free_duration is not None,
    )


def _program(ctx: Context, n: int, layout: Layout) -> Program:
    """The final program of degree ``n``: the mission's objective, dynamics, obstacles and bounds."""
    m = ctx.mission
    lim = m.limits
    dyn = Dynamics(
        degree=n, hull_degree=hull_degree(m, n), v_min_m_s=lim.v_min_m_s, v_max_m_s=lim.v_max_m_s,
        omega_max_rad_s=math.radians(lim.turn_rate_max_deg_s),
    )
    clearance = None
    if m.obstacles:
        clearance = Clearance(degree=n, circles=m.circles(), polygons=m.polygons(), safety_m=m.safety_distance_m)
    free = m.free_duration
    tf_range = (free.min_s, free.max_s) if free is not None else None
    area = ctx.area if m.planner.keep_in_area else None
    return Program(
        layout=layout, objective=objective_for(ctx, n, stage="final"), dynamics=dyn, clearance=clearance,
        fixed_duration_s=m.nominal_duration_s,
        duration_weight=free.weight if free is not None else 0.0,
        bounds=layout.bounds(area, tf_range=tf_range),
        objective_scale=objective_scale(ctx),
    )


def _initial_guesses(ctx: Context, n: int, layout: Layout) -> list[tuple[str, np.ndarray]]:
    m = ctx.mission
    reach = 0.5 * m.limits.v_max_m_s * m.nominal_duration_s
    end = ctx.goal if ctx.goal is not None else guesses.default_end(ctx.start, m.start_psi_rad, reach_m=reach, area=ctx.area)
    out = [("straight", guesses.straight(ctx.start, end, n))]
    offset = _bow_offset(ctx, end)
    if offset > 0:
        out += [("bow-left", guesses.bowed(ctx.start, end, n, offset)), ("bow-right", guesses.bowed(ctx.start, end, n, -offset))]
    if m.planner.objective == "detection" and n >= 6 and wide_prior(ctx):
        length = 0.85 * m.limits.v_max_m_s * m.nominal_duration_s
        for lobes in range(2, n // 3 + 1):
            out.append((f"sweep-{lobes}", guesses.sweep(ctx.start, end, n, lobes=lobes, length_m=length, area=ctx.area)))
    if offset > 0 and m.planner.objective != "detection":
        out.insert(0, ("shortest", guesses.fit_polyline(_shortest_polyline(ctx, end), n, start=ctx.start, end=ctx.goal)))
    if m.planner.initial_guess == "graph" and ctx.prior is not None:
        path = guesses.graph_path(ctx.grid.cells_xy, ctx.free, ctx.prior, ctx.start, ctx.goal, reach_m=m.limits.v_max_m_s * m.nominal_duration_s)
        out.insert(0, ("graph", guesses.fit_polyline(path, n, start=ctx.start, end=ctx.goal)))
    return out


def _inflated_free(ctx: Context) -> np.ndarray:
    """Free grid nodes at least the safety distance plus one cell away from every obstacle."""
    from planner.geometry import polygon_signed_distance

    margin = ctx.mission.safety_distance_m + 0.5 * max(ctx.grid.dx_m, ctx.grid.dy_m)
    cells = ctx.grid.cells_xy
    clear = np.full(len(cells), np.inf)
    for cx, cy, r in ctx.mission.circles():
        clear = np.minimum(clear, np.hypot(cells[:, 0] - cx, cells[:, 1] - cy) - r)
    for poly in ctx.mission.polygons():
        clear = np.minimum(clear, polygon_signed_distance(cells, poly))
    return (clear > margin).reshape(ctx.grid.shape)


def _bow_offset(ctx: Context, end: np.ndarray) -> float:
    """Sideways offset that clears the obstacles the straight line crosses (0 if it crosses none)."""
    m = ctx.mission
    line = guesses.straight(ctx.start, end, 1)
    samples = bernstein.evaluate(line, np.linspace(0, 1, 200))
    hit = ctx.obstacles.contains(samples)
    if not hit.any():
        return 0.0
    sizes = [r for *_, r in m.circles()] + [0.5 * float(np.ptp(p, axis=0).max()) for p in m.polygons()]
    return 1.2 * (max(sizes) + m.safety_distance_m)


def _solve_degree(
    ctx: Context, n: int, *, warm: np.ndarray | None, deadline: float, should_stop: Callable[[], bool] | None
) -> list[Candidate]:
    """Solve degree ``n`` from a primary set of starts, falling back to the rest if none certifies.

    Primary starts: the lower-degree optimum elevated (when there is one), then
    by ``initial_guess``: ``detection_first`` runs the detection-first stages
    (:func:`_detection_first`, which solves its own final programs);
    ``graph`` the graph seed; ``straight`` the straight line and, when it
    crosses an obstacle, the bowed lines on both sides (and serpentines for a
    wide prior). Length and feasibility objectives start from the shortest
    grid path when the straight line is blocked: it picks the side of every
    obstacle at once.
    """
    m = ctx.mission
    layout = _layout(ctx, n)
    final = _program(ctx, n, layout)
    tf0 = m.nominal_duration_s
    max_eval = m.planner.max_evaluations
    guess_list = _initial_guesses(ctx, n, layout)
    named = dict(guess_list)
    primary: list[tuple[str, np.ndarray]] = [("elevated", warm)] if warm is not None else []
    kind, seed = m.planner.objective, m.planner.initial_guess
    results: list[Candidate] = []
    if kind == "detection" and seed == "detection_first" and warm is None:
        results = _detection_first(ctx, n, layout, final, guess_list, deadline=deadline, should_stop=should_stop)
    elif kind == "detection" and seed == "graph" and "graph" in named:
        primary.append(("graph", named["graph"]))
    elif kind != "detection" and "shortest" in named:
        primary.append(("shortest", named["shortest"]))
    elif kind == "detection":
        primary += [(label, c) for label, c in guess_list if label not in ("graph", "shortest")]
    else:
        primary.append(("straight", named["straight"]))
    if warm is not None and kind == "detection" and seed != "detection_first":
        primary += [(label, c) for label, c in guess_list if label.startswith(("sweep", "bow"))]
    primary = list({label: (label, c) for label, c in primary}.values())  # each start once
    fallback = [(label, c) for label, c in guess_list if label not in {p[0] for p in primary}]
    reference = _reference_length(ctx) if kind == "length" else None
    for group in (primary, fallback):
        if _settled(results, reference):
            break  # the fallback starts only run when no primary start certified well
        for label, cpts in group:
            if _stopped(should_stop) or (results and time.perf_counter() > deadline):
                return results
            # later starts get a budget relative to the first solve: a start that needs many times
            # more work than the first is rarely the better one, and it must not dominate the time
            first = results[0] if results else None
            converged = first is not None and first.feasible and first.outcome.status == "converged"
            cap = min(max_eval, max(200, 5 * first.outcome.evaluations)) if converged else max_eval
            out = solve(final, layout.pack(cpts, tf0), max_evaluations=cap, deadline=deadline,
                        should_stop=should_stop, stall_rtol=STALL_RTOL if kind == "length" else None)
            results.append(_candidate(ctx, n, label, final, out))
    return results


def _detection_first(
    ctx: Context, n: int, layout: Layout, final: Program, guess_list: list[tuple[str, np.ndarray]],
    *, deadline: float, should_stop: Callable[[], bool] | None,
) -> list[Candidate]:
    """The thesis's detection-first continuation (ODO), made safe for obstacles.

    Stage 1 maximises detection with the wide heading-free footprint and no
    obstacles: it has a pull towards the prior mass from anywhere, so its
    optimum hardly depends on the start (solved once, from the straight line).
    Stage 2 projects that optimum onto the obstacles' clearance: the nearest
    curve, in control points, that clears every obstacle. The final solve of
    the true J starts there. A projection keeps the camera on the mass where
    a short-footprint stage could lose it (this replaced one, which did on
    the free-goal scenario), and costs a fraction of a detection solve.

    The straight projection picks the nearer side of each obstacle; the bowed
    ones (the other sides) are only tried when the final solve fails from it:
    it ends infeasible, worse than its start, or blind (its camera sees no
    prior mass, where J is flat).
    """
    m = ctx.mission
    tf0, max_eval = m.nominal_duration_s, m.planner.max_evaluations
    named = dict(guess_list)
    z1 = wide_optimum(ctx, n, final, named["straight"], deadline=deadline, should_stop=should_stop)
    c1 = layout.control_points(z1)

    def merit(z: np.ndarray) -> float:  # the true J plus a penalty on the constraints still violated
        return final.fun(z)[0] + 10.0 * max(0.0, -float(final.cons(z)[0].min()))

    def projected(z0: np.ndarray) -> np.ndarray:
        return project_clear(final, z0, deadline=deadline, should_stop=should_stop)

    blind_j = float(ctx.prior.sum())  # J of a path whose camera sees no cell: a flat start for the final J
    results: list[Candidate] = []

    def final_from(label: str, zp: np.ndarray) -> bool:
        start_j = final.fun(zp)[0]
        out = solve(final, zp, max_evaluations=max_eval, deadline=deadline, should_stop=should_stop)
        cand = _candidate(ctx, n, f"detection_first({label})", final, out)
        results.append(cand)
        # done: a certified plan that sees the prior, at least as good as its start
        return cand.feasible and cand.cost <= start_j + 1e-9 and cand.objective < blind_j * (1.0 - 1e-6)

    if final_from("straight", projected(z1)) or final.clearance is None:
        return results
    # the nearer side failed: the other sides, best first by the merit of their projected starts
    sides = [(label, projected(layout.pack(c1 + (cpts - named["straight"]), tf0))) for label, cpts in guess_list
             if label.startswith("bow")]
    sides.sort(key=lambda item: merit(item[1]))
    for label, zp in sides:
        if _stopped(should_stop) or time.perf_counter() > deadline or final_from(label, zp):
            break
    return results


def wide_optimum(
    ctx: Context, n: int, final: Program, start_cpts: np.ndarray, *,
    deadline: float | None = None, should_stop: Callable[[], bool] | None = None,
) -> np.ndarray:
    """Detection-first stage 1: maximise detection with the wide heading-free footprint, obstacles ignored."""
    m = ctx.mission
    wide = final.with_objective(objective_for(ctx, n, stage="odo"), clearance=False)
    return solve(wide, final.layout.pack(start_cpts, m.nominal_duration_s), max_evaluations=m.planner.max_evaluations,
                 deadline=deadline, should_stop=should_stop, ftol=SEED_FTOL).z


def project_clear(
    final: Program, z0: np.ndarray, *, deadline: float | None = None, should_stop: Callable[[], bool] | None = None,
) -> np.ndarray:
    """Detection-first stage 2: the nearest curve (in control points) to ``z0`` that clears the obstacles.

    The dynamics rows are left to the final solve: stage 1 met them already,
    and without them a projection costs a few milliseconds.
    """
    if final.clearance is None:
        return z0
    target = ProximityObjective(final.layout.control_points(z0))
    return solve(final.with_objective(target, dynamics=False), z0, max_evaluations=PROJECTION_EVALUATIONS,
                 deadline=deadline, should_stop=should_stop, ftol=PROJECTION_FTOL).z


def _settled(results: list[Candidate], reference_m: float | None) -> bool:
    """A certified result exists (and, for path length, is not far above the grid path's length)."""
    ok = [c for c in results if c.feasible]
    if not ok:
        return False
    if reference_m is None:
        return True
    # the 8-connected grid path around inflated obstacles is a few percent longer than the
    # best smooth path; a result well above it sits in a poor local optimum
    return min(c.objective for c in ok) <= 1.02 * reference_m


def _reference_length(ctx: Context) -> float | None:
    end = ctx.goal
    if end is None or not ctx.mission.obstacles:
        return None
    path = _shortest_polyline(ctx, end)
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


# memo of shortest grid paths; each entry keeps its context alive, so an id is never reused
_SHORTEST: dict[tuple[int, bytes], tuple[Context, np.ndarray]] = {}


def _shortest_polyline(ctx: Context, end: np.ndarray) -> np.ndarray:
    """Shortest grid path from the start to ``end`` around the inflated obstacles (memoised per context)."""
    key = (id(ctx), end.tobytes())
    hit = _SHORTEST.get(key)
    if hit is None or hit[0] is not ctx:
        if len(_SHORTEST) > 16:
            _SHORTEST.clear()
        path = guesses.graph_path(ctx.grid.cells_xy, _inflated_free(ctx), None, ctx.start, end, reach_m=np.inf)
        hit = _SHORTEST[key] = (ctx, path)
    return hit[1]


def _candidate(ctx: Context, n: int, label: str, program: Program, out: Outcome) -> Candidate:
    m = ctx.mission
    cpts, tf = program.split(out.z)
    bounds = certify(
        cpts, tf, hull_degree=hull_degree(m, n), circles=m.circles(), polygons=m.polygons(),
        area=ctx.area,
    )
    objective = float(program.objective.value(cpts, tf))
    if m.planner.objective == "detection":  # report J on every cell, not the pruned set
        objective = float(objective_for(ctx, n, stage="report").value(cpts, tf))
    cost = objective + program.duration_weight * tf * program.layout.free_duration
    return Candidate(n, label, cpts, tf, objective, cost, bounds, violations(m, bounds), out)


def _plan_file(m: Mission, c: Candidate, *, evaluations: int, time_s: float, notes: list[str]) -> PlanFile:
    b = c.bounds
    turn = None
    if b.turn_rate_max_rad_s is not None:
        turn = math.degrees(b.turn_rate_max_rad_s) if math.isfinite(b.turn_rate_max_rad_s) else 1e9
    cert = Certificate(
        method=f"convex-hull, hull degree {hull_degree(m, c.degree)}, de Casteljau subdivision"
               + (f", each of {c.segments} segments" if c.segments > 1 else ""),
        speed_max_m_s=b.speed_max_m_s, speed_min_m_s=b.speed_min_m_s, turn_rate_max_deg_s=turn,
        clearance_min_m=b.clearance_min_m, in_area=b.in_area, accel_max_m_s2=b.accel_max_m_s2,
        violations=c.violations,
    )
    solver = SolverReport(
        status=c.outcome.status, iterations=c.outcome.iterations, evaluations=evaluations,
        time_s=round(time_s, 6), method="SLSQP", initial_guess=c.guess, message=c.outcome.message,
        notes=notes,
    )
    if c.segments > 1:
        pieces = np.asarray(c.cpts).reshape(c.segments, c.degree + 1, 2)
        curve = {"version": 2, "segments": [segment_of(p, f * c.duration_s) for p, f in zip(pieces, c.fractions, strict=True)]}
    else:
        curve = {"degree": c.degree, "control_points_m": [tuple(map(float, p)) for p in c.cpts]}
    return PlanFile(
        mission=m.name, duration_s=c.duration_s, **curve,
        objective=c.objective, objective_kind=m.planner.objective, feasible=c.feasible,
        certificate=cert, solver=solver,
        message="certified feasible" if c.feasible else "infeasible: " + "; ".join(c.violations),
    )
