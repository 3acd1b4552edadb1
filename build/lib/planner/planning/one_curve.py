"""One curve of one degree: its layout, program, initial guesses, solves from each start, certified candidates.

The degree ladder (:mod:`planner.planning.ladder`) calls :func:`solve_degree` once per
degree; the detection-first starts are in :mod:`planner.planning.detection_first`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from planner.curves import bernstein
from planner.program import guesses
from planner.program.assemble import (
    Candidate,
    candidate,
    hull_degree,
    objective_for,
    objective_scale,
    stopped,
    wide_prior,
)
from planner.program.constraints import Clearance, Dynamics
from planner.program.context import Context
from planner.program.solver import STALL_RTOL, Program, solve
from planner.program.variables import Layout


def layout_for(ctx: Context, n: int) -> Layout:
    m = ctx.mission
    return Layout(
        degree=n, start_m=ctx.start, psi0_rad=m.start_psi_rad, goal_m=ctx.goal,
        free_duration=m.free_duration is not None,
    )


def program_for(ctx: Context, n: int, layout: Layout) -> Program:
    """The final program of degree ``n``: the mission's objective, dynamics, obstacles and bounds."""
    m = ctx.mission
    lim = m.limits
    dyn = Dynamics(
        degree=n, hull_degree=hull_degree(m, n), v_min_m_s=lim.v_min_m_s, v_max_m_s=lim.v_max_m_s,
        omega_max_rad_s=math.radians(lim.turn_rate_max_deg_s),
    )
    clearance = None
    outside = ctx.outside if m.planner.keep_in_area else ()
    if m.obstacles or outside:
        clearance = Clearance(degree=n, circles=m.circles(), polygons=m.polygons(), safety_m=m.safety_distance_m,
                              outside=outside)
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


def initial_guesses(ctx: Context, n: int, layout: Layout) -> list[tuple[str, np.ndarray]]:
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
        out.insert(0, ("shortest", guesses.fit_polyline(shortest_polyline(ctx, end), n, start=ctx.start, end=ctx.goal)))
    if m.planner.initial_guess == "graph" and ctx.prior is not None:
        path = guesses.graph_path(ctx.grid.cells_xy, ctx.free, ctx.prior, ctx.start, ctx.goal, reach_m=m.limits.v_max_m_s * m.nominal_duration_s)
        out.insert(0, ("graph", guesses.fit_polyline(path, n, start=ctx.start, end=ctx.goal)))
    return out


def _inflated_free(ctx: Context) -> np.ndarray:
    """Free grid nodes at least the safety distance plus one cell away from every obstacle."""
    from planner.curves.geometry import polygon_signed_distance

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


def solve_degree(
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
    layout = layout_for(ctx, n)
    final = program_for(ctx, n, layout)
    tf0 = m.nominal_duration_s
    max_eval = m.planner.max_evaluations
    guess_list = initial_guesses(ctx, n, layout)
    named = dict(guess_list)
    primary: list[tuple[str, np.ndarray]] = [("elevated", warm)] if warm is not None else []
    kind, seed = m.planner.objective, m.planner.initial_guess
    results: list[Candidate] = []
    if kind == "detection" and seed == "detection_first" and warm is None:
        from planner.planning.detection_first import detection_first

        results = detection_first(ctx, n, layout, final, guess_list, deadline=deadline, should_stop=should_stop)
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
            if stopped(should_stop) or (results and time.perf_counter() > deadline):
                return results
            # later starts get a budget relative to the first solve: a start that needs many times
            # more work than the first is rarely the better one, and it must not dominate the time
            first = results[0] if results else None
            cap = max_eval
            if first is not None and first.feasible and first.outcome.status == "converged":
                cap = min(max_eval, max(200, 5 * first.outcome.evaluations))
            out = solve(final, layout.pack(cpts, tf0), max_evaluations=cap, deadline=deadline,
                        should_stop=should_stop, stall_rtol=STALL_RTOL if kind == "length" else None)
            results.append(candidate(ctx, n, label, final, out))
    return results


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
    path = shortest_polyline(ctx, end)
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


def shortest_polyline(ctx: Context, end: np.ndarray) -> np.ndarray:
    """Shortest grid path from the start to ``end`` around the inflated obstacles (cached on the context)."""
    key = ("shortest", end.tobytes())
    path = ctx.cache.get(key)
    if path is None:
        path = ctx.cache[key] = guesses.graph_path(ctx.grid.cells_xy, _inflated_free(ctx), None, ctx.start, end, reach_m=np.inf)
    return path
