"""Search patterns as certified composite plans: the survey a crew would fly, chosen and scored like any plan.

A pattern plan is built in three steps:

1. way points of the pattern (:mod:`planner.patterns.iamsar`) over a region;
2. a tangent-continuous path (:mod:`planner.patterns.paths`): a Dubins way
   from the start pose to the pattern's first track, the pattern with its
   corners rounded to the turn radius, repeated (from its first track again)
   while flight time remains, cut at ``v t_f`` or, with a goal, turned to the
   goal in time;
3. C2 Bernstein segments at one speed (:mod:`planner.patterns.compile`),
   certified segment by segment; J on the mission's grid and time samples.

Speed and turns: the cruise speed is ``SPEED_MARGIN v_max``, the turn radius
``TURN_MARGIN max(v / omega_max, v^2 / a_max)`` (the C2 turn's curvature
peaks about 1.35 times the arc's); where a corner has less room the whole
pattern slows so that ``v / r`` and ``v^2 / r`` keep their limits there. A
plan the certificate refuses is retried slower.

``{"kind": "auto"}`` (and :func:`best_pattern`) ranks candidates by J of the
exact path at the time samples, then compiles and certifies the best few:
parallel tracks over the bounding box of the cells holding the likeliest
X % of the prior (X in :data:`MASS_FRACTIONS`), across and along it, 1.4
sweep widths apart, then the best three of them at other spacings; the
expanding square and the sector around the prior's likeliest cell.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from shapely.geometry import Polygon

from estimator.sensor import SensorModel
from planner.curves.geometry import polygon_signed_distance
from planner.errors import PlannerError
from planner.formats.pattern_spec import (
    AutoPattern,
    CreepingLine,
    ExpandingSquare,
    ParallelTrack,
    PatternSpec,
    Sector,
)
from planner.patterns import iamsar, paths
from planner.patterns.compile import DEGREE, Pieces, certify_pieces, compile_path
from planner.program.assemble import Candidate, hull_degree, objective_for, violations
from planner.program.context import Context
from planner.program.solver import Outcome

SPEED_MARGIN = 0.975  # cruise below v_max: the C2 turns overshoot the cruise speed by about 2 %
TURN_MARGIN = 1.4  # turn radius over v / omega_max: the C2 turn's curvature peaks about 1.35 times the arc's
MASS_FRACTIONS = (0.25, 0.35, 0.45, 0.55, 0.7, 0.85, 1.0)
FIRST_SPACING = 1.4  # stage one: tracks this many sweep widths apart (time is short of full coverage)
REFINE_TOP = 3  # stage two: the best stage-one track layouts ...
REFINE_SPACINGS = (1.0, 1.2, 1.7, 2.0)  # ... at these many sweep widths
SQUARE_SPACINGS = (1.0, 1.4, 1.8)
COMPILE_TOP = 3  # how many of the best-ranked candidates are compiled and certified
AREA_MARGIN_M = 1.0  # paths keep this far inside the area, plus HULL_BULGE times the turn radius
HULL_BULGE = 0.12  # a C2 turn's control points lie up to 0.11 r outside its arc (the in-area test is on them)
CHECK_STEP_M = 2.0  # transit paths are checked against area and obstacles every this many metres
SLOWER = 0.93  # speed factor of each retry when the certificate refuses a plan
RETRIES = 4


class PatternError(PlannerError):
    """A pattern that cannot be flown in this mission (no way to its start, no track fits)."""


@dataclass(frozen=True)
class Layout:
    """One pattern candidate: what it is (``label``, ``params``) and its tracks in flight order.

    Each track is a polyline ``(k, 2)`` flown with its corners rounded;
    consecutive tracks are joined by Dubins turns.
    """

    label: str
    kind: str
    params: dict
    tracks: tuple[np.ndarray, ...]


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


# -- the camera and the prior ---------------------------------------------------------------


def sweep_width_m(sensor: SensorModel, speed_m_s: float, *, step_m: float = 0.5) -> float:
    """The camera's effective sweep width (m): ``W = integral (1 - exp(-E(y))) dy`` across track.

    ``E(y)`` is the exposure of a cell at lateral offset ``y`` from a long
    straight track flown at ``speed_m_s``: ``integral r dx / v`` along it
    (the rate ``r`` of eq. 3.14-3.16 in the vehicle's frame). This is search
    theory's sweep width: a track spacing of ``W`` detects, summed over the
    cells, as much as a perfect sensor of width ``W``.
    """
    reach = sensor.range_max_m
    xs = np.arange(-reach, reach + step_m, step_m)
    ys = np.arange(-reach, reach + step_m, step_m)
    gx, gy = np.meshgrid(xs, ys)
    cells = np.stack([gx.ravel(), gy.ravel()], axis=1)
    rate = sensor.rate(np.zeros((1, 2)), np.zeros(1), cells)[0].reshape(gy.shape)
    exposure = rate.sum(axis=1) * step_m / speed_m_s  # (len(ys),)
    return float((1.0 - np.exp(-exposure)).sum() * step_m)


def likely_box(ctx: Context, fraction: float) -> tuple[float, float, float, float]:
    """Bounding box ``(x0, x1, y0, y1)`` of the fewest cells holding ``fraction`` of the prior, half a cell wider."""
    flat = np.asarray(ctx.prior, dtype=float).ravel()
    order = np.argsort(flat)[::-1]
    count = int(np.searchsorted(np.cumsum(flat[order]), fraction * flat.sum() - 1e-12) + 1)
    cells = ctx.grid.cells_xy[order[:count]]
    hx, hy = 0.5 * ctx.grid.dx_m, 0.5 * ctx.grid.dy_m
    x0, x1, y0, y1 = ctx.area
    return (max(x0, float(cells[:, 0].min()) - hx), min(x1, float(cells[:, 0].max()) + hx),
            max(y0, float(cells[:, 1].min()) - hy), min(y1, float(cells[:, 1].max()) + hy))


def likeliest_cell(ctx: Context) -> np.ndarray:
    if ctx.prior is None:
        x0, x1, y0, y1 = ctx.area
        return np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    return ctx.grid.cells_xy[int(np.argmax(ctx.prior.ravel()))].copy()


# -- speed, turns, the path -----------------------------------------------------------------


def cruise(ctx: Context, accel_max_m_s2: float | None) -> tuple[float, float]:
    """``(speed m/s, turn radius m)`` at cruise."""
    lim = ctx.mission.limits
    v = SPEED_MARGIN * lim.v_max_m_s
    return v, _radius_for(v, math.radians(lim.turn_rate_max_deg_s), accel_max_m_s2)


def _radius_for(v: float, omega: float, accel: float | None) -> float:
    return TURN_MARGIN * max(v / omega, v * v / accel if accel else 0.0)


def _speed_for(radius: float, omega: float, accel: float | None, v_cap: float) -> float:
    v = min(v_cap, omega * radius / TURN_MARGIN)
    if accel:
        v = min(v, math.sqrt(accel * radius / TURN_MARGIN))
    return v


class _Checker:
    """Is a path inside the area (with a margin) and clear of every obstacle by the safety distance?"""

    def __init__(self, ctx: Context, region: Polygon, radius: float) -> None:
        m = ctx.mission
        self.region = region.buffer(-edge_margin(radius), join_style="mitre")
        self.circles, self.polygons = m.circles(), m.polygons()
        self.safety = m.safety_distance_m + 0.5

    def points_ok(self, pts: np.ndarray) -> bool:
        if not iamsar.inside(self.region, pts):
            return False
        if len(self.circles) == 0 and not self.polygons:
            return True
        return bool((clearances(pts, self.circles, self.polygons) >= self.safety).all())

    def __call__(self, path: paths.Path) -> bool:
        total = paths.length(path)
        pts, _ = paths.sample(path, np.linspace(0.0, total, max(2, int(total / CHECK_STEP_M) + 1)))
        return self.points_ok(pts)


def keep_out(ctx: Context, radius: float) -> Polygon | None:
    """The obstacles grown by the safety distance and a turn's hull bulge: tracks stop at its edge."""
    from shapely.geometry import Point
    from shapely.ops import unary_union

    m = ctx.mission
    grow = m.safety_distance_m + edge_margin(radius)
    shapes = [Point(c[0], c[1]).buffer(c[2] + grow) for c in m.circles()]
    shapes += [Polygon(p).buffer(grow) for p in m.polygons()]
    return unary_union(shapes) if shapes else None


def edge_margin(radius: float) -> float:
    """How far inside the area a path with turns of ``radius`` keeps (its control points then stay inside)."""
    return AREA_MARGIN_M + HULL_BULGE * radius


def clearances(pts: np.ndarray, circles: np.ndarray, polygons: tuple[np.ndarray, ...]) -> np.ndarray:
    """Signed distance ``(m,)`` from every point ``(m, 2)`` to the nearest obstacle (inf without obstacles)."""
    best = np.full(len(pts), np.inf)
    if len(circles):
        d = np.hypot(pts[:, None, 0] - circles[None, :, 0], pts[:, None, 1] - circles[None, :, 1]) - circles[None, :, 2]
        best = np.minimum(best, d.min(axis=1))
    for poly in polygons:
        best = np.minimum(best, polygon_signed_distance(pts, poly))
    return best


def _transit(ctx: Context, check: _Checker, p1: np.ndarray, psi1: float, radius: float) -> paths.Path:
    """A way from the mission's start pose to pose 1 that ``check`` accepts (Dubins, with a lead-in or a via point)."""
    m = ctx.mission
    start = ctx.start
    psi0 = m.start_psi_rad
    if psi0 is None:
        gap = p1 - start
        psi0 = paths.heading_of(gap) if np.hypot(*gap) > 1e-6 else psi1
    head = np.array([math.cos(psi0), math.sin(psi0)])
    for lead in (0.0, radius, 2 * radius, 4 * radius):
        pre: paths.Path = (paths.Leg(start, start + lead * head),) if lead > 0 else ()
        if pre and not check(pre):
            break
        way = connect(ctx, check, start + lead * head, psi0, p1, psi1, radius, via=lead == 0.0)
        if way is not None:
            return pre + way
    raise PatternError("no Dubins way from the start pose to the pattern stays inside the area and clear of obstacles")


def connect(ctx: Context, check: _Checker, p0: np.ndarray, psi0: float, p1: np.ndarray, psi1: float, radius: float,
            *, via: bool = True) -> paths.Path | None:
    """The shortest Dubins way between two poses that ``check`` accepts, else one through a pose beside an
    obstacle (:func:`_via_points`), else None."""
    way = paths.dubins(p0, psi0, p1, psi1, radius, accept=check)
    if way is not None or not via:
        return way
    best: paths.Path | None = None
    for point, psi_v in _via_points(ctx, radius):
        first = paths.dubins(p0, psi0, point, psi_v, radius, accept=check)
        if first is None:
            continue
        second = paths.dubins(point, psi_v, p1, psi1, radius, accept=check)
        if second is not None and (best is None or paths.length(first + second) < paths.length(best)):
            best = first + second
    return best


def _via_points(ctx: Context, radius: float) -> list[tuple[np.ndarray, float]]:
    """Poses around each obstacle (8 bearings, both senses), tangent to a ring outside its safety distance."""
    m = ctx.mission
    rings = [(c[:2], c[2]) for c in m.circles()]
    rings += [(p.mean(axis=0), float(np.hypot(*(p - p.mean(axis=0)).T).max())) for p in m.polygons()]
    out = []
    for centre, rad in rings:
        ring = rad + m.safety_distance_m + 2.0 * radius
        for k in range(8):
            a = k * math.pi / 4
            p = centre + ring * np.array([math.cos(a), math.sin(a)])
            out += [(p, a + math.pi / 2), (p, a - math.pi / 2)]
    return out


def pattern_path(ctx: Context, layout: Layout, *, speed: float, radius: float, region: Polygon) -> tuple[paths.Path, float]:
    """The flown path of ``layout`` (start way, pattern, repeats, goal) and its speed (<= ``speed``)."""
    m = ctx.mission
    omega = math.radians(m.limits.turn_rate_max_deg_s)
    accel = layout.params.get("accel_max_m_s2")
    check = _Checker(ctx, region, radius)
    body: paths.Path = ()
    for track in layout.tracks:  # a loop over tracks
        piece = paths.fillet(track, radius)
        if body:
            end, psi_end = paths.end_pose(body)
            q, psi_q = piece[0].at(np.array([0.0]))
            turn = connect(ctx, check, end, psi_end, q[0], float(psi_q[0]), radius)
            if turn is None:
                raise PatternError(f"{layout.label}: no turn between two tracks stays inside the area and clear "
                                   "of obstacles")
            body = body + turn
        body = body + piece
    turns = [p.radius_m for p in body if isinstance(p, paths.Turn)]
    r_min = min(turns) if turns else radius
    v = _speed_for(r_min, omega, accel, speed) if r_min < radius - 1e-9 else speed
    if not check(body):
        raise PatternError(f"{layout.label}: the pattern leaves the area or comes too near an obstacle")
    p1, psi1 = body[0].at(np.array([0.0]))
    flown = _transit(ctx, check, p1[0], float(psi1[0]), radius) + body
    tf = m.nominal_duration_s
    goal = ctx.goal
    budget = v * tf
    reserve = 0.0 if goal is None else float(np.hypot(*(goal - ctx.start))) + float(np.hypot(*(ctx.area[1] - ctx.area[0], ctx.area[3] - ctx.area[2])))
    while paths.length(flown) < budget + reserve:  # repeat the pattern from its first track
        end, psi_end = paths.end_pose(flown)
        back = connect(ctx, check, end, psi_end, p1[0], float(psi1[0]), radius)
        if back is None:
            break
        flown = flown + back + body
    if goal is None:
        if paths.length(flown) < budget:
            v = paths.length(flown) / tf
            return flown, v
        return paths.truncate(flown, budget), v
    return _to_goal(flown, goal, budget, radius, check, tf)


def _to_goal(flown: paths.Path, goal: np.ndarray, budget: float, radius: float, check: _Checker,
             tf: float) -> tuple[paths.Path, float]:
    """The longest prefix of ``flown`` from which a turn and a straight line reach ``goal`` within ``budget``."""
    total = paths.length(flown)
    best: tuple[paths.Path, float] | None = None
    for cut in np.arange(min(total, budget), -1e-9, -10.0):  # a coarse scan from the far end
        head = paths.truncate(flown, float(cut)) if cut > 1e-9 else ()
        if head:
            p, psi = paths.end_pose(head)
        else:
            p, psi = flown[0].at(np.array([0.0]))
            p, psi = p[0], float(psi[0])
        tail = paths.turn_to_point(p, psi, goal, radius, accept=check)
        if tail is None:
            continue
        length = cut + paths.length(tail)
        if length <= budget:
            best = (head + tail, length / tf)
            break
    if best is None:
        raise PatternError("no way from the pattern to the goal in time")
    return best


# -- candidates -----------------------------------------------------------------------------


def region_of(ctx: Context, box: tuple[float, float, float, float] | None) -> Polygon:
    x0, x1, y0, y1 = box if box is not None else ctx.area
    return iamsar.box_region(x0, x1, y0, y1)


def layouts_for(ctx: Context, spec: PatternSpec, *, spacing_m: float) -> list[Layout]:
    """The candidate layouts of a pattern block (one for an explicit kind with every parameter; many for ``auto``)."""
    accel = spec.accel_max_m_s2
    start = ctx.start
    radius = cruise(ctx, accel)[1]
    inset = radius + edge_margin(radius) + AREA_MARGIN_M  # a Dubins turn reaches one radius beyond a track end
    tf = ctx.mission.nominal_duration_s
    reach = 2.0 * ctx.mission.limits.v_max_m_s * tf
    if isinstance(spec, ParallelTrack | CreepingLine):
        box = None if spec.box_m is None else (spec.box_m.x_min_m, spec.box_m.x_max_m, spec.box_m.y_min_m, spec.box_m.y_max_m)
        region = region_of(ctx, box)
        spacing = spec.spacing_m or spacing_m
        if isinstance(spec, ParallelTrack):
            track = spec.track_deg if spec.track_deg is not None else iamsar.long_axis_deg(region)
            lanes = iamsar.parallel_track(region, spacing_m=spacing, track_deg=track, start=start, end_inset_m=inset,
                                          min_gap_m=2 * radius, keep_out=keep_out(ctx, radius))
            params = {"spacing_m": spacing, "track_deg": track}
        else:
            lanes = iamsar.creeping_line(region, spacing_m=spacing, creep_deg=spec.creep_deg, start=start,
                                         end_inset_m=inset, min_gap_m=2 * radius, keep_out=keep_out(ctx, radius))
            params = {"spacing_m": spacing, "creep_deg": spec.creep_deg}
        return [Layout(f"{spec.kind} {_params_text(params)}", spec.kind, {**params, "box": box, "accel_max_m_s2": accel},
                       tuple(lanes))]
    if isinstance(spec, ExpandingSquare):
        datum = np.asarray(spec.datum_m, dtype=float) if spec.datum_m is not None else likeliest_cell(ctx)
        spacing = spec.spacing_m or spacing_m
        pts = _inside_prefix(ctx, _roomy_start(iamsar.expanding_square(
            datum, spacing_m=spacing, first_leg_deg=spec.first_leg_deg, reach_m=reach), radius), inset)
        params = {"datum_m": datum.tolist(), "spacing_m": spacing, "first_leg_deg": spec.first_leg_deg}
        return [Layout(f"expanding_square {_params_text(params)}", spec.kind, {**params, "accel_max_m_s2": accel}, (pts,))]
    if isinstance(spec, Sector):
        datum = np.asarray(spec.datum_m, dtype=float) if spec.datum_m is not None else likeliest_cell(ctx)
        pts = iamsar.sector(datum, radius_m=spec.radius_m, first_leg_deg=spec.first_leg_deg)
        params = {"datum_m": datum.tolist(), "radius_m": spec.radius_m, "first_leg_deg": spec.first_leg_deg}
        return [Layout(f"sector {_params_text(params)}", spec.kind, {**params, "accel_max_m_s2": accel}, (pts,))]
    if isinstance(spec, AutoPattern):
        return _auto_layouts(ctx, spacing_m=spacing_m, accel=accel, reach=reach, inset=inset, radius=radius)
    raise TypeError(f"unknown pattern kind {type(spec).__name__}")


def _roomy_start(pts: np.ndarray, radius: float) -> np.ndarray:
    """The expanding square from its first corner whose next leg has room for two turns of ``radius``.

    The innermost legs (one spacing) are shorter than two turn radii when the
    spacing is below ``2 r``; the camera, looking ahead, sees the datum from
    the first wider ring.
    """
    legs = np.hypot(*np.diff(pts, axis=0).T)
    roomy = np.flatnonzero(legs[1:] >= 2 * radius - 1e-9)
    first = int(roomy[0]) if len(roomy) else 0
    return pts[first:]


def _inside_prefix(ctx: Context, pts: np.ndarray, margin: float) -> np.ndarray:
    """The way points up to the first one closer than ``margin`` to the area's edge (at least the first two)."""
    ok = np.array([iamsar.inside(region_of(ctx, None), p[None], margin_m=margin) for p in pts])
    bad = np.flatnonzero(~ok)
    stop = len(pts) if not len(bad) else max(2, int(bad[0]))
    return pts[:stop]


def _params_text(params: dict) -> str:
    parts = []
    for k, v in params.items():
        if v is None:
            continue
        if isinstance(v, list):
            parts.append(f"{k} [{', '.join(f'{c:.0f}' for c in v)}]")
        else:
            parts.append(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}")
    return ", ".join(parts)


def _auto_layouts(ctx: Context, *, spacing_m: float, accel: float | None, reach: float, inset: float,
                  radius: float) -> list[Layout]:
    """Stage one of ``auto``: every likeliest box, both track directions, at ``FIRST_SPACING`` sweep widths;
    expanding squares and sectors around the likeliest cell."""
    out: list[Layout] = []
    seen: set[tuple] = set()
    for fraction in MASS_FRACTIONS:
        box = likely_box(ctx, fraction)
        key = tuple(round(b, 3) for b in box)
        if key in seen:
            continue
        seen.add(key)
        long_deg = iamsar.long_axis_deg(region_of(ctx, box))
        for track in (long_deg, long_deg + 90.0):
            lay = _track_layout(ctx, box, fraction, track % 360.0, FIRST_SPACING * spacing_m, accel=accel,
                                inset=inset, radius=radius)
            if lay is not None:
                out.append(lay)
    datum = likeliest_cell(ctx)
    for factor in SQUARE_SPACINGS:
        spacing = factor * spacing_m
        pts = _inside_prefix(ctx, _roomy_start(iamsar.expanding_square(
            datum, spacing_m=spacing, first_leg_deg=0.0, reach_m=reach), radius), inset)
        params = {"datum_m": datum.tolist(), "spacing_m": spacing}
        out.append(Layout(f"expanding_square {_params_text(params)}", "expanding_square",
                          {**params, "accel_max_m_s2": accel}, (pts,)))
    for fraction in (0.55, 0.85):
        x0, x1, y0, y1 = likely_box(ctx, fraction)
        sector_r = 0.5 * max(x1 - x0, y1 - y0)
        params = {"datum_m": datum.tolist(), "radius_m": sector_r, "mass_fraction": fraction}
        out.append(Layout(f"sector {_params_text(params)}", "sector", {**params, "accel_max_m_s2": accel},
                          (iamsar.sector(datum, radius_m=sector_r, first_leg_deg=0.0),)))
    return out


def _track_layout(ctx: Context, box: tuple[float, float, float, float], fraction: float, track: float,
                  spacing: float, *, accel: float | None, inset: float, radius: float) -> Layout | None:
    try:
        lanes = iamsar.parallel_track(region_of(ctx, box), spacing_m=spacing, track_deg=track, start=ctx.start,
                                      end_inset_m=inset, min_gap_m=2 * radius, keep_out=keep_out(ctx, radius))
    except ValueError:
        return None
    params = {"spacing_m": spacing, "track_deg": track, "mass_fraction": fraction}
    return Layout(f"parallel_track {_params_text(params)}", "parallel_track",
                  {**params, "box": box, "accel_max_m_s2": accel}, tuple(lanes))


def _refined(ctx: Context, scored: list[tuple[float, Layout]], *, spacing_m: float, accel: float | None) -> list[Layout]:
    """Stage two of ``auto``: the best ``REFINE_TOP`` track layouts of stage one at ``REFINE_SPACINGS`` sweep widths."""
    radius = cruise(ctx, accel)[1]
    inset = radius + edge_margin(radius) + AREA_MARGIN_M
    tracks = [lay for _, lay in sorted(scored, key=lambda item: item[0]) if lay.kind == "parallel_track"]
    out = []
    for lay in tracks[:REFINE_TOP]:
        for factor in REFINE_SPACINGS:
            new = _track_layout(ctx, lay.params["box"], lay.params["mass_fraction"], lay.params["track_deg"],
                                factor * spacing_m, accel=accel, inset=inset, radius=radius)
            if new is not None:
                out.append(new)
    return out


# -- scoring, compiling, certifying ---------------------------------------------------------


def _times(ctx: Context) -> np.ndarray:
    m = ctx.mission
    return np.linspace(0.0, m.nominal_duration_s, m.planner.time_samples)


def path_value(ctx: Context, path: paths.Path, speed: float) -> float:
    """J of the exact path flown at ``speed`` on the mission's grid and time samples (the report evaluator)."""
    poses, psi = paths.sample(path, speed * _times(ctx))
    return float(objective_for(ctx, DEGREE, stage="report").value_of_poses(poses, psi, ctx.mission.nominal_duration_s))


def pieces_value(ctx: Context, pieces: Pieces) -> float:
    """J of Bernstein pieces on the mission's grid and time samples (the same evaluator as every composite plan)."""
    cpts, bases = stacked_bases(ctx, pieces)
    report = objective_for(ctx, DEGREE, stage="report", sample_bases=bases)
    return float(report.value(cpts, ctx.mission.nominal_duration_s))


def stacked_bases(ctx: Context, pieces: Pieces) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """Stacked control points ``(S (n + 1), 2)`` and the ``(K, S (n + 1))`` position and velocity bases at the samples."""
    from planner.curves import bernstein

    times = _times(ctx)
    n = len(pieces[0][0]) - 1
    durations = np.array([t for _, t in pieces])
    ends = np.cumsum(durations)
    k = np.minimum(np.searchsorted(ends, times, side="right"), len(pieces) - 1)
    begin = ends[k] - durations[k]
    s = np.clip((times - begin) / durations[k], 0.0, 1.0)
    pos = bernstein.basis_matrix(n, s)
    vel = (bernstein.basis_matrix(n - 1, s) @ bernstein.derivative_matrix(n)) / durations[k][:, None]
    big_b = np.zeros((len(times), len(pieces) * (n + 1)))
    big_d = np.zeros_like(big_b)
    cols = k[:, None] * (n + 1) + np.arange(n + 1)[None, :]
    rows = np.arange(len(times))[:, None]
    big_b[rows, cols] = pos
    big_d[rows, cols] = vel
    return np.concatenate([c for c, _ in pieces]), (big_b, big_d)


def compile_layout(ctx: Context, layout: Layout) -> PatternPlan:
    """Compile one layout into certified pieces, slowing down until the certificate holds (or giving up)."""
    t0 = time.perf_counter()
    m = ctx.mission
    accel = layout.params.get("accel_max_m_s2")
    v, radius = cruise(ctx, accel)
    region = region_of(ctx, None)
    hull = hull_degree(m, DEGREE)
    cand: Candidate | None = None
    for _attempt in range(RETRIES):
        path, speed = pattern_path(ctx, layout, speed=v, radius=radius, region=region)
        pieces = _merge_short(compile_path(path, speed))
        pieces = _fix_total(pieces, m.nominal_duration_s)
        bounds = certify_pieces(pieces, hull_degree=hull, circles=m.circles(), polygons=m.polygons(), area=ctx.area).worst
        bad = violations(m, bounds)
        if accel is not None and bounds.accel_max_m_s2 > accel * (1 + 1e-9):
            bad.append(f"acceleration up to {bounds.accel_max_m_s2:.3f} m/s^2 exceeds accel_max_m_s2 {accel} m/s^2")
        j = pieces_value(ctx, pieces) if m.planner.objective == "detection" and ctx.prior is not None else 0.0
        outcome = Outcome(z=np.zeros(0), status="pattern", message=f"{layout.label}, certified" if not bad else
                          f"{layout.label}: " + "; ".join(bad), iterations=0, evaluations=0,
                          time_s=time.perf_counter() - t0, max_violation=0.0 if not bad else 1.0)
        durations = np.array([t for _, t in pieces])
        cand = Candidate(DEGREE, f"pattern: {layout.label}", np.concatenate([c for c, _ in pieces]),
                         float(durations.sum()), j, j, bounds, bad, outcome,
                         fractions=tuple(durations / durations.sum()))
        if not bad:
            break
        v *= SLOWER  # slower at the same radius: every turn rate and acceleration drops
    return PatternPlan(layout, cand, pieces, speed, radius, (), time.perf_counter() - t0)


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

    def rank(batch: list[Layout]) -> None:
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
        rank(_refined(ctx, scored, spacing_m=spacing, accel=spec.accel_max_m_s2))
    if not scored:
        raise PatternError("no pattern can be flown: " + "; ".join(problems[:3]))
    scored.sort(key=lambda item: item[0])
    plans = []
    for _, layout in scored[:top]:
        plans.append(compile_layout(ctx, layout))
        if deadline is not None and time.perf_counter() > deadline and any(p.feasible for p in plans):
            break
    certified = [p for p in plans if p.feasible]
    pick = min(certified or plans, key=lambda p: p.objective)
    ranked = tuple((layout.label, value) for value, layout in scored)
    return PatternPlan(pick.layout, pick.candidate, pick.pieces, pick.speed_m_s, pick.turn_radius_m, ranked,
                       time.perf_counter() - t0)
