"""The way to a plan's start (or home), planned around the obstacles and certified like a plan.

:func:`plan_transit` finds the shortest polyline from the vehicle to the plan's start
through a visibility graph of the obstacles grown by the safety distance (and a margin),
kept inside the area, then flies it as C2 Bernstein segments of degree :data:`DEGREE`:

- a braking segment first when the vehicle is moving (its velocity to rest, straight on);
- where the vehicle is nearer an obstacle than the graph's margin (a hold braked it there), a
  straight leg out to the margin's edge; inside the safety distance itself that leg may only
  lead away: its clearance is never below the vehicle's own (:data:`WAY_OUT_TOL_M`);
- per straight leg, from rest to rest (velocity and acceleration zero at both ends, so
  every join is C2 and the turn at a corner is made at rest): a segment up to the transit's
  speed, a straight segment on at it and a segment down again, C2 at their joins; a leg
  too short to reach that speed is one rest-to-rest segment;
- a last segment from rest to the plan's start state (position, velocity and
  acceleration at t = 0, eq. 2.9 at the end), along a lead-in leg behind the start.

Each segment's duration is stretched until its certified speed and acceleration are
within the limits. The certificate (:func:`planner.curves.certify.certify_pieces`)
gives speed, turn rate (zero on a straight leg; undefined at the stops, where the
vehicle turns on the spot), acceleration, clearance and in-area for every instant; a
transit is returned only when the clearance is at least the safety distance and it
stays in the area, else :class:`TransitError` names the clearance found. A vehicle
inside the safety distance (but outside the obstacle) gets a transit whose certified
clearance is its own less :data:`WAY_OUT_TOL_M`: the way out never brings it closer.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial

import numpy as np
from shapely.geometry import LineString, Point, Polygon
from shapely.geometry.base import BaseGeometry
from shapely.ops import nearest_points, unary_union

from planner.curves.certify import Bounds, certify_pieces
from planner.curves.trajectory import CompositeTrajectory
from planner.errors import PlannerError
from planner.formats.mission import CircleObstacle, Mission

DEGREE = 8
MARGIN_M = 1.0  # beyond the safety distance: the graph's edges keep this much more
EXIT_PUSH_M = 0.05  # a way out of the margin band ends this far inside the free space
# a way out from inside the safety distance is certified never closer than its start, less this
# (the certificate's bound is a lower bound: it cannot equal the exact clearance where it starts)
WAY_OUT_TOL_M = 0.02
CIRCLE_SIDES = 16
STRETCH = 1.25
MAX_STRETCHES = 40


class TransitError(PlannerError):
    """No certified transit: the message names what failed (clearance, area, limits)."""


@dataclass(frozen=True)
class Transit:
    """A certified transit: ``trajectory`` (a CompositeTrajectory), its ``bounds``, the ``waypoints`` (k, 2)."""

    trajectory: CompositeTrajectory
    bounds: Bounds
    waypoints: np.ndarray
    safety_distance_m: float

    @property
    def duration_s(self) -> float:
        return float(self.trajectory.duration_s)


TRANSIT_SPEED_SHARE = 0.6  # of the mission's v_max_m_s, unless plan_transit is given a speed
TRANSIT_REACH_M = 5000.0  # how far from the search area a transit may start


def _keep_out(mission: Mission, grow: float) -> BaseGeometry | None:
    shapes = []
    for cx, cy, r in mission.circles():
        # a polygon circumscribing the grown circle (its edges are outside the circle)
        rr = (r + grow) / math.cos(math.pi / CIRCLE_SIDES)
        ang = np.linspace(0.0, 2 * math.pi, CIRCLE_SIDES, endpoint=False)
        shapes.append(Polygon(np.stack([cx + rr * np.cos(ang), cy + rr * np.sin(ang)], axis=1)))
    shapes += [Polygon(p).buffer(grow, join_style="mitre") for p in mission.polygons()]
    return unary_union(shapes) if shapes else None


def _area(mission: Mission) -> BaseGeometry:
    a = mission.area
    box: BaseGeometry = Polygon([(a.x_min_m, a.y_min_m), (a.x_max_m, a.y_min_m), (a.x_max_m, a.y_max_m), (a.x_min_m, a.y_max_m)])
    for part in mission.area_outside():
        box = box.difference(Polygon(part))
    return box


def _reach(mission: Mission) -> BaseGeometry:
    """The area's bounding box grown by ``TRANSIT_REACH_M`` (convex): where a transit may start."""
    return _area(mission).envelope.buffer(TRANSIT_REACH_M, join_style="mitre")


