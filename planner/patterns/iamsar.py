"""The IAMSAR search patterns as polylines (metres): parallel track, creeping line, expanding square, sector.

Each function returns the pattern's way points ``(k, 2)`` in flight order; the
corners are rounded later (:func:`planner.patterns.paths.fillet`). A region is
a shapely polygon in the mission frame, so a box (any orientation) and a
polygon search area are the same case. Directions are compass degrees
(clockwise from north) as in the mission file.

- Parallel track: tracks ``spacing_m`` apart along ``track_deg`` across the
  region, flown boustrophedon (alternate directions), the first track the one
  nearest the start.
- Creeping line: the same tracks across the region's *short* side, the search
  advancing ("creeping") along ``creep_deg`` (IAMSAR: from the likeliest end).
- Expanding square: from the datum, legs of ``s, s, 2s, 2s, 3s, ...`` with
  90 degree right turns, the first on ``first_leg_deg``.
- Sector: three equilateral triangles of side ``radius_m`` through the datum
  (120 degree right turns), each rotated 30 degrees right of the last.
"""

from __future__ import annotations

import math

import numpy as np
from shapely import affinity, intersects_xy
from shapely.geometry import LineString, MultiPolygon, Polygon, box
from shapely.geometry.base import BaseGeometry

EDGE_MARGIN_M = 1.0  # track ends stay this far inside the region, so rounded turns do too
INTERLEAVE_MAX = 4  # interleaved blocks may pad the tracks to at most this many times the count asked for
SECTOR_TRIANGLES = 3
SECTOR_ROTATION_DEG = 30.0


def unit_of_compass(deg: float) -> np.ndarray:
    """The unit vector ``(2,)`` (x east, y north) of a compass direction in degrees."""
    a = math.radians(deg)
    return np.array([math.sin(a), math.cos(a)])


Region = Polygon | MultiPolygon  # a search region: a polygon, or pieces of one (a box across a notch)


def box_region(x_min: float, x_max: float, y_min: float, y_max: float) -> Polygon:
    return box(x_min, y_min, x_max, y_max)


def long_axis_deg(region: Region) -> float:
    """Compass direction of the long side of the region's minimum rotated rectangle (in [0, 180))."""
    mrr = region.minimum_rotated_rectangle
    if not isinstance(mrr, Polygon):  # a point or a line for a region without area
        raise ValueError(f"the region has no area (its minimum rotated rectangle is a {mrr.geom_type})")
    rect = np.asarray(mrr.exterior.coords)[:4]
    e0, e1 = rect[1] - rect[0], rect[2] - rect[1]
    e = e0 if np.hypot(*e0) >= np.hypot(*e1) else e1
    return math.degrees(math.atan2(e[0], e[1])) % 180.0


