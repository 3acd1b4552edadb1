"""Patterns in planning: a ``planner.pattern`` block's plan, and the guard that no plan is worse than the best pattern.

- A mission with ``planner.pattern`` gets that pattern, compiled and
  certified (:mod:`planner.patterns.plans`): no optimisation.
- Otherwise, for the detection objective with a fixed duration and
  ``segments: "auto"``, the best
  certified pattern (``auto``) is built first, on at most ``PATTERN_SHARE`` of
  the time budget; it is a start of the composite solve, and the plan
  returned is the optimised one only when its J is at least as good; else the
  pattern itself, and the message says so. The pattern search visits its
  candidates in a fixed order until its share of the budget runs out, so a
  larger budget never gives a worse pattern, and the returned J is never
  above it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from planner.formats.mission import Mission, MissionError
from planner.patterns.compile import Pieces
from planner.patterns.flight import PatternError
from planner.patterns.plans import PatternPlan, best_pattern
from planner.program.context import build_context

PATTERN_SHARE = 0.25  # of time_budget_s, at most, for the guard's pattern search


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
    try:
        pp: PatternPlan | None = best_pattern(ctx, deadline=deadline)
    except PatternError:
        pp = None
    if pp is None or not pp.feasible:
        return solve(mission, None)
    left = max(opts.time_budget_s - (time.perf_counter() - t0), 0.05 * opts.time_budget_s)
    rest = mission.model_copy(update={"planner": opts.model_copy(update={"time_budget_s": left})})
    result = solve(rest, pp.pieces if warm is None else None)
    result.tried.append(pattern_entry(pp))
    note = f"best certified pattern: {pp.layout.label}, J {pp.objective:.6f} ({pp.time_s:.2f} s)"
    if result.success and result.objective is not None and result.objective <= pp.objective:
        solver = result.plan.solver
        solver.notes = [*getattr(solver, "notes", []), note]
        solver.time_s = round(time.perf_counter() - t0, 6)  # the pattern search counts
        return result
    why = (f"the optimised plan's J {result.objective:.6f} is worse" if result.success
           else f"the optimised plan is not certified ({result.message})")
    return _result(mission, pp, plan_file, result_type, t0, notes=[note], tried=result.tried,
                   message=f"certified feasible: the best search pattern ({pp.layout.label}) is returned; {why}")


def _pattern_message(pp: PatternPlan) -> str:
    if pp.feasible:
        return f"certified feasible: search pattern {pp.layout.label}"
    return "infeasible: " + "; ".join(pp.candidate.violations)


def _result(mission: Mission, pp: PatternPlan, plan_file: Callable[..., Any], result_type: type, t0: float, *,
            notes: list[str], tried: list[dict[str, Any]], message: str) -> Any:
    plan = plan_file(mission, pp.candidate, evaluations=0, time_s=time.perf_counter() - t0, notes=notes)
    plan = plan.model_copy(update={"message": message})
    return result_type(pp.feasible, message, plan, pp.objective, tried)