def _free(mission: Mission) -> tuple[BaseGeometry, BaseGeometry | None]:
    """Where a transit may fly, and the grown obstacles.

    The search area is not a fence for the way to it: a vehicle often takes off outside the area,
    so the transit keeps clear of the grown obstacles within ``TRANSIT_REACH_M`` of the area.
    """
    keep_out = _keep_out(mission, float(mission.safety_distance_m) + MARGIN_M)
    area = _reach(mission)
    return (area if keep_out is None else area.difference(keep_out)), keep_out


def _clearance(mission: Mission, shape: BaseGeometry) -> float:
    """The exact distance from ``shape`` to the nearest obstacle's edge (inf without obstacles)."""
    gaps = [shape.distance(Point(cx, cy)) - r for cx, cy, r in mission.circles()]
    gaps += [shape.distance(Polygon(p)) for p in mission.polygons()]
    return min(gaps, default=math.inf)


def _way_out(mission: Mission, free: BaseGeometry, reach: BaseGeometry, p: np.ndarray, *,
             inside_safety: bool = False) -> np.ndarray | None:
    """The nearest point of ``free`` from ``p`` when ``p`` is in the margin band: the straight way
    there keeps the safety distance from every obstacle (exact distances, not the graph's
    polygons). With ``inside_safety``, ``p`` may also be nearer than the safety distance (not
    inside an obstacle): the way out then keeps ``p``'s own clearance, so it only leads away.
    ``None`` when ``p`` is too near, beyond the reach, or has no straight way out."""
    own = _clearance(mission, Point(p))
    safety = float(mission.safety_distance_m)
    keep = min(safety, own) if inside_safety else safety
    if not reach.covers(Point(p)) or own < keep or own <= 0.0:
        return None
    _, near = nearest_points(Point(p), free)
    q = np.array(near.coords[0])
    step = q - p
    if float(np.linalg.norm(step)) > 1e-9:  # a hair past the boundary, so the graph sees it inside
        q = q + EXIT_PUSH_M * step / float(np.linalg.norm(step))
    way = LineString([p, q])
    if not (free.covers(Point(q)) and _clearance(mission, way) >= keep - 1e-9):  # reach is convex: p, q in it
        return None
    return q


