"""Patterns in planning: a ``planner.pattern`` block's plan, and the guard that no plan is worse than the best pattern.

- A mission with ``planner.pattern`` gets that pattern, compiled and
  certified (:mod:`planner.patterns.plans`): no optimisation.
- Otherwise, for the detection objective with a fixed duration and
  ``segments: "auto"``, the best
  certified pattern (``auto``) is built first, on at most ``PATTERN_SHARE`` of
  the time budget; it is a start of the composite solve, and the plan
  returned is the optimised one only when its J is at least as good; else the
  pattern itself, and the message says so. When the mission's grid or time
  samples do not resolve the camera (:mod:`planner.program.resolved`), the
  pattern is chosen on the resolved mission (:func:`guard_pattern`), and the
  solve runs on the resolved mission (its J no longer pays for threading
  samples through the nodes; the plan's J is then computed on the mission's
  grid as every J is), and the optimised plan must also be at least as good as
  the pattern on a grid twice as fine again (``JUDGE_PER_RANGE``): a gain
  that only a coarse grid sees is not returned. The pattern search visits its
  candidates in a fixed order until its share of the budget runs out, so a
  larger budget never gives a worse pattern, and the returned J is never
  above it.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.curves.trajectory import CompositeTrajectory
from planner.formats.mission import Mission, MissionError
from planner.patterns.compile import Pieces, join_gaps
from planner.patterns.flight import PatternError
from planner.patterns.plans import (
    PatternPlan,
    best_pattern,
    layout_candidate,
    pieces_candidate,
    pieces_value,
)
from planner.program.context import Context, build_context
from planner.program.resolved import resolution, resolved_miss, resolved_mission

PATTERN_SHARE = 0.25  # of time_budget_s, at most, for the guard's pattern search
JUDGE_PER_RANGE = 8  # the judgement's grid: nodes and samples' travel an eighth of the camera's range apart


def guarded(mission: Mission) -> bool:
    """True when the planner compares its plan with the best pattern: detection, a prior, a fixed duration,
    and ``segments: "auto"`` (a pattern is a composite plan of its own segment count; a mission that asks
    for a number of segments gets that many)."""
    opts = mission.planner
    return (opts.objective == "detection" and mission.target is not None and mission.free_duration is None
            and opts.pattern is None and opts.segments == "auto")


def pattern_entry(pp: PatternPlan) -> dict[str, Any]:
    """The pattern's row in a result's ``tried`` list."""
    c = pp.candidate
    return {"degree": c.degree, "segments": c.segments, "guess": c.guess, "objective": c.objective,
            "feasible": c.feasible, "status": "pattern"}


def guard_pattern(mission: Mission, ctx: Context | None = None, *, deadline: float | None = None) -> PatternPlan:
    """The guard's pattern: the best certified ``auto`` pattern, ranked and chosen where the grid resolves the
    camera (:func:`planner.program.resolution`) when the mission's own grid does not, its candidate and J then
    on the mission's grid (``ctx``, when built). On a coarse grid a pattern can thread samples through the
    nodes: on the 1 km² wide mission's 20 m grid an expanding square 19.8 m apart is the best with J 0.732,
    but 0.743 resolved; the resolved ranking's pick, 27.7 m apart, is 0.726 there."""
    ctx = ctx if ctx is not None else build_context(mission)
    res = resolution(mission)
    if res.resolved:
        return best_pattern(ctx, deadline=deadline)
    pp = best_pattern(build_context(resolved_mission(mission, res)), deadline=deadline)
    cand = layout_candidate(ctx, pp.layout, pp.pieces, t0=time.perf_counter(),
                            accel=pp.layout.params.get("accel_max_m_s2"))
    return dataclasses.replace(pp, candidate=cand)