def parallel_track(region: Region, *, spacing_m: float, track_deg: float, start: np.ndarray,
                   creep_deg: float | None = None, end_inset_m: float = 0.0, min_gap_m: float = 0.0,
                   keep_out: Polygon | MultiPolygon | None = None, room: Region | None = None) -> np.ndarray:
    """Boustrophedon tracks over ``region``, in flight order: ``(k, 2, 2)`` (track, its start and end).

    Tracks run along ``track_deg``, at most ``spacing_m`` apart, the outer ones
    half a spacing inside the region's edge; their ends stay ``end_inset_m``
    (at least ``EDGE_MARGIN_M``) inside it, room for the turns. Tracks
    closer than ``min_gap_m`` (twice the turn radius) are flown interleaved
    (:func:`_interleave`: in phases or blocks), so that every turn is a plain U-turn. Without
    ``creep_deg`` the tracks are flown from the end of the region nearest
    ``start``; with it, in that direction. Where a track crosses the region
    more than once (a concave polygon, or ``keep_out``: obstacles grown by
    their safety distance) every piece is flown, in order; the way between
    two pieces is left to the caller (a Dubins way around the obstacle).
    With ``room`` (where the flight may go: the area less its margin), a
    track's ends are drawn back until a turn's circle (radius ``min_gap_m /
    2``) towards either neighbouring track fits in it, which matters where
    the area's edge slants across the tracks.
    """
    if not spacing_m > 0:
        raise ValueError(f"spacing_m must be > 0, got {spacing_m}")
    # rotate the region so the tracks run along +x' (track_deg -> east)
    rot = 90.0 - track_deg  # compass -> math angle of the track direction
    origin = region.centroid
    local = affinity.rotate(region, -rot, origin=origin)
    inset = max(EDGE_MARGIN_M, end_inset_m)
    x0, y0, x1, y1 = local.bounds
    width = y1 - y0
    count = max(1, math.ceil(width / spacing_m - 1e-9))  # tracks at most spacing_m apart, half a gap from the edges
    sequence: list[int] | None = None
    if count > 1 and width / count < min_gap_m:
        sequence = _interleave(width, count, min_gap_m, x1 - x0 - 2 * inset)
        count = count if sequence is None else len(sequence)
    offsets = y0 + (np.arange(count) + 0.5) * (width / count)
    free = local if keep_out is None else local.difference(affinity.rotate(keep_out, -rot, origin=origin))
    # where a turn's circle may be centred: `room` less a turn radius (None: anywhere)
    centres = None if room is None or min_gap_m <= 0 else affinity.rotate(room, -rot, origin=origin).buffer(
        -0.5 * min_gap_m, join_style="mitre")
    lanes: list[list[tuple[tuple[float, float], tuple[float, float]]]] = []
    for k, yo in enumerate(offsets):  # a loop over tracks
        spans = [(lo + inset, hi - inset) for lo, hi in _spans(free.intersection(LineString([(x0 - 1.0, yo), (x1 + 1.0, yo)])))]
        if centres is not None:  # pull the ends back until the turns towards either neighbour fit in the room
            for side in [s for s, n in ((-1, k > 0), (1, k < count - 1)) if n]:
                yc = yo + side * 0.5 * min_gap_m
                spans = _overlap(spans, _spans(centres.intersection(LineString([(x0 - 1.0, yc), (x1 + 1.0, yc)]))))
        lanes.append([((lo, yo), (hi, yo)) for lo, hi in spans if hi - lo > 1e-6])
    if not any(lanes):
        raise ValueError(f"no track {spacing_m} m apart fits in the region")
    c, s = math.cos(math.radians(rot)), math.sin(math.radians(rot))
    ox, oy = origin.x, origin.y

    def to_world(p: tuple[float, float]) -> np.ndarray:
        x, y = p[0] - ox, p[1] - oy
        return np.array([ox + c * x - s * y, oy + s * x + c * y])

    world = [[(to_world(a), to_world(b)) for a, b in lane] for lane in lanes]
    orders = []
    for reverse_lanes in (False, True):
        seq = world[::-1] if reverse_lanes else world
        if sequence is not None and len(seq) == count:
            seq = [seq[i] for i in sequence]
        seq = [lane for lane in seq if lane]
        for flip_first in (False, True):
            tracks = []
            flip = flip_first
            for world_lane in seq:
                tracks += [[b, a] for a, b in world_lane[::-1]] if flip else [[a, b] for a, b in world_lane]
                flip = not flip
            orders.append(np.array(tracks))
    if creep_deg is not None:
        u = unit_of_compass(creep_deg)
        orders = [o for o in orders if float((o[-1, 0] - o[0, 0]) @ u) >= -1e-6] or orders
    return min(orders, key=lambda o: float(np.hypot(*(o[0, 0] - start))))


def _spans(cut: BaseGeometry) -> list[tuple[float, float]]:
    """The x extents ``(lo, hi)`` of the pieces of a horizontal line's intersection ``cut``, west to east."""
    pieces = [g for g in getattr(cut, "geoms", [cut]) if isinstance(g, LineString) and g.length > 1e-6]
    return sorted((min(c[0] for c in g.coords), max(c[0] for c in g.coords)) for g in pieces)