def _route(mission: Mission, a: np.ndarray, b: np.ndarray, vehicle: str = "the vehicle's position") -> np.ndarray:
    """Shortest polyline a -> b clear of the grown obstacles and inside the area (visibility graph).

    An end inside the margin band (clear of the safety distance, not of the margin: a vehicle
    left hovering near an obstacle) is joined by a straight leg to the band's nearest edge; the
    vehicle's end (``a``) may be inside the safety distance too, when that leg leads away."""
    free, keep_out = _free(mission)
    ends: list[list[np.ndarray]] = [[], []]
    for k, (name, p) in enumerate(((vehicle, a), ("the plan's start", b))):
        if free.covers(Point(p)):
            continue
        out = _way_out(mission, free, _reach(mission), p, inside_safety=k == 0)
        if out is None:
            where = ("is inside an obstacle or has no straight way out of the obstacle clearance" if k == 0
                     else "is within the obstacle clearance")
            raise TransitError(f"no certified transit: {name} {np.round(p, 2).tolist()} {where} "
                               f"(safety_distance_m {mission.safety_distance_m:g}) or is more than "
                               f"{TRANSIT_REACH_M:g} m from the area")
        ends[k] = [p]
        if k == 0:
            a = out
        else:
            b = out
    nodes = [a, b]
    if keep_out is not None:
        corners = keep_out.buffer(0.05, join_style="mitre")  # a corner's node just outside it
        rings = [corners.exterior] if corners.geom_type == "Polygon" else [g.exterior for g in corners.geoms]
        for ring in rings:
            nodes += [np.array(c) for c in list(ring.coords)[:-1]]

    def visible(p: np.ndarray, q: np.ndarray) -> bool:
        return bool(free.covers(LineString([p, q]))) if np.linalg.norm(p - q) > 1e-9 else True

    dist = {0: 0.0}
    prev: dict[int, int] = {}
    heap = [(0.0, 0)]
    done: set[int] = set()
    while heap:  # Dijkstra over the visibility graph, edges tested when reached
        d, i = heapq.heappop(heap)
        if i in done:
            continue
        done.add(i)
        if i == 1:
            break
        for j in range(len(nodes)):
            if j in done:
                continue
            nd = d + float(np.linalg.norm(nodes[j] - nodes[i]))
            if nd < dist.get(j, math.inf) and visible(nodes[i], nodes[j]):
                dist[j], prev[j] = nd, i
                heapq.heappush(heap, (nd, j))
    if 1 not in done:
        raise TransitError(f"no certified transit: no way from {np.round(a, 2).tolist()} to the plan's start "
                           f"{np.round(b, 2).tolist()} keeps the obstacle clearance (safety_distance_m "
                           f"{mission.safety_distance_m:g} + {MARGIN_M} m) inside the area")
    path = [1]
    while path[-1] != 0:
        path.append(prev[path[-1]])
    return np.array([*ends[0], *(nodes[i] for i in reversed(path)), *ends[1]])


def _segment(p0: np.ndarray, v0: np.ndarray, a0: np.ndarray, p1: np.ndarray, v1: np.ndarray, a1: np.ndarray,
             t: float, n: int = DEGREE) -> np.ndarray:
    """Degree-n control points with end jets (eq. 2.9), the middle ones evenly between the jets."""
    c = np.zeros((n + 1, 2))
    step, curv = t / n, t * t / (n * (n - 1))
    c[0], c[1] = p0, p0 + step * v0
    c[2] = 2 * c[1] - c[0] + curv * a0
    c[n], c[n - 1] = p1, p1 - step * v1
    c[n - 2] = 2 * c[n - 1] - c[n] + curv * a1
    for k in range(3, n - 2):
        s = (k - 2) / (n - 4)
        c[k] = (1 - s) * c[2] + s * c[n - 2]
    return c


def _leg(q0: np.ndarray, q1: np.ndarray, zero: np.ndarray, t: float) -> np.ndarray:
    """A straight leg from rest at ``q0`` to rest at ``q1`` in ``t`` seconds."""
    return _segment(q0, zero, zero, q1, zero, zero, t)


# the ramp up to the cruise speed V: its velocity control points are 0, 0, V/2 (four times), V, V, so
# its speed stays within V, and its acceleration's are at most 3.5 V / t (n (n - 1) / t^2 times V t / 16):
# the first duration tried, then shortened to what its certified acceleration allows (about 0.8 V / t)
RAMP_ACCEL_PER_SPEED = 3.5


def _leg_pieces(q0: np.ndarray, q1: np.ndarray, speed: float, accel: float,
                certify_one: Callable[[np.ndarray, float], Bounds]) -> list[tuple[np.ndarray, float]]:
    """A straight leg from rest at ``q0`` to rest at ``q1``: up to ``speed``, on at it, down again (three
    pieces, C2 at their joins), or one rest-to-rest piece where the leg is too short to reach ``speed``."""
    length = float(np.linalg.norm(q1 - q0))
    u, zero = (q1 - q0) / length, np.zeros(2)

    def ramp_up(t: float) -> np.ndarray:
        return _segment(q0, zero, zero, q0 + 0.5 * speed * t * u, speed * u, zero, t)

    up, t_ramp = _fit_time(ramp_up, RAMP_ACCEL_PER_SPEED * speed / accel, speed, accel, certify_one)
    # its acceleration scales as 1 / t: the shortest ramp within ``accel``, by its certificate
    up, t_ramp = _fit_time(ramp_up, t_ramp * certify_one(up, t_ramp).accel_max_m_s2 / accel * 1.001, speed, accel,
                           certify_one)
    ramp = 0.5 * speed * t_ramp  # metres of each ramp: its mean speed is half the cruise's
    if 2.0 * ramp < length:
        a, b = q0 + ramp * u, q1 - ramp * u
        cruise = a + np.linspace(0.0, 1.0, DEGREE + 1)[:, None] * (b - a)  # evenly spaced: constant velocity
        down = _segment(b, speed * u, zero, q1, zero, zero, t_ramp)  # the ramp up, run backwards
        return [(up, t_ramp), (cruise, (length - 2.0 * ramp) / speed), (down, t_ramp)]
    t0 = max(2.0 * length / speed, 2.0 * math.sqrt(length / accel))
    return [_fit_time(partial(_leg, q0, q1, zero), t0, speed, accel, certify_one)]


