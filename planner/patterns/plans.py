"""Search patterns as certified composite plans: the survey a crew would fly, chosen and scored like any plan.

A pattern plan is built in three steps:

1. the pattern's tracks over a region (:mod:`planner.patterns.layouts`,
   :mod:`planner.patterns.iamsar`);
2. a tangent-continuous path (:mod:`planner.patterns.flight`,
   :mod:`planner.patterns.paths`): a Dubins way from the start pose to the
   first track, the tracks with their corners rounded and Dubins ways between
   them, repeated while flight time remains, cut at ``v t_f`` or, with a
   goal, turned to the goal in time;
   (``auto`` also tries graded tracks, :mod:`planner.patterns.graded`);
3. C2 Bernstein segments at one speed (:mod:`planner.patterns.compile`),
   certified segment by segment (a plan the certificate refuses is retried
   slower); J on the mission's grid and time samples.

:func:`best_pattern` ranks the candidates by J of the exact path at the time
samples, then compiles and certifies the best few.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from planner.curves.trajectory import CompositeTrajectory
from planner.formats.pattern_spec import AutoPattern, PatternSpec
from planner.patterns import iamsar, paths
from planner.patterns.compile import DEGREE, Pieces, certify_pattern, compile_path
from planner.patterns.flight import Layout, PatternError, cruise, pattern_path, region_of
from planner.patterns.layouts import graded_layouts, layouts_for, refined, sweep_width_m
from planner.program.assemble import Candidate, hull_degree, objective_for, violations
from planner.program.context import Context
from planner.program.objective import DetectionObjective
from planner.program.solver import Outcome

COMPILE_TOP = 3  # how many of the best-ranked candidates are compiled and certified
GRADED_COMPILE = 1  # and how many of the best-ranked graded ones besides
SLOWER = 0.93  # speed factor of each retry when the certificate refuses a plan
RETRIES = 4


@dataclass(frozen=True)
class PatternPlan:
    """A compiled, certified pattern: its :class:`Candidate`, pieces, and how it was chosen."""

    layout: Layout
    candidate: Candidate
    pieces: Pieces
    speed_m_s: float
    turn_radius_m: float
    ranked: tuple[tuple[str, float], ...]  # (label, J of the exact path) of every candidate tried
    time_s: float

    @property
    def feasible(self) -> bool:
        return self.candidate.feasible

    @property
    def objective(self) -> float:
        return self.candidate.objective


def _times(ctx: Context) -> np.ndarray:
    m = ctx.mission
    return np.linspace(0.0, m.nominal_duration_s, m.planner.time_samples)


def _report_objective(ctx: Context) -> DetectionObjective:
    """The report evaluator J on every cell; a pattern's J is only defined for the detection objective."""
    obj = objective_for(ctx, DEGREE, stage="report")
    if not isinstance(obj, DetectionObjective):
        raise PatternError(f"a pattern's J needs planner.objective 'detection', got {ctx.mission.planner.objective!r}")
    return obj


def path_value(ctx: Context, path: paths.Path, speed: float) -> float:
    """J of the exact path flown at ``speed`` on the mission's grid and time samples (the report evaluator)."""
    poses, psi = paths.sample(path, speed * _times(ctx))
    return float(_report_objective(ctx).value_of_poses(poses, psi, ctx.mission.nominal_duration_s))


def pieces_value(ctx: Context, pieces: Pieces) -> float:
    """J of Bernstein pieces on the mission's grid and time samples (the report evaluator, as :func:`path_value`)."""
    traj = CompositeTrajectory.from_pieces(pieces)
    times = _times(ctx)
    poses, psi = traj.position(times), traj.heading_psi(times)
    psi0 = ctx.mission.start_psi_rad
    if psi0 is not None and not np.hypot(*traj.velocity(times[:1])[0]) > 1e-9:
        psi[0] = psi0  # a vehicle standing at the start looks along its start heading
    return float(_report_objective(ctx).value_of_poses(poses, psi, ctx.mission.nominal_duration_s))


