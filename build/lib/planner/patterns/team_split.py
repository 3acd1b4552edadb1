"""Splitting the likely area between a team's vehicles, and the split-area lawnmowers a crew would fly.

A team's vehicles get strips of one box (the likeliest part of the prior), cut across one axis, each
strip's width in proportion to the vehicle's search capacity ``v_max * W`` (speed times the camera's
sweep width, :func:`planner.patterns.layouts.sweep_width_m`), and the strips given to the vehicles
in the order of their starts along that axis (so no two vehicles cross to reach their strips). The
cut lines extend over the whole area: every cell belongs to one vehicle's strip
(:func:`strip_masks`), which the team planner uses as each vehicle's first prior.

:func:`split_lawnmowers` is the team's reference survey: every vehicle flies a lawnmower over its strip
of the likeliest box (idealised turns, at its v_max, as :func:`planner.patterns.lawnmower.likely_box_lawnmower`
for one vehicle), the best team J over the box's mass fraction, the cut axis, the lane direction and
the spacing.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import LineString, Point, Polygon
from shapely.ops import split as split_polygon

from planner.formats.mission import Mission, PolygonObstacle
from planner.formats.pattern_spec import ParallelTrack, PatternBox
from planner.patterns import iamsar
from planner.patterns.lawnmower import LIKELY_FRACTIONS, sample_polyline
from planner.patterns.layouts import likely_box, sweep_width_m
from planner.program.context import Context, build_context
from planner.program.objective import DetectionObjective
from planner.program.team_objective import pose_exposure, team_miss

Box = tuple[float, float, float, float]

SPACING_FACTORS = (0.75, 1.0, 1.5, 2.0)  # lane spacings, in camera half widths (as the one-vehicle lawnmower)
SPREAD_TIE_M = 1.0  # starts whose spreads along x and y differ by less than this have no preferred cut axis


@dataclass(frozen=True)
class Split:
    """Strips of ``box`` cut across ``axis`` (0: cut lines at x values, 1: at y values); strip k is vehicle ``order[k]``'s."""

    box: Box
    axis: int
    cuts: tuple[float, ...]  # (V + 1,) cut coordinates along the axis, the box's edges first and last
    order: tuple[int, ...]

    def strip_of(self, vehicle: int) -> Box:
        """The strip ``(x0, x1, y0, y1)`` of ``vehicle`` inside the box."""
        k = self.order.index(vehicle)
        x0, x1, y0, y1 = self.box
        lo, hi = self.cuts[k], self.cuts[k + 1]
        return (lo, hi, y0, y1) if self.axis == 0 else (x0, x1, lo, hi)


def capacities(members: Sequence[Mission], contexts: Sequence[Context]) -> np.ndarray:
    """Search capacity ``v_max * W`` (m^2/s) of every vehicle ``(V,)``: speed times the camera's sweep width."""
    return np.array([m.limits.v_max_m_s * sweep_width_m(c.sensor, m.limits.v_max_m_s)
                     for m, c in zip(members, contexts, strict=True)])


def split(box: Box, axis: int, shares: np.ndarray, starts: np.ndarray, order: Sequence[int] | None = None) -> Split:
    """Strips of ``box`` across ``axis`` with widths in proportion to ``shares`` ``(V,)``, in the order of ``starts``
    ``(V, 2)`` along the axis (or in ``order``, the vehicle of every strip)."""
    w = np.asarray(shares, dtype=float)
    if order is None:
        order = tuple(int(v) for v in np.argsort(starts[:, axis], kind="stable"))
    order = tuple(int(v) for v in order)
    lo, hi = (box[0], box[1]) if axis == 0 else (box[2], box[3])
    widths = w[list(order)] / w.sum() * (hi - lo)
    cuts = lo + np.concatenate([[0.0], np.cumsum(widths)])
    cuts[-1] = hi
    return Split(box, axis, tuple(float(c) for c in cuts), order)