def _fit_time(make: Callable[[float], np.ndarray], t0: float, speed: float, accel: float,
              certify_one: Callable[[np.ndarray, float], Bounds]) -> tuple[np.ndarray, float]:
    t = t0
    for _ in range(MAX_STRETCHES):  # stretch until within the limits
        c = make(t)
        b = certify_one(c, t)
        if b.speed_max_m_s <= speed + 1e-9 and b.accel_max_m_s2 <= accel + 1e-9:
            return c, t
        t *= STRETCH
    raise TransitError(f"no certified transit: a segment stays above {speed:g} m/s or {accel:g} m/s^2")


KEEP_CLEAR_MIN_RADIUS_M = 0.1  # a keep-clear point nearer than the safety distance still gets a circle


def keep_clear_mission(mission: Mission, keep_clear: Sequence[tuple[float, float, float]]) -> Mission:
    """``mission`` with a circular obstacle for each ``(x, y, distance)`` of ``keep_clear``: radius
    ``distance - safety_distance_m`` (the certificate keeps the safety distance off an obstacle's
    edge, so the centre stays ``distance`` away; at least :data:`KEEP_CLEAR_MIN_RADIUS_M`)."""
    rows = [tuple(float(c) for c in row) for row in keep_clear]
    if not rows:
        return mission
    for x, y, d in rows:
        if not all(math.isfinite(c) for c in (x, y, d)) or d <= 0:
            raise ValueError(f"keep_clear rows are (x, y, distance > 0) in metres, got {(x, y, d)}")
    safety = float(mission.safety_distance_m)
    extra = [CircleObstacle(kind="circle", center_m=(x, y), radius_m=max(d - safety, KEEP_CLEAR_MIN_RADIUS_M))
             for x, y, d in rows]
    return mission.model_copy(update={"obstacles": [*mission.obstacles, *extra]})