def plan_with_patterns(
    mission: Mission, *, warm: Pieces | None, solve: Callable[..., Any], plan_file: Callable[..., Any],
    result_type: type,
) -> Any:
    """Plan ``mission`` with patterns: ``solve(mission, pattern_start)`` optimises, ``plan_file(mission,
    candidate, evaluations=, time_s=, notes=)`` writes a plan file, ``result_type`` is :class:`PlanResult`."""
    t0 = time.perf_counter()
    opts = mission.planner
    if opts.pattern is not None:
        ctx = build_context(mission)
        try:
            named = best_pattern(ctx, opts.pattern)
        except PatternError as exc:
            raise MissionError([("planner.pattern", str(exc))]) from None
        return _result(mission, named, plan_file, result_type, t0, notes=[], tried=[pattern_entry(named)],
                       message=_pattern_message(named))
    if not guarded(mission):
        return solve(mission, None)
    ctx = build_context(mission)
    deadline = t0 + PATTERN_SHARE * opts.time_budget_s
    res = resolution(mission)
    try:
        pp: PatternPlan | None = guard_pattern(mission, ctx, deadline=deadline)
    except PatternError:
        pp = None
    if pp is None or not pp.feasible:
        return solve(mission, None)
    left = max(opts.time_budget_s - (time.perf_counter() - t0), 0.05 * opts.time_budget_s)
    rest = mission.model_copy(update={"planner": opts.model_copy(update={"time_budget_s": left})})
    if res.resolved:
        result = solve(rest, pp.pieces if warm is None else None)
    else:  # optimise where the grid resolves the camera; J as every J, on the mission's grid
        result = solve(resolved_mission(rest, res), pp.pieces if warm is None else None)
        if result.success and result.objective is not None:
            j = pieces_value(ctx, result.plan.pieces())
            result = dataclasses.replace(result, objective=j, plan=result.plan.model_copy(update={"objective": j}))
            result.plan.solver.notes = [*getattr(result.plan.solver, "notes", []),
                                        f"optimised on a grid that resolves the camera ({res.cell_m:.3g} m nodes, "
                                        f"{res.step_m:.3g} m between samples); J on the mission's grid"]
    result.tried.append(pattern_entry(pp))
    note = f"best certified pattern: {pp.layout.label}, J {pp.objective:.6f} ({pp.time_s:.2f} s)"
    notes = [note]
    better = result.success and result.objective is not None and result.objective <= pp.objective
    why = (f"the optimised plan's J {result.objective:.6f} is worse" if result.success
           else f"the optimised plan is not certified ({result.message})")
    if better:
        judged = resolved_judgement(mission, result.plan.pieces(), pp.pieces)
        if judged is not None:
            notes.append(judged.note)
            if judged.plan > judged.pattern:
                better = False
                why = (f"the optimised plan's J {result.objective:.6f} is below the pattern's only on the mission's "
                       f"grid: {judged.where}, its J {judged.plan:.6f} is above the pattern's {judged.pattern:.6f}")
    if better:
        solver = result.plan.solver
        solver.notes = [*getattr(solver, "notes", []), *notes]
        solver.time_s = round(time.perf_counter() - t0, 6)  # the pattern search counts
        return result
    return _result(mission, pp, plan_file, result_type, t0, notes=notes, tried=result.tried,
                   message=f"certified feasible: the best search pattern ({pp.layout.label}) is returned; {why}")


@dataclass(frozen=True)
class Judgement:
    """The optimised plan's and the pattern's J on a grid that resolves the camera, and where that is (for a team:
    the team's J and the patterns' it is judged against)."""

    plan: float
    pattern: float
    where: str  # "on a grid that resolves the camera (5 m nodes, 5 m between samples)"

    @property
    def note(self) -> str:
        return f"J {self.where}: optimised plan {self.plan:.6f}, pattern {self.pattern:.6f}"


def resolved_judgement(mission: Mission, plan: Pieces, pattern: Pieces) -> Judgement | None:
    """Both J on the mission resolved to ``JUDGE_PER_RANGE`` nodes per camera range, or None when the mission's own
    grid and samples are as fine."""
    return resolved_team_judgement(mission, [plan], [pattern])


