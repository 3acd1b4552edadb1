"""Plan a mission: the degree ladder, composite plans, warm starts, and the plan file of the best certified plan.

The pieces live along their seams: :mod:`planner.planning.one_curve` (one curve of one
degree: layout, program, guesses, solves), :mod:`planner.planning.detection_first`
(the detection-first stages), :mod:`planner.planning.composite_plan` (several C2
segments), :mod:`planner.program.assemble` (objectives and the limits check),
:mod:`planner.errors` (one base error).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from planner.curves import bernstein
from planner.curves.trajectory import CompositeTrajectory
from planner.errors import PlanCancelled, WarmStartError
from planner.formats.mission import Mission
from planner.formats.planfile import Certificate, PlanFile, SolverReport, segment_of
from planner.planning.composite_plan import (
    Pieces,
    auto_composite_count,
    make_layout,
    plan_segments,
    segment_count,
    segment_degree,
    windowed,
)
from planner.planning.one_curve import solve_degree
from planner.planning.pattern_guard import no_worse_than_warm, plan_with_patterns
from planner.planning.windowed import plan_windowed
from planner.program.assemble import (
    Candidate,
    hull_degree,
    stopped,
    wide_prior,
)
from planner.program.context import Context, build_context
from planner.program.solver import one_blas_thread

Progress = Callable[[float, str], None]

AUTO_DEGREES = (4, 6, 8, 10, 12)
AUTO_DEGREES_WIDE = (4, 8, 12, 16, 20, 24, 28)
FALLBACK_HULL_DEGREE = 40
COMPOSITE_SHARE_SINGLE = 0.4  # segments "auto": the single-curve ladder's share of the budget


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
    tried: list[dict[str, object]] = field(default_factory=list)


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
    where the mission starts. A detection plan is never worse than a warm start
    that is itself a certified plan of the mission: that start is returned as it
    was given when the solve ends above it (a budget cut short on a busy machine).

    ``planner.segments`` above 1 plans a composite plan (plan file v2); with
    ``"auto"`` the single-curve ladder runs on part of the budget and a
    composite plan started from its best curve (and the other composite
    starts) on the rest, and the better certified plan is kept. A detection plan
    of more than 16 segments (a long flight with ``"auto"``: one segment per
    150 m of path) skips the single curve and is optimised a window of segments
    at a time from the best sweep of the likeliest part of the prior
    (:mod:`planner.planning.windowed`).

    BLAS runs single-threaded meanwhile: the planner's matrices are small, and
    BLAS threads only add scheduling noise (measured: up to 2x on the median
    time on 2 cores) and compete with the service's other work.
    """
    t0 = time.perf_counter()
    with one_blas_thread():
        warm = _checked_warm(mission, warm_start)
        result = plan_with_patterns(
            mission, warm=warm, plan_file=candidate_plan_file, result_type=PlanResult,
            solve=lambda m, start: _plan_mission(m, progress=progress, should_stop=should_stop, warm=warm,
                                                 pattern_start=start))
        return no_worse_than_warm(mission, warm, result, plan_file=candidate_plan_file, result_type=PlanResult, t0=t0)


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
    pattern_start: Pieces | None = None,
) -> PlanResult:
    t_start = time.perf_counter()
    opts = mission.planner
    deadline = t_start + opts.time_budget_s
    ctx = build_context(mission)
    segments = segment_count(ctx)
    composite_warm = warm if warm is not None else pattern_start  # the best pattern starts composite solves
    long = auto_composite_count(ctx) if opts.segments == "auto" else segments
    if windowed(ctx, long):
        return _plan_composite(ctx, long, None, [], 0, warm=composite_warm, t_start=t_start, deadline=deadline,
                               progress=progress, should_stop=should_stop)
    if segments > 1:
        return _plan_composite(ctx, segments, None, [], 0, warm=composite_warm, t_start=t_start, deadline=deadline,
                               progress=progress, should_stop=should_stop)
    composite_later = opts.segments == "auto" and auto_composite_count(ctx) > 1
    single_deadline = t_start + COMPOSITE_SHARE_SINGLE * opts.time_budget_s if composite_later else deadline
    degrees = _degrees(mission, ctx)
    report = progress or (lambda fraction, message: None)
    best: Candidate | None = None
    tried: list[dict[str, object]] = []
    evaluations = 0
    for step, n in enumerate(degrees):
        if should_stop is not None and should_stop():
            break
        if time.perf_counter() > single_deadline and best is not None:
            break
        report(step / len(degrees), f"degree {n}")
        warm_n = _elevate(best, n) if best is not None else _warm_single(warm, n, mission)
        for cand in solve_degree(ctx, n, warm=warm_n, deadline=single_deadline, should_stop=should_stop):
            evaluations += cand.outcome.evaluations
            tried.append({
                "degree": cand.degree, "guess": cand.guess, "objective": cand.objective,
                "feasible": cand.feasible, "status": cand.outcome.status,
            })
            if _better(cand, best):
                best = cand
    notes = []
    if (best is None or not best.feasible) and opts.elevation_degree < FALLBACK_HULL_DEGREE and not stopped(should_stop):
        # Elevation only tightens the hull (never loosens the certificate): when the requested
        # hull degree is too conservative to certify any plan, retry once with a finer hull.
        notes.append(f"elevation_degree raised from {opts.elevation_degree} to {FALLBACK_HULL_DEGREE} to certify")
        report(0.9, notes[-1])
        finer = mission.model_copy(update={"planner": opts.model_copy(update={"elevation_degree": FALLBACK_HULL_DEGREE})})
        ctx_f = build_context(finer)
        for n in degrees:
            for cand in solve_degree(ctx_f, n, warm=_elevate(best, n) if best else None, deadline=deadline + opts.time_budget_s, should_stop=should_stop):
                evaluations += cand.outcome.evaluations
                tried.append({"degree": cand.degree, "guess": cand.guess + " (hull 40)", "objective": cand.objective,
                              "feasible": cand.feasible, "status": cand.outcome.status})
                if _better(cand, best):
                    best = cand
                    mission_used = finer
        if best is not None and best.feasible:
            mission = mission_used
    if composite_later and not stopped(should_stop):
        return _plan_composite(ctx, auto_composite_count(ctx), best, tried, evaluations, warm=composite_warm,
                               t_start=t_start, deadline=deadline, progress=progress, should_stop=should_stop,
                               notes=notes)
    report(1.0, "certified" if best is not None and best.feasible else "done")
    if best is None:
        raise PlanCancelled("planning was cancelled before the first solve finished")
    plan = candidate_plan_file(mission, best, evaluations=evaluations, time_s=time.perf_counter() - t_start, notes=notes)
    message = "certified feasible" if best.feasible else "infeasible: " + "; ".join(best.violations)
    return PlanResult(best.feasible, message, plan, best.objective, tried)