def start_axis(starts: np.ndarray) -> int | None:
    """The axis along which the starts ``(V, 2)`` spread most (strips in that order need no crossing), or None
    when they spread about equally (within ``SPREAD_TIE_M``)."""
    spread = np.ptp(np.asarray(starts, dtype=float), axis=0)
    if abs(float(spread[0] - spread[1])) <= SPREAD_TIE_M:
        return None
    return int(np.argmax(spread))


def strip_masks(ctx: Context, sp: Split) -> np.ndarray:
    """Bool ``(V, N)``: which grid nodes lie in each vehicle's strip, the cut lines extended over the whole area."""
    coord = ctx.grid.cells_xy[:, sp.axis]
    inner = np.asarray(sp.cuts[1:-1])
    strip = np.searchsorted(inner, coord, side="right")  # (N,) strip index 0 .. V - 1
    owner = np.asarray(sp.order)[strip]
    return owner[None, :] == np.arange(len(sp.order))[:, None]


@dataclass(frozen=True)
class SplitLayout:
    """One split-area lawnmower layout and its team J (idealised turns): the split, lane direction and spacing."""

    objective: float
    mass_fraction: float
    split: Split
    track_deg: float
    spacing_factor: float


@dataclass(frozen=True)
class SplitLawnmower:
    """The team's split-area lawnmowers: J, the split, and every vehicle's polyline ``(k, 2)`` (start first).

    ``ranked`` is every layout tried, best J first (the first is this one).
    """

    objective: float
    mass_fraction: float
    split: Split
    track_deg: float
    spacing_factor: float
    paths_m: tuple[np.ndarray, ...]
    ranked: tuple[SplitLayout, ...] = ()


def _half_width(m: Mission) -> float:
    s = m.sensor
    return s.range_max_m * (math.sin(math.radians(min(s.fov_deg, 180.0)) / 2) if s.fov_deg < 180 else 1.0)


def node_objectives(contexts: Sequence[Context]) -> list[DetectionObjective]:
    """Every vehicle's J on every grid node ``(N,)`` (its own camera, the prior as weights), for exposures per node."""
    out = []
    for ctx in contexts:
        m = ctx.mission
        out.append(DetectionObjective(
            degree=1, time_samples=m.planner.time_samples, sensor=ctx.sensor, obstacles=ctx.obstacles,
            cells_xy=ctx.grid.cells_xy, weights=ctx.target_prior().ravel(), start_psi_rad=m.start_psi_rad,
            grid=ctx.grid))
    return out


def split_lawnmowers(mission: Mission, *, fractions: tuple[float, ...] = LIKELY_FRACTIONS,
                     axes: tuple[int, ...] = (0, 1)) -> SplitLawnmower:
    """Best team J of split-area lawnmowers over the likeliest box (module docstring), on the mission's grid and samples.

    ``axes`` are the cut axes tried (0: strips side by side along x, 1: along y).
    """
    members = mission.members()
    contexts = [build_context(m) for m in members]
    objs = node_objectives(contexts)
    shares = capacities(members, contexts)
    starts = np.array([c.start for c in contexts])
    tf = mission.nominal_duration_s
    times = np.linspace(0.0, tf, mission.planner.time_samples)
    best: SplitLawnmower | None = None
    ranked: list[SplitLayout] = []
    for fraction in fractions:
        box = likely_box(contexts[0], fraction)
        for axis in axes:
            sp = split(box, axis, shares, starts)
            for track in (0.0, 90.0):
                for factor in SPACING_FACTORS:
                    paths, exposures = [], []
                    for v, (m, obj) in enumerate(zip(members, objs, strict=True)):
                        region = iamsar.box_region(*sp.strip_of(v))
                        tracks = iamsar.parallel_track(region, spacing_m=factor * _half_width(m), track_deg=track,
                                                       start=contexts[v].start)
                        path = np.concatenate([contexts[v].start[None], tracks.reshape(-1, 2)])
                        poses, psi = sample_polyline(path, m.limits.v_max_m_s, times)
                        paths.append(path)
                        exposures.append(pose_exposure(obj, poses, psi, tf))
                    value = team_miss(objs[0].weights, exposures)
                    ranked.append(SplitLayout(value, fraction, sp, track, factor))
                    if best is None or value < best.objective:
                        best = SplitLawnmower(value, fraction, sp, track, factor, tuple(paths))
    if best is None:
        raise ValueError("fractions must name at least one mass fraction")
    ranked.sort(key=lambda lay: lay.objective)
    return SplitLawnmower(best.objective, best.mass_fraction, best.split, best.track_deg, best.spacing_factor,
                          best.paths_m, tuple(ranked))


