"""The flown path of a pattern layout: cruise speed and turn radius, Dubins ways, checks, the goal.

The cruise speed is ``SPEED_MARGIN v_max``, the turn radius
``TURN_MARGIN max(v / omega_max, v^2 / a_max)`` (the C2 turn's curvature
peaks about 1.35 times the arc's); where a corner has less room the whole
pattern slows so that ``v / r`` and ``v^2 / r`` keep their limits there.
A path keeps ``edge_margin(r)`` inside the area (a C2 turn's control points
bulge outside its arc) and the safety distance (plus a margin) from every
obstacle, checked every ``CHECK_STEP_M`` metres; the certificate has the
last word.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from shapely.geometry import MultiPolygon, Point, Polygon
from shapely.ops import unary_union

from planner.curves.geometry import polygon_signed_distance
from planner.errors import PlannerError
from planner.formats.mission import PolygonArea
from planner.patterns import iamsar, paths
from planner.program.context import Context

SPEED_MARGIN = 0.975  # cruise below v_max: the C2 turns overshoot the cruise speed by about 2 %
TURN_MARGIN = 1.4  # turn radius over v / omega_max: the C2 turn's curvature peaks about 1.35 times the arc's
AREA_MARGIN_M = 1.0  # paths keep this far inside the area, plus HULL_BULGE times the turn radius
HULL_BULGE = 0.12  # a C2 turn's control points lie up to 0.11 r outside its arc (the in-area test is on them)
CHECK_STEP_M = 2.0  # paths are checked against area and obstacles every this many metres


class PatternError(PlannerError):
    """A pattern that cannot be flown in this mission (no way to its start, no track fits)."""


@dataclass(frozen=True)
class Layout:
    """One pattern candidate: what it is (``label``, ``params``) and its tracks in flight order.

    Each track is a polyline ``(k, 2)`` flown with its corners rounded;
    consecutive tracks are joined by Dubins ways.
    """

    label: str
    kind: str
    params: dict[str, Any]
    tracks: tuple[np.ndarray, ...]


def region_of(ctx: Context, box: tuple[float, float, float, float] | None,
              polygon: Sequence[tuple[float, float]] | None = None) -> iamsar.Region:
    """The search region as shapely geometry: the mission's area (its polygon and holes, when it is one),
    cut to ``box`` or to ``polygon`` when given (a box across a concave area's notch can leave two pieces)."""
    a = ctx.mission.area
    cut = None
    if polygon is not None:
        cut = Polygon(polygon)
    elif box is not None:
        cut = iamsar.box_region(*box)
    if not isinstance(a, PolygonArea):
        return cut if cut is not None else iamsar.box_region(*ctx.area)
    area = Polygon(a.vertices_m, a.holes_m)
    if cut is None:
        return area
    part = area.intersection(cut)
    pieces = [g for g in getattr(part, "geoms", [part]) if isinstance(g, Polygon) and g.area > 0]
    if not pieces:
        raise PatternError("the pattern's region does not overlap the search area")
    return pieces[0] if len(pieces) == 1 else MultiPolygon(pieces)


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

    def __init__(self, ctx: Context, region: iamsar.Region, radius: float) -> None:
        m = ctx.mission
        self.region = turn_room(region, radius)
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


def turn_room(region: iamsar.Region, radius: float) -> iamsar.Region:
    """Where a path with turns of ``radius`` may go in ``region`` (the area): ``edge_margin`` inside its edge."""
    return region.buffer(-edge_margin(radius), join_style="mitre")


def keep_out(ctx: Context, radius: float) -> Polygon | MultiPolygon | None:
    """The obstacles grown by the safety distance and a turn's hull bulge: tracks stop at its edge."""
    m = ctx.mission
    grow = m.safety_distance_m + edge_margin(radius)
    shapes = [Point(c[0], c[1]).buffer(c[2] + grow) for c in m.circles()]
    shapes += [Polygon(p).buffer(grow) for p in m.polygons()]
    if not shapes:
        return None
    union = unary_union(shapes)
    if not isinstance(union, Polygon | MultiPolygon):  # a union of areas is an area
        raise PatternError(f"the grown obstacles make a {union.geom_type}, not an area")
    return union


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


def pattern_path(ctx: Context, layout: Layout, *, speed: float, radius: float, region: iamsar.Region) -> tuple[paths.Path, float]:
    """The flown path of ``layout`` (start way, pattern, repeats, goal) and its speed (<= ``speed``)."""
    m = ctx.mission
    omega = math.radians(m.limits.turn_rate_max_deg_s)
    accel = layout.params.get("accel_max_m_s2")
    check = _Checker(ctx, region, radius)
    tf = m.nominal_duration_s
    goal = ctx.goal
    reserve = 0.0 if goal is None else float(np.hypot(*(goal - ctx.start))) + float(np.hypot(*(ctx.area[1] - ctx.area[0], ctx.area[3] - ctx.area[2])))
    body: paths.Path = ()
    body_m = 0.0  # the length of body, kept as it grows
    for track in layout.tracks:  # a loop over tracks
        if body_m >= speed * tf + reserve:  # the flight ends before the next track
            break
        piece = paths.fillet(track, radius)
        if body:
            end, psi_end = paths.end_pose(body)
            q, psi_q = piece[0].at(np.array([0.0]))
            turn = connect(ctx, check, end, psi_end, q[0], float(psi_q[0]), radius)
            if turn is None:
                raise PatternError(f"{layout.label}: no turn between two tracks stays inside the area and clear "
                                   "of obstacles")
            body, body_m = body + turn, body_m + paths.length(turn)
        body, body_m = body + piece, body_m + paths.length(piece)
    turns = [p.radius_m for p in body if isinstance(p, paths.Turn)]
    r_min = min(turns) if turns else radius
    v = _speed_for(r_min, omega, accel, speed) if r_min < radius - 1e-9 else speed
    if not check(body):
        raise PatternError(f"{layout.label}: the pattern leaves the area or comes too near an obstacle")
    p1, psi1 = body[0].at(np.array([0.0]))
    flown = _transit(ctx, check, p1[0], float(psi1[0]), radius) + body
    budget = v * tf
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
            pts, psis = flown[0].at(np.array([0.0]))
            p, psi = pts[0], float(psis[0])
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