def resolved_team_judgement(mission: Mission, plans: Sequence[Pieces], patterns: Sequence[Pieces]) -> Judgement | None:
    """:func:`resolved_judgement` of a team: J that every camera misses, of the optimised ``plans`` and of the
    ``patterns`` (one per vehicle each), on the mission resolved to ``JUDGE_PER_RANGE`` nodes per camera range;
    None when the mission's own grid and samples are as fine."""
    res = resolution(mission, per_range=JUDGE_PER_RANGE)
    if res.resolved:
        return None
    fine = resolved_mission(mission, res)
    j_plan, j_pattern = (resolved_miss(mission, [CompositeTrajectory.from_pieces(list(p)) for p in team], resolved=fine)
                         for team in (plans, patterns))
    cameras = "camera" if len(plans) == 1 else "cameras"
    where = f"on a grid that resolves the {cameras} ({res.cell_m:.3g} m nodes, {res.step_m:.3g} m between samples)"
    return Judgement(j_plan, j_pattern, where)


def _pattern_message(pp: PatternPlan) -> str:
    if pp.feasible:
        return f"certified feasible: search pattern {pp.layout.label}"
    return "infeasible: " + "; ".join(pp.candidate.violations)


def _result(mission: Mission, pp: PatternPlan, plan_file: Callable[..., Any], result_type: type, t0: float, *,
            notes: list[str], tried: list[dict[str, Any]], message: str) -> Any:
    plan = plan_file(mission, pp.candidate, evaluations=0, time_s=time.perf_counter() - t0, notes=notes)
    plan = plan.model_copy(update={"message": message})
    return result_type(pp.feasible, message, plan, pp.objective, tried)


WARM_JOIN_TOL = 1e-6  # m, m/s, m/s^2: how continuous a warm start's joins, how close its end to the goal


def no_worse_than_warm(mission: Mission, warm: Pieces | None, result: Any, *, plan_file: Callable[..., Any],
                       result_type: type, t0: float) -> Any:
    """``result``, or the warm start itself when it is a certified plan of ``mission`` with a lower J.

    A warm start is refitted to the planner's segments, and a solve stopped by its budget (a loaded
    machine) can end above where it started; a replan is then never worse than the plan it was
    started from. Kept as it is only for the detection objective, pieces of one degree lasting the
    mission's duration, continuous (C2) at their joins, ending on the mission's goal if it has one,
    and of the segments and degree the mission asks for."""
    m = mission
    if warm is None or m.planner.objective != "detection":
        return result
    if m.goal is not None and float(np.hypot(*(np.asarray(warm[-1][0][-1], dtype=float) - m.goal.position_m))) > WARM_JOIN_TOL:
        return result
    degrees = {len(c) - 1 for c, _ in warm}
    total = float(sum(t for _, t in warm))
    if len(degrees) != 1 or abs(total - m.nominal_duration_s) > 1e-6 * max(1.0, total):
        return result
    segments, degree = m.planner.segments, m.planner.degree  # a number, or "auto"
    if (isinstance(segments, int) and len(warm) != segments) or (isinstance(degree, int) and degrees != {degree}):
        return result  # the mission asks for another shape of plan
    if len(warm) > 1 and float(join_gaps(warm).max()) > WARM_JOIN_TOL:
        return result
    ctx = build_context(m)
    if ctx.prior is None:
        return result
    cand = pieces_candidate(ctx, warm, name="warm start, as given", label="the warm start, as it was given",
                            status="warm start", t0=t0)
    if cand.violations:
        return result
    j = cand.objective
    if result.success and result.objective is not None and result.objective <= j:
        return result
    why = (f"the optimised plan's J {result.objective:.6f} is worse" if result.success
           else f"the optimised plan is not certified ({result.message})")
    message = f"certified feasible: the warm start is returned as it was given (J {j:.6f}); {why}"
    plan = plan_file(m, cand, evaluations=0, time_s=time.perf_counter() - t0,
                     notes=[f"warm start kept: {why}"]).model_copy(update={"message": message})
    return result_type(True, message, plan, j, result.tried)
