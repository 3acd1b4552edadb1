"""Certificates: bounds valid for every t in [0, t_f], from control-point hulls.

Each bound comes from a branch and bound over de Casteljau halvings of a scalar
BP: on every piece the hull of its control points bounds the piece (convex
hull property), the end control points are exact values, and pieces whose hull
cannot beat the best exact value found by more than ``tol`` are closed. The
returned bound is therefore rigorous (up to floating point) and within ``tol``
of the true extremum when the depth limit is not hit.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from planner.curves import bernstein
from planner.curves.bernstein import dynamics_tensors


def split_halves(pieces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Halve every piece ``(p, d + 1)`` at s = 1/2: left and right ``(p, d + 1)`` (eq. 2.16).

    One product per half with :func:`bernstein.halving_matrices` instead of a
    loop over the degree.
    """
    left, right = bernstein.halving_matrices(pieces.shape[1] - 1)
    return pieces @ left, pieces @ right


def upper_bound(
    polys: tuple[np.ndarray, ...],
    piece_bound: Callable[..., np.ndarray],
    exact_value: Callable[..., np.ndarray],
    *,
    tol: float,
    max_depth: int = 14,
) -> float:
    """Rigorous upper bound of ``max_s F(s)`` for F given by scalar BPs ``polys`` (each ``(d + 1,)``).

    ``piece_bound(*pieces)`` maps pieces ``(p, d + 1)`` of every BP to an upper
    bound of F on each piece ``(p,)``; ``exact_value(*end_points)`` maps
    values ``(p,)`` of every BP at a point to F there.
    """
    pieces = tuple(np.asarray(p, dtype=float)[None, :] for p in polys)
    best = float(np.max(np.concatenate([exact_value(*(p[:, 0] for p in pieces)), exact_value(*(p[:, -1] for p in pieces))])))
    closed = -np.inf
    for _ in range(max_depth):
        ub = piece_bound(*pieces)
        ends = np.concatenate([exact_value(*(p[:, 0] for p in pieces)), exact_value(*(p[:, -1] for p in pieces))])
        best = max(best, float(np.max(ends)))
        done = ub <= best + tol
        if done.any():
            closed = max(closed, float(ub[done].max()))
        keep = ~done
        if not keep.any():
            return max(best, closed)
        halves = [split_halves(p[keep]) for p in pieces]
        pieces = tuple(np.concatenate(h, axis=0) for h in halves)
    return max(best, closed, float(np.max(piece_bound(*pieces))))


def _max_hull(c: np.ndarray) -> np.ndarray:
    return c.max(axis=1)


def _identity(v: np.ndarray) -> np.ndarray:
    return v


def bp_max(cpts: np.ndarray, *, tol: float) -> float:
    """Upper bound of the maximum of a scalar BP ``(d + 1,)`` over [0, 1]."""
    return upper_bound((cpts,), _max_hull, _identity, tol=tol)


def bp_min(cpts: np.ndarray, *, tol: float) -> float:
    """Lower bound of the minimum of a scalar BP ``(d + 1,)`` over [0, 1]."""
    return -bp_max(-np.asarray(cpts, dtype=float), tol=tol)


def ratio_abs_max(num: np.ndarray, den: np.ndarray, *, tol: float) -> float:
    """Upper bound of ``max |num / den|`` for BPs of equal degree, ``den > 0`` (rational hull).

    On a piece whose ``den`` control points are all positive, ``num/den`` is a
    rational BP with positive weights, bounded by ``max |num_k / den_k|``; pieces
    with a non-positive weight get no bound (inf) and are split. Returns inf if
    the bound cannot be established.
    """

    # A control point with num_k == den_k == 0 adds nothing: |num(t)| <= w den(t)
    # still follows from w den_k - |num_k| >= 0 at every k (the weight-free form of docs/maths.md#flat-outputs-speed-and-turn-rate).
    eps = 1e-12 * max(float(np.abs(den).max()), 1e-300)

    def piece(n: np.ndarray, d: np.ndarray) -> np.ndarray:
        null = (np.abs(d) <= eps) & (np.abs(n) <= eps)
        ok = ((d > 0) | null).all(axis=1)
        safe = np.where(d > 0, d, 1.0)
        ratio = np.where(null, 0.0, np.abs(n) / safe)
        return np.where(ok, ratio.max(axis=1), np.inf)

    def exact(n: np.ndarray, d: np.ndarray) -> np.ndarray:
        return np.where(d > eps, np.abs(n) / np.where(d > eps, d, 1.0), 0.0)

    return upper_bound((num, den), piece, exact, tol=tol)