def strip_patterns(mission: Mission, layout: SplitLayout) -> list[ParallelTrack]:
    """Every vehicle's ``planner.pattern`` block flying ``layout``: parallel tracks over its strip of the box,
    the layout's lane direction and spacing (in the vehicle's camera half widths), to compile and certify as a
    flyable plan (real turns and the transit from its start, unlike the idealised reference)."""
    out = []
    for v, m in enumerate(mission.members()):
        x0, x1, y0, y1 = layout.split.strip_of(v)
        out.append(ParallelTrack(kind="parallel_track", spacing_m=layout.spacing_factor * _half_width(m),
                                 track_deg=layout.track_deg,
                                 box_m=PatternBox(x_min_m=x0, x_max_m=x1, y_min_m=y0, y_max_m=y1)))
    return out


BISECTOR_LEG = 0.3  # of two neighbouring starts' distance: their boundary's first leg, along their bisector
FENCE_MIN_M = 0.05  # a fence's least width (m): the regions' boundary lines grown by at least this


@dataclass(frozen=True)
class Regions:
    """A partition of the area into one region per vehicle (its start and its strip of the box inside).

    The boundary between two regions runs from between their starts to the box's cut line and along it
    (:func:`team_regions`); ``split`` is the split whose strips the regions hold (its ``order`` may differ
    from the starts' order along the axis, when that order would make two boundaries cross).
    """

    split: Split
    polygons: tuple[Polygon, ...]  # (V,) vehicle v's region

    def fences(self, vehicle: int, grow_m: float) -> list[PolygonObstacle]:
        """The other vehicles' regions grown by ``grow_m``, as no-fly zones of ``vehicle``: a vehicle kept out of
        them by ``d`` stays ``grow_m + d`` from every other region."""
        others = [p for u, p in enumerate(self.polygons) if u != vehicle]
        grown = [p.buffer(max(grow_m, FENCE_MIN_M), join_style="mitre").simplify(FENCE_MIN_M / 10) for p in others]
        out: list[PolygonObstacle] = []
        for g in grown:
            for part in getattr(g, "geoms", [g]):
                ring = np.asarray(part.exterior.coords)[:-1]
                out.append(PolygonObstacle(kind="polygon", vertices_m=[(float(x), float(y)) for x, y in ring]))
        return out

    def masks(self, cells_xy: np.ndarray) -> np.ndarray:
        """Bool ``(V, N)``: the grid nodes in every vehicle's region (a node on a boundary in the first)."""
        owner = np.full(len(cells_xy), -1)
        x, y = np.asarray(cells_xy, dtype=float).T
        for v, poly in enumerate(self.polygons):  # a loop over the vehicles' regions
            inside = shapely.intersects_xy(poly, x, y)  # covers: the boundary counts
            owner[(owner < 0) & inside] = v
        return owner[None, :] == np.arange(len(self.polygons))[:, None]