def _plan_composite(
    ctx: Context, segments: int, single: Candidate | None, tried: list[dict[str, object]], evaluations: int, *,
    warm: Pieces | None, t_start: float, deadline: float, progress: Progress | None,
    should_stop: Callable[[], bool] | None, notes: list[str] | None = None,
) -> PlanResult:
    """Composite plans of ``segments`` segments; the best certified of them and ``single`` is kept."""
    report = progress or (lambda fraction, message: None)
    report(0.5 if single is not None else 0.0, f"{segments} segments")
    best = single
    if windowed(ctx, segments):  # a long plan: a window of segments at a time, from the best sweep
        found = plan_windowed(ctx, make_layout(ctx, segments, segment_degree(ctx)), deadline=deadline,
                              should_stop=should_stop, warm=warm)
    else:
        found = plan_segments(ctx, segments, single=single, warm=warm, deadline=deadline, should_stop=should_stop)
    for cand in found:
        evaluations += cand.outcome.evaluations
        tried.append({"degree": cand.degree, "segments": cand.segments, "guess": cand.guess,
                      "objective": cand.objective, "feasible": cand.feasible, "status": cand.outcome.status})
        if _better(cand, best):
            best = cand
    report(1.0, "certified" if best is not None and best.feasible else "done")
    if best is None:
        raise PlanCancelled("planning was cancelled before the first solve finished")
    plan = candidate_plan_file(ctx.mission, best, evaluations=evaluations, time_s=time.perf_counter() - t_start, notes=notes or [])
    message = "certified feasible" if best.feasible else "infeasible: " + "; ".join(best.violations)
    return PlanResult(best.feasible, message, plan, best.objective, tried)


def _warm_single(warm: Pieces | None, n: int, mission: Mission) -> np.ndarray | None:
    """A warm start for one degree-n curve: a single piece of degree <= n elevated exactly, anything
    else (several segments, a higher degree) fitted by least squares to its samples."""
    if warm is None:
        return None
    if len(warm) == 1 and len(warm[0][0]) - 1 <= n:
        return bernstein.elevate(warm[0][0], n)
    traj = CompositeTrajectory.from_pieces(warm)
    s = np.linspace(0.0, 1.0, 8 * (n + 1))
    points = traj.position(s * traj.duration_s)
    cpts, *_ = np.linalg.lstsq(bernstein.basis_matrix(n, s), points, rcond=None)
    cpts[0] = points[0]
    return cpts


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


def candidate_plan_file(m: Mission, c: Candidate, *, evaluations: int, time_s: float, notes: list[str]) -> PlanFile:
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
    version: Literal[1, 2] = 1
    degree, points, segments = None, None, None
    if c.segments > 1:
        pieces = np.asarray(c.cpts).reshape(c.segments, c.degree + 1, 2)
        version = 2
        segments = [segment_of(p, f * c.duration_s) for p, f in zip(pieces, c.fractions, strict=True)]
    else:
        degree, points = c.degree, [(float(x), float(y)) for x, y in c.cpts]
    return PlanFile(
        mission=m.name, duration_s=c.duration_s, version=version, degree=degree, control_points_m=points,
        segments=segments,
        objective=c.objective, objective_kind=m.planner.objective, feasible=c.feasible,
        certificate=cert, solver=solver,
        message="certified feasible" if c.feasible else "infeasible: " + "; ".join(c.violations),
    )