def accel_max(cpts: np.ndarray, duration_s: float, *, tol: float = 1e-6) -> float:
    """Upper bound of the acceleration magnitude ``|C''(t)|`` over every t in [0, t_f], m/s^2.

    ``C''`` is a degree ``n - 2`` BP whose control points ``(n - 1, 2)`` are the second
    differences of ``cpts`` scaled by ``1 / t_f^2`` (eq. 2.9 twice). The norm is
    convex, so on every piece it is bounded by its largest control-point norm
    (convex hull); de Casteljau halving tightens that to within ``tol`` (relative)
    of the true maximum, as for the speed bound. 0 for a degree-1 curve.
    """
    pts = np.asarray(cpts, dtype=float)
    n_pts, _dim = pts.shape
    if n_pts < 3:
        return 0.0
    d2 = bernstein.derivative(bernstein.derivative(pts, duration_s=duration_s), duration_s=duration_s)
    norms = np.hypot(d2[:, 0], d2[:, 1])
    if norms.max() == 0.0:
        return 0.0
    if n_pts == 3:
        return float(norms[0])  # a parabola has one constant acceleration

    def piece(ax: np.ndarray, ay: np.ndarray) -> np.ndarray:
        return np.hypot(ax, ay).max(axis=1)

    return upper_bound((d2[:, 0], d2[:, 1]), piece, np.hypot, tol=tol * float(norms.max()))


AREA_ENOUGH_M = 1.0  # the in-area check refines the distance to an outside part only below this


@dataclass(frozen=True)
class Bounds:
    """Certified bounds of one trajectory over its whole duration."""

    speed_max_m_s: float
    speed_min_m_s: float
    turn_rate_max_rad_s: float | None
    clearance_min_m: float | None
    in_area: bool | None
    accel_max_m_s2: float = 0.0
    # to the parts outside a polygon area, exact to 1 mm below AREA_ENOUGH_M (None: a rectangle)
    area_clearance_min_m: float | None = None


