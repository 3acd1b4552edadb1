"""Plane geometry for obstacles and areas: convex polygons, signed distances, convex parts (metres)."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import shapely
from numpy.typing import ArrayLike
from shapely.geometry import Polygon, box
from shapely.geometry.base import BaseGeometry


def convex_ccw(vertices: np.ndarray) -> np.ndarray:
    """Check a polygon ``(v, 2)`` is convex and non-degenerate; return it counter-clockwise.

    Raises ``ValueError`` naming the problem (collinear or repeated vertices,
    a reflex vertex, too few vertices).
    """
    pts = np.asarray(vertices, dtype=float)
    n_pts = pts.shape[0]
    if pts.ndim != 2 or pts.shape[1] != 2 or n_pts < 3:
        raise ValueError(f"a polygon needs at least 3 [x, y] vertices, got shape {pts.shape}")
    edges = np.roll(pts, -1, axis=0) - pts
    if (np.linalg.norm(edges, axis=1) < 1e-9).any():
        raise ValueError("polygon has repeated consecutive vertices")
    cross = edges[:, 0] * np.roll(edges, -1, axis=0)[:, 1] - edges[:, 1] * np.roll(edges, -1, axis=0)[:, 0]
    area2 = float(np.sum(pts[:, 0] * np.roll(pts[:, 1], -1) - np.roll(pts[:, 0], -1) * pts[:, 1]))
    if abs(area2) < 1e-9:
        raise ValueError("polygon has zero area")
    sign = np.sign(area2)
    if (cross * sign < -1e-9).any():
        raise ValueError("polygon must be convex (split a concave obstacle into convex parts)")
    if (np.abs(cross) < 1e-12).any():
        raise ValueError("polygon has three collinear consecutive vertices")
    return pts if sign > 0 else pts[::-1].copy()


def polygon_signed_distance(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Signed distance ``(m,)`` from points ``(m, 2)`` to a convex CCW polygon; negative inside."""
    pts = np.atleast_2d(points)
    a = polygon
    b = np.roll(polygon, -1, axis=0)
    ab = b - a  # (v, 2)
    ap = pts[:, None, :] - a[None, :, :]  # (m, v, 2)
    t = np.clip(np.einsum("mvd,vd->mv", ap, ab) / np.einsum("vd,vd->v", ab, ab), 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    dist = np.linalg.norm(pts[:, None, :] - closest, axis=2).min(axis=1)
    # inside a CCW convex polygon: every edge has the point on its left
    side = ab[None, :, 0] * ap[..., 1] - ab[None, :, 1] * ap[..., 0]
    inside = (side >= 0).all(axis=1)
    return np.where(inside, -dist, dist)


def point_clearance(point: np.ndarray, circles: np.ndarray, polygons: tuple[np.ndarray, ...]) -> float:
    """Smallest signed distance from one point ``(2,)`` to any obstacle (inf when there is none)."""
    best = np.inf
    if len(circles):
        d = np.linalg.norm(circles[:, :2] - point, axis=1) - circles[:, 2]
        best = min(best, float(d.min()))
    for poly in polygons:
        best = min(best, float(polygon_signed_distance(point[None], poly)[0]))
    return best


# Polygons with holes and concave polygons (search areas, no-fly zones) -------------------------
# shapely does the validity, containment and triangulation; the certificate and the solver only
# ever see convex counter-clockwise parts ``(v, 2)``, the form every function above takes.

_CONVEX_RTOL = 1e-9  # a union whose hull is larger by less than this fraction of its area is convex


def polygon_problem(shell: np.ndarray, holes: tuple[np.ndarray, ...] = ()) -> str | None:
    """Why a polygon ``shell (v, 2)`` with ``holes`` is unusable (self-intersecting, zero area...), or None."""
    for ring in (shell, *holes):
        pts = np.asarray(ring, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 3:
            return f"a ring needs at least 3 [x, y] vertices, got shape {pts.shape}"
    poly = Polygon(shell, holes)
    if not shapely.is_valid(poly):
        return shapely.is_valid_reason(poly).replace("[", " at [").lower()
    if poly.area <= 1e-9:
        return "polygon has zero area"
    return None


def convex_parts(shell: np.ndarray, holes: tuple[np.ndarray, ...] = ()) -> tuple[np.ndarray, ...]:
    """Convex counter-clockwise parts ``(v, 2)`` whose union is the polygon ``shell`` minus ``holes``.

    A convex polygon without holes is its own one part. Otherwise shapely's constrained Delaunay
    triangulation, then the triangles merged greedily across shared edges while the union stays
    convex (Hertel and Mehlhorn), which keeps the part count within four times the optimum.
    """
    return _convex_parts(Polygon(shell, holes))


def outside_parts(shell: np.ndarray, holes: tuple[np.ndarray, ...] = ()) -> tuple[np.ndarray, ...]:
    """Convex parts of everything in the polygon's bounding box that is not the polygon.

    Its holes and the pieces of (bounding box minus outer ring): a curve that stays in the box and
    touches none of these parts stays in the polygon.
    """
    outer = Polygon(shell)
    rest = box(*outer.bounds).difference(outer)
    parts: list[np.ndarray] = []
    for piece in getattr(rest, "geoms", [rest]):
        if isinstance(piece, Polygon) and piece.area > _CONVEX_RTOL * outer.area:
            parts.extend(_convex_parts(shapely.normalize(piece)))
    for hole in holes:
        parts.extend(_convex_parts(Polygon(hole)))
    return tuple(parts)


def _convex_parts(poly: Polygon) -> tuple[np.ndarray, ...]:
    if not poly.interiors and poly.convex_hull.area - poly.area <= _CONVEX_RTOL * poly.area:
        return (_ccw_vertices(poly.convex_hull),)
    triangles = [t for t in shapely.constrained_delaunay_triangles(poly).geoms
                 if isinstance(t, Polygon) and t.area > 0]
    parent = list(range(len(triangles)))
    shape: dict[int, BaseGeometry] = dict(enumerate(triangles))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    # every interior edge, keyed by its rounded end points, joins the two triangles beside it
    by_edge: dict[tuple[tuple[float, ...], ...], list[int]] = {}
    for i, tri in enumerate(triangles):
        ring = np.round(np.asarray(tri.exterior.coords)[:3], 9)
        for a, b in ((0, 1), (1, 2), (2, 0)):
            key = tuple(sorted((tuple(ring[a]), tuple(ring[b]))))
            by_edge.setdefault(key, []).append(i)
    for owners in by_edge.values():
        if len(owners) != 2:
            continue
        i, j = root(owners[0]), root(owners[1])
        if i == j:
            continue
        union = shape[i].union(shape[j])
        if isinstance(union, Polygon) and union.convex_hull.area - union.area <= _CONVEX_RTOL * union.area:
            parent[j] = i
            shape[i] = union.convex_hull
            del shape[j]
    return tuple(_ccw_vertices(shape[i]) for i in sorted(shape))


def _ccw_vertices(geom: BaseGeometry) -> np.ndarray:
    """The exterior ``(k, 2)`` of a polygon (a convex hull is one), counter-clockwise, not closed."""
    oriented = shapely.orient_polygons(geom)
    if not isinstance(oriented, Polygon):
        raise ValueError(f"expected a polygon, got a {oriented.geom_type}")
    pts = np.asarray(oriented.exterior.coords, dtype=float)[:-1]
    return np.ascontiguousarray(pts)


def covers_points(shell: ArrayLike, holes: Iterable[ArrayLike], xy: np.ndarray, *, tol_m: float = 0.0) -> np.ndarray:
    """Bool ``(m,)``: which points ``(m, 2)`` lie in the polygon ``shell`` minus ``holes`` (boundary in),
    or within ``tol_m`` of it."""
    pts = np.asarray(xy, dtype=float).reshape(-1, 2)
    poly = Polygon(np.asarray(shell, dtype=float), [np.asarray(h, dtype=float) for h in holes])
    if tol_m > 0:
        return np.asarray(shapely.dwithin(poly, shapely.points(pts), tol_m), dtype=bool)
    return np.asarray(shapely.intersects_xy(poly, pts[:, 0], pts[:, 1]), dtype=bool)