def _overlap(a: list[tuple[float, float]], b: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """The pieces common to two sets of disjoint intervals."""
    return [(max(lo, c), min(hi, d)) for lo, hi in a for c, d in b if min(hi, d) - max(lo, c) > 1e-6]


def _interleave(width: float, count: int, min_gap_m: float, track_m: float) -> list[int] | None:
    """The flight order of tracks closer than ``min_gap_m``: the cheaper of :func:`phased` (the ``count`` tracks
    asked for, the vehicle crossing the region ``m - 1`` times more) and :func:`interleaved` (blocks of ``2 jump``
    tracks, their count padded to a multiple of it, each extra track ``track_m`` long); every two consecutive
    tracks at least ``min_gap_m`` apart either way. None when neither fits (a region under two gaps wide): the
    tracks are then flown in plain order, each turn a wider loop.

    Padding can cost a lot: ten tracks 20 m apart over a 200 m strip with 35 m turns fly as twelve in blocks
    (two more tracks, each the strip's length), but as ten in two phases (one crossing back over the strip).
    """
    gap = width / count
    m = math.ceil(min_gap_m / gap - 1e-9)
    blocks = _interleave_count(width, count, min_gap_m)
    if count >= 3 * m and (blocks is None or (m - 1) * width < (blocks[0] - count) * max(track_m, 0.0)):
        return phased(count, m)
    return None if blocks is None else interleaved(*blocks)


def phased(count: int, m: int) -> list[int]:
    """Track order in ``m`` phases across the region: ``0, m, 2 m, ..``, then ``1, m + 1, ..``, and so on.

    Consecutive tracks are ``m`` gaps apart within a phase, and at least ``m`` between phases (from a
    phase's last track, within ``m`` of the far edge, back to the next phase's first, within ``m`` of the
    near edge) when there are at least ``3 m`` tracks.
    """
    return [k for r in range(m) for k in range(r, count, m)]


def _interleave_count(width: float, count: int, min_gap_m: float) -> tuple[int, int] | None:
    """``(tracks, jump)``: a multiple of ``2 jump`` tracks across ``width``, ``(jump - 1)`` gaps at least ``min_gap_m``;
    None when no count up to ``INTERLEAVE_MAX`` times ``count`` fits (a block of ``2 jump`` tracks spans at most the
    width, and its ``jump - 1`` gaps then less than half of it: a region under twice ``min_gap_m`` has none)."""
    n = count
    while n <= INTERLEAVE_MAX * count:  # a loop over candidate counts: at most a few
        gap = width / n
        jump = math.ceil(min_gap_m / gap - 1e-9) + 1
        padded = 2 * jump * math.ceil(n / (2 * jump))
        if (jump - 1) * width / padded >= min_gap_m - 1e-9:
            return padded, jump
        n = padded + 1
    return None


def interleaved(count: int, jump: int) -> list[int]:
    """Track order in blocks of ``2 jump``: the first block ``0, j, 1, j + 1, ..``, the others from their upper half.

    Consecutive tracks are then ``jump - 1``, ``jump`` or more gaps apart (a
    block that starts at its upper half follows one that ended low or high,
    ``k + 1`` or ``2 k + 1`` gaps away), so no turn is tighter than the gap.
    """
    order: list[int] = []
    for base in range(0, count, 2 * jump):
        lower = list(range(base, base + jump))
        upper = list(range(base + jump, base + 2 * jump))
        pairs = zip(lower, upper, strict=True) if base == 0 else zip(upper, lower, strict=True)
        for a, b in pairs:
            order += [a, b]
    return order


def creeping_line(region: Region, *, spacing_m: float, creep_deg: float | None, start: np.ndarray,
                  end_inset_m: float = 0.0, min_gap_m: float = 0.0, keep_out: Polygon | MultiPolygon | None = None,
                  room: Region | None = None) -> np.ndarray:
    """Tracks ``(k, 2, 2)`` across the region's short side, creeping along its long axis (``creep_deg`` or from the start's end)."""
    axis = long_axis_deg(region) if creep_deg is None else creep_deg
    return parallel_track(region, spacing_m=spacing_m, track_deg=axis + 90.0, start=start, creep_deg=creep_deg,
                          end_inset_m=end_inset_m, min_gap_m=min_gap_m, keep_out=keep_out, room=room)


def expanding_square(datum: np.ndarray, *, spacing_m: float, first_leg_deg: float, reach_m: float) -> np.ndarray:
    """Way points of the expanding square from ``datum``, until the legs have ``reach_m`` of path."""
    if not spacing_m > 0:
        raise ValueError(f"spacing_m must be > 0, got {spacing_m}")
    pts = [np.asarray(datum, dtype=float)]
    heading, total, k = first_leg_deg, 0.0, 0
    while total < reach_m:
        leg = spacing_m * (k // 2 + 1)
        pts.append(pts[-1] + leg * unit_of_compass(heading))
        total += leg
        heading += 90.0  # right turns
        k += 1
    return np.array(pts)


def sector(datum: np.ndarray, *, radius_m: float, first_leg_deg: float) -> np.ndarray:
    """Way points of the sector search: triangles of side ``radius_m`` through ``datum``, ending there."""
    if not radius_m > 0:
        raise ValueError(f"radius_m must be > 0, got {radius_m}")
    d = np.asarray(datum, dtype=float)
    pts = [d]
    for tri in range(SECTOR_TRIANGLES):
        h = first_leg_deg + tri * SECTOR_ROTATION_DEG
        a = d + radius_m * unit_of_compass(h)
        b = a + radius_m * unit_of_compass(h + 120.0)
        pts += [a, b, d]
    return np.array(pts)


def inside(region: Region, points: np.ndarray, *, margin_m: float = 0.0) -> bool:
    """True when every point ``(m, 2)`` lies in ``region`` at least ``margin_m`` from its edge."""
    shrunk = region.buffer(-margin_m, join_style="mitre") if margin_m > 0 else region
    if shrunk.is_empty:
        return False
    return bool(intersects_xy(shrunk, points[:, 0], points[:, 1]).all())  # on the edge counts as inside