def compile_layout(ctx: Context, layout: Layout) -> PatternPlan:
    """Compile one layout into certified pieces: slower until the certificate holds, then as fast as it allows.

    The cruise speed leaves room for the C2 turns' overshoot; once a plan is
    certified it is compiled once more at the speed its certificate says the
    limits allow (speed, turn rate and acceleration scale with it at a fixed
    radius), and kept when that one is certified too.
    """
    t0 = time.perf_counter()
    m = ctx.mission
    accel = layout.params.get("accel_max_m_s2")
    v, radius = cruise(ctx, accel)
    region = region_of(ctx, None)
    best: tuple[Candidate, Pieces, float] | None = None
    for _attempt in range(RETRIES):
        cand, pieces, speed = _compiled(ctx, layout, v, radius, region, accel, t0)
        best = (cand, pieces, speed)
        if cand.feasible:
            break
        v *= SLOWER  # slower at the same radius: every turn rate and acceleration drops
    if best is None:
        raise PatternError(f"RETRIES must be at least 1, is {RETRIES}")
    cand, pieces, speed = best
    if cand.feasible:
        b, lim = cand.bounds, m.limits
        ratios = [lim.v_max_m_s / b.speed_max_m_s]
        if b.turn_rate_max_rad_s:
            ratios.append(math.radians(lim.turn_rate_max_deg_s) / b.turn_rate_max_rad_s)
        if accel is not None and b.accel_max_m_s2 > 0:
            ratios.append(math.sqrt(accel / b.accel_max_m_s2))
        faster = v * min(ratios) * (1 - 1e-6)
        if faster > v * 1.002:
            quick = _compiled(ctx, layout, faster, radius, region, accel, t0)
            if quick[0].feasible and quick[0].objective <= cand.objective:
                cand, pieces, speed = quick
    return PatternPlan(layout, cand, pieces, speed, radius, (), time.perf_counter() - t0)


def _compiled(ctx: Context, layout: Layout, v: float, radius: float, region: iamsar.Region, accel: float | None,
              t0: float) -> tuple[Candidate, Pieces, float]:
    """The certified candidate of ``layout`` flown at cruise ``v`` with turns of ``radius``."""
    m = ctx.mission
    path, speed = pattern_path(ctx, layout, speed=v, radius=radius, region=region)
    pieces = _fix_total(_merge_short(compile_path(path, speed)), m.nominal_duration_s)
    return layout_candidate(ctx, layout, pieces, t0=t0, accel=accel), pieces, speed


def layout_candidate(ctx: Context, layout: Layout, pieces: Pieces, *, t0: float, accel: float | None) -> Candidate:
    """The certified candidate of ``layout`` compiled as ``pieces``, scored on ``ctx``'s grid."""
    return pieces_candidate(ctx, pieces, name=f"pattern: {layout.label}", label=layout.label, status="pattern",
                            t0=t0, accel=accel)


def pieces_candidate(ctx: Context, pieces: Pieces, *, name: str, label: str, status: str, t0: float,
                     accel: float | None = None) -> Candidate:
    """The candidate of ``pieces`` (curves of one degree, with their durations) as they are, with
    no solve: its certificate's worst bounds, what of the mission they break (and ``accel``, when
    given), and J for the detection objective (0 otherwise). The outcome's message is ``label``'s."""
    m = ctx.mission
    degree = len(pieces[0][0]) - 1
    keep_in = m.planner.keep_in_area
    bounds = certify_pattern(pieces, hull_degree=hull_degree(m, degree), circles=m.circles(), polygons=m.polygons(),
                             area=ctx.area if keep_in else None, outside=ctx.outside if keep_in else ()).worst
    bad = violations(m, bounds)
    if accel is not None and bounds.accel_max_m_s2 > accel * (1 + 1e-9):
        bad.append(f"acceleration up to {bounds.accel_max_m_s2:.3f} m/s^2 exceeds accel_max_m_s2 {accel} m/s^2")
    j = pieces_value(ctx, pieces) if m.planner.objective == "detection" and ctx.prior is not None else 0.0
    outcome = Outcome(z=np.zeros(0), status=status, message=f"{label}, certified" if not bad else
                      f"{label}: " + "; ".join(bad), iterations=0, evaluations=0,
                      time_s=time.perf_counter() - t0, max_violation=0.0 if not bad else 1.0)
    durations = np.array([t for _, t in pieces])
    return Candidate(degree, name, np.concatenate([np.asarray(c, dtype=float) for c, _ in pieces]),
                     float(durations.sum()), j, j, bounds, bad, outcome, fractions=tuple(durations / durations.sum()))