def certify(
    cpts: np.ndarray,
    duration_s: float,
    *,
    hull_degree: int,
    circles: np.ndarray,
    polygons: tuple[np.ndarray, ...],
    area: tuple[float, float, float, float] | None,
    outside: tuple[np.ndarray, ...] = (),
    with_turn_rate: bool = True,
) -> Bounds:
    """Bounds of speed, turn rate, acceleration and obstacle clearance valid for every t in [0, t_f].

    ``area`` is the box ``(x_min, x_max, y_min, y_max)``; the curve is in it for every t when its
    control points are (convex hull). ``outside`` lists the convex parts of that box which are not
    the area (a polygon area's holes and the box minus its outer ring): the curve is in the
    polygon for every t when it is in the box and a certified distance to every part
    (:func:`polygon_clearance`) is positive.
    """
    n = cpts.shape[0] - 1
    q, s = dynamics_tensors(n, max(hull_degree, 2 * n - 2))
    # speed and turn rate do not depend on where the curve is: computed about its own centre, the
    # hodograph's cross product of a short straight leg far from the origin keeps its zero (in
    # absolute coordinates the products cancel to rounding noise, divided by a speed near rest)
    rel = cpts - cpts.mean(axis=0)
    px, py = rel[:, 0], rel[:, 1]
    v2 = (np.einsum("kab,a,b->k", q, px, px) + np.einsum("kab,a,b->k", q, py, py)) / duration_s**2
    v2_max = bp_max(v2, tol=1e-6 * max(float(v2.max()), 1.0))
    v2_min = bp_min(v2, tol=1e-6 * max(float(v2.max()), 1.0))
    turn = None
    if with_turn_rate and n >= 2:
        cross = np.einsum("kab,a,b->k", s, px, py) / duration_s**3
        turn = ratio_abs_max(cross, v2, tol=1e-5)
    clearance = curve_clearance(cpts, circles, polygons)
    in_area = None
    area_clearance = None
    if area is not None:
        in_area = bool(
            (cpts[:, 0] >= area[0] - 1e-9).all() and (cpts[:, 0] <= area[1] + 1e-9).all()
            and (cpts[:, 1] >= area[2] - 1e-9).all() and (cpts[:, 1] <= area[3] + 1e-9).all()
        )
        if outside:
            area_clearance = min(polygon_clearance(cpts, part, enough=AREA_ENOUGH_M) for part in outside)
            in_area = in_area and area_clearance > 0.0
    return Bounds(
        speed_max_m_s=float(np.sqrt(max(v2_max, 0.0))),
        speed_min_m_s=float(np.sqrt(max(v2_min, 0.0))),
        turn_rate_max_rad_s=turn,
        clearance_min_m=clearance,
        in_area=in_area,
        accel_max_m_s2=accel_max(cpts, duration_s),
        area_clearance_min_m=area_clearance,
    )


def curve_clearance(cpts: np.ndarray, circles: np.ndarray, polygons: tuple[np.ndarray, ...]) -> float | None:
    """Certified lower bound of the distance from the curve to every obstacle's boundary.

    Circles: ``|C(s) - c|^2`` is a BP of degree 2n whose lower bound gives
    ``sqrt(lb) - r``. Polygons: separating-axis distance between the hull of
    each sub-curve and the polygon, with subdivision. Negative when the curve
    may enter an obstacle. ``None`` when there are no obstacles.
    """
    if len(circles) == 0 and not polygons:
        return None
    best = np.inf
    for cx, cy, r in circles:
        diff = cpts - np.array([cx, cy])
        d2 = bernstein.product(diff, diff).sum(axis=1)
        lb = bp_min(d2, tol=1e-6 * max(r * r, 1.0))
        best = min(best, float(np.sqrt(max(lb, 0.0)) - r))
    for poly in polygons:
        best = min(best, polygon_clearance(cpts, poly))
    return best


def polygon_clearance(
    cpts: np.ndarray, polygon: np.ndarray, *, tol: float = 1e-3, max_depth: int = 14, enough: float = np.inf,
) -> float:
    """Lower bound of the distance between a BP curve and a convex polygon (0 or less if they may touch).

    Within ``tol`` of the true distance, except that a piece of the curve whose hull is at
    least ``enough`` away is not refined further (the bound is then only known to be at least
    ``enough``): a yes-or-no question such as "does the curve stay out?" needs no more.
    """
    pieces = [np.asarray(cpts, dtype=float)]
    closed = np.inf
    best_exact = np.inf
    from planner.curves.geometry import polygon_signed_distance

    for _ in range(max_depth):
        nxt = []
        for piece in pieces:
            lb = hull_polygon_distance(piece, polygon)
            ends = polygon_signed_distance(piece[[0, -1]], polygon)
            best_exact = min(best_exact, float(ends.min()))
            if lb >= best_exact - tol or lb >= min(enough, 1e6):
                closed = min(closed, lb)
            else:
                left, right = bernstein.split(piece, 0.5)
                nxt.extend([left, right])
        if not nxt:
            return float(min(closed, best_exact))
        pieces = nxt
    rest = min(hull_polygon_distance(p, polygon) for p in pieces)
    return float(min(closed, best_exact, rest))


