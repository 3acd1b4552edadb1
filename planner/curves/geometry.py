"""Plane geometry for obstacles: convex polygons and signed distances (metres)."""

from __future__ import annotations

import numpy as np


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