def plan_transit(
    mission: Mission,
    position_m: np.ndarray,
    start_state: tuple[np.ndarray, np.ndarray, np.ndarray],
    *,
    velocity_m_s: np.ndarray | None = None,
    speed_m_s: float | None = None,
    accel_m_s2: float = 2.0,
    keep_clear: Sequence[tuple[float, float, float]] = (),
) -> Transit:
    """A certified transit from ``position_m`` (x, y; moving at ``velocity_m_s`` if airborne) to the plan's
    start ``start_state`` = (position, velocity, acceleration at t = 0), ending C2 on it.

    ``keep_clear`` rows ``(x, y, distance)`` are points the transit keeps at least ``distance`` from
    at every instant (a team's members hovering there, :func:`keep_clear_mission`): routed round and
    certified like circular obstacles.

    ``speed_m_s`` caps the transit's speed (default: ``TRANSIT_SPEED_SHARE`` of the mission's
    ``v_max_m_s``: the way to the start is not a search, and an airframe slower than the plan's
    limits still tracks it within the certificate's margin), ``accel_m_s2``
    its acceleration. Raises :class:`TransitError` naming the obstacle clearance when no
    certified transit exists.
    """
    if not (accel_m_s2 > 0 and math.isfinite(accel_m_s2)):
        raise ValueError(f"accel_m_s2 must be > 0, got {accel_m_s2}")
    speed = float(TRANSIT_SPEED_SHARE * mission.limits.v_max_m_s if speed_m_s is None else speed_m_s)
    if not (speed > 0 and math.isfinite(speed)):
        raise ValueError(f"speed_m_s must be > 0, got {speed_m_s}")
    mission = keep_clear_mission(mission, keep_clear)
    p = np.asarray(position_m, dtype=float)[:2]
    v = np.zeros(2) if velocity_m_s is None else np.asarray(velocity_m_s, dtype=float)[:2]
    ps, vs, acs = (np.asarray(x, dtype=float)[:2] for x in start_state)
    zero = np.zeros(2)
    circles, polygons = mission.circles(), mission.polygons()

    def certify_one(c: np.ndarray, t: float) -> Bounds:
        return certify_pieces([(c, t)], hull_degree=2 * DEGREE - 2, circles=circles, polygons=polygons,
                              area=None)[0]

    pieces: list[tuple[np.ndarray, float]] = []
    here = p
    if float(np.linalg.norm(v)) > 0.05:  # brake straight on to rest
        tb = 2.0 * float(np.linalg.norm(v)) / accel_m_s2
        c, tb = _fit_time(lambda t: _segment(p, v, zero, p + 0.5 * v * t, zero, zero, t), tb, max(speed, float(np.linalg.norm(v))),
                          accel_m_s2 * 1.5, certify_one)
        pieces.append((c, tb))
        here = c[-1]
    vs_norm = float(np.linalg.norm(vs))
    # the lead-in: a straight approach of duration t_in behind the start, at rest at its beginning
    t_in = max(3.0 * vs_norm / accel_m_s2, 1e-3)
    free, _ = _free(mission)
    for _ in range(8):  # shorter where the start is near the area's edge or an obstacle
        if free.covers(LineString([ps - 0.5 * vs * t_in, ps])):
            break
        t_in *= 0.7
    lead = ps - 0.5 * vs * t_in if vs_norm > 0.05 else ps
    corners = _route(mission, here, lead, "the vehicle's position" if here is p else "where the vehicle's braking ends")
    for q0, q1 in zip(corners[:-1], corners[1:], strict=True):  # a loop over the legs
        if float(np.linalg.norm(q1 - q0)) >= 1e-6:
            pieces += _leg_pieces(q0, q1, speed, accel_m_s2, certify_one)
    if vs_norm > 0.05 or float(np.linalg.norm(acs)) > 1e-9:
        pieces.append(_fit_time(lambda t: _segment(lead, zero, zero, ps, vs, acs, t), t_in,
                                max(speed, vs_norm), max(accel_m_s2, float(np.linalg.norm(acs))) * 3.0,
                                certify_one))
    if not pieces:  # already there, at rest
        pieces.append((np.repeat(ps[None], DEGREE + 1, axis=0), 1.0))
    worst, _ = certify_pieces(pieces, hull_degree=2 * DEGREE - 2, circles=circles, polygons=polygons, area=None)
    clearance = worst.clearance_min_m
    safety = float(mission.safety_distance_m)
    # a vehicle inside the safety distance may only leave: never closer than where it (or its braking) is
    own = min(_clearance(mission, Point(p)), _clearance(mission, Point(here)))
    floor = safety if own >= safety else own - WAY_OUT_TOL_M
    if clearance is not None and clearance < floor:
        below = f"safety_distance_m {safety:g}" if floor == safety else f"the vehicle's own clearance {own:.2f} m"
        raise TransitError(f"no certified transit: its certified obstacle clearance {clearance:.2f} m is below "
                           f"{below}")
    turn_max = math.radians(float(mission.limits.turn_rate_max_deg_s))
    if worst.turn_rate_max_rad_s is not None and worst.turn_rate_max_rad_s > turn_max + 1e-9:
        raise TransitError(f"no certified transit: its turn rate {math.degrees(worst.turn_rate_max_rad_s):.1f} deg/s "
                           f"exceeds turn_rate_max_deg_s {mission.limits.turn_rate_max_deg_s:g}")
    return Transit(CompositeTrajectory.from_pieces(pieces), worst, corners, safety)