def hull_polygon_distance(points: np.ndarray, polygon: np.ndarray) -> float:
    """Distance between the convex hull of ``points`` ``(k, 2)`` and a convex polygon; 0 when they overlap."""
    hull = convex_hull(points)
    if _overlap(hull, polygon):
        return 0.0
    return min(_points_to_polygon_edges(hull, polygon), _points_to_polygon_edges(polygon, hull))


def convex_hull(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise hull (Andrew's monotone chain) of ``(k, 2)`` points; degenerate hulls kept as points/segments."""
    pts = np.unique(np.asarray(points, dtype=float), axis=0)
    if len(pts) <= 2:
        return pts

    def cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[np.ndarray] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list[np.ndarray] = []
    for p in pts[::-1]:
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def _axes(poly: np.ndarray) -> np.ndarray:
    if len(poly) < 2:
        return np.zeros((0, 2))
    edges = np.roll(poly, -1, axis=0) - poly
    normals = np.stack([-edges[:, 1], edges[:, 0]], axis=1)
    norm = np.linalg.norm(normals, axis=1)
    return normals[norm > 1e-12] / norm[norm > 1e-12, None]


def _overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test for two convex polygons (points and segments allowed for ``a``)."""
    axes = np.concatenate([_axes(a), _axes(b)])
    if len(a) == 2:
        d = a[1] - a[0]
        axes = np.concatenate([axes, np.array([[-d[1], d[0]]]) / max(np.linalg.norm(d), 1e-12)])
    pa = a @ axes.T
    pb = b @ axes.T
    separated = (pa.max(axis=0) < pb.min(axis=0)) | (pb.max(axis=0) < pa.min(axis=0))
    return not separated.any()


def _points_to_polygon_edges(points: np.ndarray, polygon: np.ndarray) -> float:
    a = polygon
    b = np.roll(polygon, -1, axis=0)
    ab = b - a
    ap = points[:, None, :] - a[None]
    denom = np.maximum(np.einsum("vd,vd->v", ab, ab), 1e-300)
    t = np.clip(np.einsum("mvd,vd->mv", ap, ab) / denom, 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    return float(np.linalg.norm(points[:, None, :] - closest, axis=2).min())


def certify_pieces(
    pieces: list[tuple[np.ndarray, float]] | tuple[tuple[np.ndarray, float], ...], *, hull_degree: int,
    circles: np.ndarray, polygons: tuple[np.ndarray, ...], area: tuple[float, float, float, float] | None,
    outside: tuple[np.ndarray, ...] = (),
) -> tuple[Bounds, list[Bounds]]:
    """Certify each ``(control points (n + 1, 2), duration_s)`` piece of a composite plan as one curve.

    Returns the plan's bounds, the worst over the pieces (valid for every instant of the
    plan), and each piece's own.
    """
    each = [certify(c, float(t), hull_degree=hull_degree, circles=circles, polygons=polygons, area=area,
                    outside=outside) for c, t in pieces]
    turns = [b.turn_rate_max_rad_s for b in each]
    clear = [b.clearance_min_m for b in each]
    areas = [b.in_area for b in each]
    worst = Bounds(
        speed_max_m_s=max(b.speed_max_m_s for b in each),
        speed_min_m_s=min(b.speed_min_m_s for b in each),
        turn_rate_max_rad_s=_when_all_known(turns, max),
        clearance_min_m=_when_all_known(clear, min),
        in_area=None if any(a is None for a in areas) else all(areas),
        accel_max_m_s2=max(b.accel_max_m_s2 for b in each),
        area_clearance_min_m=None if not outside else _when_all_known([b.area_clearance_min_m for b in each], min),
    )
    return worst, each


def _when_all_known(values: list[float | None], pick: Callable[[list[float]], float]) -> float | None:
    """``pick`` (max or min) of the values when every piece has one, else None."""
    known = [v for v in values if v is not None]
    return pick(known) if len(known) == len(values) else None