def _merge_short(pieces: Pieces, *, min_s: float = 0.05) -> Pieces:
    """Drop a last piece shorter than ``min_s`` (a cut at a join), its time given to the piece before."""
    if len(pieces) > 1 and pieces[-1][1] < min_s:
        (c, t), (_, t_last) = pieces[-2], pieces[-1]
        # the rest of the flight is flown on the last full piece, a little slower
        pieces = pieces[:-2] + [(c, t + t_last)]
    return pieces


def _fix_total(pieces: Pieces, tf: float) -> Pieces:
    """Scale the durations so they sum to ``tf`` exactly (they do up to rounding)."""
    total = sum(t for _, t in pieces)
    return [(c, t * tf / total) for c, t in pieces]


def pattern_plan(ctx: Context, spec: PatternSpec) -> PatternPlan:
    """The certified plan of a ``planner.pattern`` block: the best of its candidates by J (one unless ``auto``)."""
    return best_pattern(ctx, spec)


def best_pattern(ctx: Context, spec: PatternSpec | None = None, *, top: int = COMPILE_TOP,
                 deadline: float | None = None) -> PatternPlan:
    """Rank the candidates of ``spec`` (default ``auto``) by the J of their exact paths; compile the best ``top``.

    Returns the certified plan with the lowest J (an uncertified one only when
    none certifies). Candidates are visited in a fixed order; past
    ``deadline`` (``time.perf_counter()``) no more are ranked once one has
    been, and only the best is compiled. Raises :class:`PatternError` when no
    candidate can be flown.
    """
    t0 = time.perf_counter()
    spec = spec or AutoPattern(kind="auto")
    m = ctx.mission
    v, radius = cruise(ctx, spec.accel_max_m_s2)
    spacing = sweep_width_m(ctx.sensor, v)
    region = region_of(ctx, None)
    scored: list[tuple[float, Layout]] = []
    problems: list[str] = []
    layouts = layouts_for(ctx, spec, spacing_m=spacing)
    detect = m.planner.objective == "detection" and ctx.prior is not None

    def rank(batch: Iterable[Layout]) -> None:
        for layout in batch:
            if deadline is not None and scored and time.perf_counter() > deadline:
                return
            try:
                path, speed = pattern_path(ctx, layout, speed=v, radius=radius, region=region)
            except (PatternError, ValueError) as exc:
                problems.append(str(exc))
                continue
            scored.append((path_value(ctx, path, speed) if detect else paths.length(path), layout))

    rank(layouts)
    if isinstance(spec, AutoPattern) and scored:
        rank(refined(ctx, scored, spacing_m=spacing, accel=spec.accel_max_m_s2))
        if detect:
            rank(graded_layouts(ctx, accel=spec.accel_max_m_s2, deadline=deadline))
    if not scored:
        raise PatternError("no pattern can be flown: " + "; ".join(problems[:3]))
    scored.sort(key=lambda item: item[0])
    # the best ``top`` of the classic layouts, then the best graded one: adding graded layouts never drops a
    # classic one from the compiled few, so the pick is never worse than without them
    classic = [item for item in scored if item[1].kind != "graded_track"][:top]
    extra = [item for item in scored if item[1].kind == "graded_track"][:GRADED_COMPILE]
    plans = []
    for _, layout in classic + extra:
        plans.append(compile_layout(ctx, layout))
        if deadline is not None and time.perf_counter() > deadline and any(p.feasible for p in plans):
            break
    certified = [p for p in plans if p.feasible]
    pick = min(certified or plans, key=lambda p: p.objective)
    ranked = tuple((layout.label, value) for value, layout in scored)
    return PatternPlan(pick.layout, pick.candidate, pick.pieces, pick.speed_m_s, pick.turn_radius_m, ranked,
                       time.perf_counter() - t0)
