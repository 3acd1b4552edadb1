"""Planning a composite plan: segment count, starts, solves and certificates (see :mod:`planner.planning.composite`).

Starts, each fitted to the C2 layout by least squares on the K time samples
(:meth:`CompositeLayout.fit`): the best single-curve plan cut into the
segments (exact: de Casteljau's split is C-infinity at the cuts), a warm start
given by the caller, the lawnmower flown at 0.9 v_max, serpentines, the
graph path, and the detection-first stage (wide heading-free footprint)
solved across the segments. Detection plans are solved with their join times
free (:mod:`planner.planning.composite_times`), from equal durations. Every result is
certified segment by segment.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable

import numpy as np

from planner.curves import bernstein
from planner.curves.trajectory import CompositeTrajectory, Trajectory
from planner.formats.mission import SEGMENTS_JOINT_MAX, SEGMENTS_MAX
from planner.patterns.lawnmower import lawnmower, sample_polyline
from planner.planning.composite import (
    CompositeLayout,
    CompositeProgram,
    PerSegment,
    certify_segments,
)
from planner.planning.composite_times import free_join_program
from planner.planning.one_curve import shortest_polyline
from planner.program import guesses
from planner.program.assemble import (
    Candidate,
    hull_degree,
    objective_for,
    objective_scale,
    violations,
    wide_prior,
)
from planner.program.constraints import Clearance, Dynamics
from planner.program.context import Context
from planner.program.solver import Outcome, solve

AUTO_SEGMENT_DEGREE = 6
AUTO_SEGMENT_PATH_M = 60.0  # about one segment per this much path at v_max (a lane or a turn)
MAX_AUTO_SEGMENTS = SEGMENTS_JOINT_MAX  # above this many segments a plan is optimised a window at a time
LONG_SEGMENT_PATH_M = 150.0  # "auto" above MAX_AUTO_SEGMENTS: one segment per this much path at v_max
SEED_FTOL = 1e-7
FREE_JOIN_TIMES = True  # detection plans: solve every start with the join times free (False: equal durations)
TIME_SCALE = 1.0  # the solver's unit of duration: 1 / (TIME_SCALE v_max) s, one metre of path at v_max

Pieces = list[tuple[np.ndarray, float]]  # (control points (n + 1, 2), duration_s) per segment


def segment_count(ctx: Context) -> int:
    """The number of segments the planner starts with: the mission's, or 1 for ``"auto"``.

    With ``"auto"`` the single-curve ladder runs first and a composite plan of
    :func:`auto_composite_count` segments then starts from its best curve.
    """
    seg = ctx.mission.planner.segments
    return 1 if seg == "auto" else int(seg)


def auto_composite_count(ctx: Context) -> int:
    """Segments for ``"auto"``, following the path the vehicle can fly (``v_max t_f``); 1 when not searching.

    Short flights get one segment per ``AUTO_SEGMENT_PATH_M`` of path (a lane or
    a turn) up to ``MAX_AUTO_SEGMENTS``; longer ones one per
    ``LONG_SEGMENT_PATH_M`` (a degree-6 segment that long still holds a turn at
    the turn-rate limit), planned a window at a time (:func:`windowed`), when
    the prior is wide enough to be swept (:func:`wide_prior`).
    """
    m = ctx.mission
    if m.free_duration is not None or m.planner.objective != "detection":
        return 1
    path = m.limits.v_max_m_s * m.nominal_duration_s
    short = max(2, round(path / AUTO_SEGMENT_PATH_M))
    if short <= MAX_AUTO_SEGMENTS or not wide_prior(ctx):  # a prior the camera covers in a few passes: 16 at most
        return min(short, MAX_AUTO_SEGMENTS)
    return int(min(SEGMENTS_MAX, max(MAX_AUTO_SEGMENTS + 1, round(path / LONG_SEGMENT_PATH_M))))


def windowed(ctx: Context, segments: int) -> bool:
    """True when a plan of ``segments`` is optimised a window at a time (a detection plan above ``MAX_AUTO_SEGMENTS``)."""
    m = ctx.mission
    return segments > MAX_AUTO_SEGMENTS and m.planner.objective == "detection" and ctx.prior is not None


def segment_degree(ctx: Context) -> int:
    deg = ctx.mission.planner.degree
    lowest = 4 if ctx.mission.start_psi_rad is not None else 3
    return max(lowest, AUTO_SEGMENT_DEGREE if deg == "auto" else int(deg))


def composite_program(ctx: Context, layout: CompositeLayout) -> CompositeProgram:
    m = ctx.mission
    n = layout.degree
    lim = m.limits
    dyn = Dynamics(degree=n, hull_degree=hull_degree(m, n), v_min_m_s=lim.v_min_m_s, v_max_m_s=lim.v_max_m_s,
                   omega_max_rad_s=math.radians(lim.turn_rate_max_deg_s))
    clearance = None
    outside = ctx.outside if m.planner.keep_in_area else ()
    if m.obstacles or outside:
        clearance = Clearance(degree=n, circles=m.circles(), polygons=m.polygons(), safety_m=m.safety_distance_m,
                              outside=outside)
    area = ctx.area if m.planner.keep_in_area else None
    objective = objective_for(ctx, n, stage="final", sample_bases=_bases(ctx, layout))
    if m.planner.objective != "detection":  # path length (or none): the sum over the segments
        objective = PerSegment(objective, layout)
    return CompositeProgram(
        layout=layout, objective=objective,
        dynamics=dyn, clearance=clearance, fixed_duration_s=m.nominal_duration_s, area_rows=area,
        bounds=layout.bounds(area), objective_scale=objective_scale(ctx),
    )


def _bases(ctx: Context, layout: CompositeLayout) -> tuple[np.ndarray, np.ndarray]:
    m = ctx.mission
    return layout.sample_matrices(_times(ctx), m.nominal_duration_s)


def _times(ctx: Context) -> np.ndarray:
    return np.linspace(0.0, ctx.mission.nominal_duration_s, ctx.mission.planner.time_samples)


def make_layout(ctx: Context, segments: int, degree: int) -> CompositeLayout:
    m = ctx.mission
    return CompositeLayout(degree=degree, fractions=tuple([1.0 / segments] * segments), start_m=ctx.start,
                           psi0_rad=m.start_psi_rad, goal_m=ctx.goal)


def split_curve(cpts: np.ndarray, fractions: tuple[float, ...]) -> list[np.ndarray]:
    """A single BP cut at the cumulative ``fractions``: one piece per segment (de Casteljau, eq. 2.16)."""
    pieces = []
    rest, left_frac = np.asarray(cpts, dtype=float), 1.0
    for f in fractions[:-1]:
        head, rest = bernstein.split(rest, f / left_frac)
        pieces.append(head)
        left_frac -= f
    pieces.append(rest)
    return pieces


def _fit_path(ctx: Context, layout: CompositeLayout, positions: np.ndarray) -> np.ndarray:
    m = ctx.mission
    dense = np.linspace(0.0, m.nominal_duration_s, len(positions))
    return layout.fit(dense, positions, m.nominal_duration_s)


def starts(ctx: Context, layout: CompositeLayout, *, single: Candidate | None, warm: Pieces | None) -> list[tuple[str, np.ndarray]]:
    """Named starting ``z`` for the composite solve, most promising first."""
    m = ctx.mission
    tf = m.nominal_duration_s
    dense = np.linspace(0.0, tf, 8 * layout.segments * (layout.degree + 1))
    out: list[tuple[str, np.ndarray]] = []
    if warm is not None:
        traj = CompositeTrajectory.from_pieces(warm)
        scale = traj.duration_s / tf
        out.append(("warm start", layout.fit(dense, traj.position(dense * scale), tf)))
    if single is not None and single.segments == 1:
        n = layout.degree
        pieces = [bernstein.elevate(p, n) if len(p) - 1 < n else p for p in split_curve(single.cpts, layout.fractions)]
        if all(len(p) == n + 1 for p in pieces):
            out.append((f"split degree {single.degree}", layout.pack(np.concatenate(pieces))))
        else:  # a single curve of higher degree than the segments: fit its samples
            out.append((f"fit degree {single.degree}", layout.fit(dense, Trajectory(single.cpts, tf).position(dense), tf)))
    if m.planner.objective == "detection" and ctx.prior is not None:
        lm = lawnmower(m, ctx=ctx, duration_s=tf)
        poses, _ = sample_polyline(lm.path_m, 0.9 * m.limits.v_max_m_s, dense)
        out.append((f"lawnmower {lm.lanes_along} {lm.spacing_m:.0f} m", layout.fit(dense, poses, tf)))
        reach = 0.5 * m.limits.v_max_m_s * tf
        end = ctx.goal if ctx.goal is not None else guesses.default_end(ctx.start, m.start_psi_rad, reach_m=reach, area=ctx.area)
        length = 0.85 * m.limits.v_max_m_s * tf
        for lobes in (max(2, layout.segments // 2), layout.segments):
            curve = guesses.sweep(ctx.start, end, 30, lobes=lobes, length_m=length, area=ctx.area)
            out.append((f"sweep-{lobes}", _fit_path(ctx, layout, bernstein.evaluate(curve, np.linspace(0, 1, len(dense))))))
        if m.planner.initial_guess == "graph":
            path = guesses.graph_path(ctx.grid.cells_xy, ctx.free, ctx.prior, ctx.start, ctx.goal,
                                      reach_m=m.limits.v_max_m_s * tf)
            seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
            speed = max(float(seg.sum()) / tf, 1e-6)
            poses, _ = sample_polyline(path, speed, dense)
            out.insert(0, ("graph", layout.fit(dense, poses, tf)))
    reach = 0.5 * m.limits.v_max_m_s * tf
    end = ctx.goal if ctx.goal is not None else guesses.default_end(ctx.start, m.start_psi_rad, reach_m=reach, area=ctx.area)
    blocked = m.obstacles and bool(ctx.obstacles.contains(np.linspace(ctx.start, end, 200)).any())
    path = shortest_polyline(ctx, end) if blocked else np.stack([ctx.start, end])
    length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
    poses, _ = sample_polyline(path, max(length / tf, 1e-6), dense)
    out.append(("shortest" if blocked else "straight", layout.fit(dense, poses, tf)))
    return out


def detection_first(ctx: Context, program: CompositeProgram, z0: np.ndarray, *, deadline: float,
                    should_stop: Callable[[], bool] | None) -> np.ndarray:
    """The detection-first stage across the segments: the wide footprint, no obstacles, from ``z0``."""
    layout = program.layout
    wide = program.with_objective(objective_for(ctx, layout.degree, stage="odo", sample_bases=_bases(ctx, layout)),
                                  clearance=False)
    return solve(wide, z0, max_evaluations=ctx.mission.planner.max_evaluations, deadline=deadline,
                 should_stop=should_stop, ftol=SEED_FTOL).z


def candidate(ctx: Context, program: CompositeProgram, label: str, out: Outcome) -> Candidate:
    """Certify every segment of the result (independently of the solver) and report J on every cell."""
    m = ctx.mission
    layout = program.layout
    cpts = layout.control_points(out.z)
    tf = m.nominal_duration_s
    bounds, _ = certify_segments(layout.split_segments(cpts), layout.durations(tf),
                                 hull_degree=hull_degree(m, layout.degree), circles=m.circles(),
                                 polygons=m.polygons(), area=ctx.area, outside=ctx.outside)
    objective = float(program.objective.value(cpts, tf))
    if m.planner.objective == "detection":
        report = objective_for(ctx, layout.degree, stage="report", sample_bases=_bases(ctx, layout))
        objective = float(report.value(cpts, tf))
    return Candidate(layout.degree, label, cpts, tf, objective, objective, bounds, violations(m, bounds), out,
                     fractions=layout.fractions)


def plan_segments(
    ctx: Context, segments: int, *, single: Candidate | None, warm: Pieces | None, deadline: float,
    should_stop: Callable[[], bool] | None,
) -> list[Candidate]:
    """Solve the composite program from every start until the deadline; certified candidates and the rest."""
    layout = make_layout(ctx, segments, segment_degree(ctx))
    program = composite_program(ctx, layout)
    m = ctx.mission
    results: list[Candidate] = []
    named = starts(ctx, layout, single=single, warm=warm)
    seeded = warm is not None or single is not None  # the single-curve ladder ran detection-first already
    if m.planner.initial_guess == "detection_first" and m.planner.objective == "detection" and named and not seeded:
        label, z0 = next((item for item in named if item[0].startswith("lawnmower")), named[0])
        named.insert(0, (f"detection_first({label})", detection_first(ctx, program, z0, deadline=deadline, should_stop=should_stop)))
    free_joins = FREE_JOIN_TIMES and m.planner.objective == "detection" and segments > 1
    for label, z0 in named:
        if (should_stop is not None and should_stop()) or (results and time.perf_counter() > deadline):
            break
        if free_joins:
            free = free_join_candidate(ctx, program, z0, label=f"{label} ({segments} segments, free join times)",
                                       deadline=deadline, should_stop=should_stop)
            results.append(free)
            # a start far from feasible can end outside the limits with the durations free: the
            # equal durations from the same start, while time remains
            if free.feasible or time.perf_counter() > deadline or (should_stop is not None and should_stop()):
                continue
        out = solve(program, z0, max_evaluations=m.planner.max_evaluations, deadline=deadline, should_stop=should_stop)
        results.append(candidate(ctx, program, f"{label} ({segments} segments)", out))
    return results


def free_join_candidate(ctx: Context, program: CompositeProgram, z0: np.ndarray, *, label: str, deadline: float,
                        should_stop: Callable[[], bool] | None) -> Candidate:
    """Solve from ``z0`` (at ``program``'s durations) with the join times free; certified at the durations found."""
    m = ctx.mission
    tf, k = m.nominal_duration_s, m.planner.time_samples
    eye, zero = np.eye(k), np.zeros((k, k))
    on_samples = objective_for(ctx, program.layout.degree, stage="final",
                               sample_bases=(np.hstack([eye, zero]), np.hstack([zero, eye])))
    free = free_join_program(program, on_samples, _times(ctx), time_scale=TIME_SCALE * m.limits.v_max_m_s)
    w0 = free.pack(z0, program.layout.durations(tf))
    out = solve(free, w0, max_evaluations=m.planner.max_evaluations, deadline=deadline, should_stop=should_stop)
    fixed = composite_program(ctx, free.layout_at(free.durations(out.z)))
    return candidate(ctx, fixed, label, dataclasses.replace(out, z=out.z[: fixed.layout.n_points_vars]))