def _boundaries(area: Box, sp: Split, starts: np.ndarray) -> list[LineString]:
    """Boundary k (between strips k - 1 and k): from past the area's edge, through the middle of the two
    vehicles' starts (along their perpendicular bisector for ``BISECTOR_LEG`` of their distance), to the cut line's end on the box's side facing the starts, then along the cut line
    past the area's far edge."""
    x0, x1, y0, y1 = area
    big = 4.0 * math.hypot(x1 - x0, y1 - y0)
    bx0, bx1, by0, by1 = sp.box
    centre = starts.mean(axis=0)
    lines = []
    for k in range(1, len(sp.order)):
        c = sp.cuts[k]
        if sp.axis == 0:  # cut line x = c, along y
            near_y = by0 if centre[1] <= 0.5 * (by0 + by1) else by1
            corner, far = np.array([c, near_y]), np.array([c, near_y + (big if near_y == by0 else -big)])
        else:  # cut line y = c, along x
            near_x = bx0 if centre[0] <= 0.5 * (bx0 + bx1) else bx1
            corner, far = np.array([near_x, c]), np.array([near_x + (big if near_x == bx0 else -big), c])
        a, b = starts[sp.order[k - 1]], starts[sp.order[k]]
        mid = 0.5 * (a + b)
        gap = float(np.hypot(*(b - a)))
        if gap <= 1e-9:
            normal = (corner - mid) / max(float(np.hypot(*(corner - mid))), 1e-9)
        else:  # along the starts' perpendicular bisector first, towards the box: every point of it is gap / 2 from both
            normal = np.array([-(b - a)[1], (b - a)[0]]) / gap
            normal = normal if float(normal @ (corner - mid)) >= 0.0 else -normal
        leg = mid + BISECTOR_LEG * gap * normal
        back = mid - normal * big
        lines.append(LineString([tuple(back), tuple(mid), tuple(leg), tuple(corner), tuple(far)]))
    return lines


def team_regions(mission: Mission, sp: Split, *, clearance_m: float) -> Regions | None:
    """Regions of the area, one per vehicle, that hold its start ``clearance_m`` or more inside and its strip of
    ``sp``'s box (module docstring), or None when no order of the strips gives such regions.

    Orders of the vehicles over the strips are tried shortest total start-to-strip distance first.
    """
    members = mission.members()
    contexts = [build_context(m) for m in members]
    starts = np.array([c.start for c in contexts], dtype=float)
    x0, x1, y0, y1 = contexts[0].area
    area = Polygon([(x0, y0), (x1, y0), (x1, y1), (x0, y1)])
    shares = capacities(members, contexts)
    count = len(members)
    if count < 2:
        return None

    def cost(order: tuple[int, ...]) -> float:
        trial = split(sp.box, sp.axis, shares, starts, order)
        return sum(float(np.hypot(*(np.array(_centre(trial.strip_of(v))) - starts[v]))) for v in range(count))

    orders = sorted(itertools.permutations(range(count)), key=cost)
    for order in orders:
        trial = split(sp.box, sp.axis, shares, starts, order)
        pieces: list[Polygon] = [area]
        for line in _boundaries((x0, x1, y0, y1), trial, starts):  # a loop over the V - 1 boundaries
            pieces = [q for p in pieces for q in split_polygon(p, line).geoms if isinstance(q, Polygon)]
        if len(pieces) != count:
            continue
        owner: list[Polygon | None] = [None] * count
        ok = True
        for v in range(count):
            here = Point(*starts[v])
            holding = [p for p in pieces if p.covers(here)]
            strip = Point(*_centre(trial.strip_of(v)))
            if len(holding) != 1 or not holding[0].covers(strip):
                ok = False
                break
            # the start's clearance from the other regions (the area's edge is no boundary between vehicles)
            if min(p.distance(here) for p in pieces if p is not holding[0]) < clearance_m:
                ok = False
                break
            owner[v] = holding[0]
        if ok and len({id(p) for p in owner}) == count:
            return Regions(trial, tuple(p for p in owner if p is not None))
    return None


def _centre(box: Box) -> tuple[float, float]:
    return (0.5 * (box[0] + box[1]), 0.5 * (box[2] + box[3]))
