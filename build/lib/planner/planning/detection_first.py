"""The thesis's detection-first continuation (ODO) for one curve: wide optimum, projection clear of obstacles, final solves."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from planner.program.assemble import Candidate, candidate, objective_for, stopped
from planner.program.context import Context
from planner.program.objective import ProximityObjective
from planner.program.solver import Program, solve
from planner.program.variables import Layout

SEED_FTOL = 1e-7  # the detection-first stage seeds the final solve: J to 1e-7 is plenty
PROJECTION_FTOL = 1e-4  # the projection's objective is a squared distance in (10 m)^2: 1e-4 is 10 cm^2
PROJECTION_EVALUATIONS = 500


def detection_first(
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
    a short-footprint stage can lose it (one does on the free-goal scenario),
    and costs a fraction of a detection solve.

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

    blind_j = float(ctx.target_prior().sum())  # J of a path whose camera sees no cell: a flat start for the final J
    results: list[Candidate] = []

    def final_from(label: str, zp: np.ndarray) -> bool:
        start_j = final.fun(zp)[0]
        out = solve(final, zp, max_evaluations=max_eval, deadline=deadline, should_stop=should_stop)
        cand = candidate(ctx, n, f"detection_first({label})", final, out)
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
        if stopped(should_stop) or time.perf_counter() > deadline or final_from(label, zp):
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
