"""Circle and convex-polygon obstacles: containment, free mask, line-of-sight blocking.

docs/maths.md#grid-and-priors (obstacle nodes are blocked) and
docs/maths.md#sensor-model (obstacles block sight). Loops run over obstacles and polygon edges only, never over points or
cells: every test is broadcast over the point arrays.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from estimator.errors import ObstacleError
from estimator.grid import Grid

# Relative slack for boundary tests: a point on an obstacle boundary counts as inside.
_EPS = 1e-12


@dataclass(frozen=True, eq=False)
class Obstacles:
    """Obstacles in the mission frame, metres.

    ``circles`` is ``(k, 3)`` rows ``[cx, cy, r]`` with ``r > 0``; ``polygons`` a
    tuple of ``(v, 2)`` convex vertex arrays (``v >= 3``). The constructor
    copies its inputs, normalises every polygon to counter-clockwise order and
    rejects non-convex, self-intersecting or degenerate (zero-area, repeated
    vertex) polygons with an ObstacleError naming the polygon and the reason.
    """

    circles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    polygons: tuple[np.ndarray, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "circles", _check_circles(self.circles))
        object.__setattr__(self, "polygons", _check_polygons(self.polygons))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Obstacles):
            return NotImplemented
        return (
            np.array_equal(self.circles, other.circles)
            and len(self.polygons) == len(other.polygons)
            and all(np.array_equal(a, b) for a, b in zip(self.polygons, other.polygons, strict=True))
        )

    def __hash__(self) -> int:
        return hash((self.circles.tobytes(), tuple(p.tobytes() for p in self.polygons)))

    @classmethod
    def none(cls) -> Obstacles:
        """An empty obstacle set."""
        return cls()

    @property
    def empty(self) -> bool:
        """True when there is no obstacle at all."""
        return self.circles.shape[0] == 0 and not self.polygons

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """True ``(...)`` where points ``xy (..., 2)`` are inside any obstacle (boundary inside)."""
        pts = _as_points(xy, "xy")
        inside = np.zeros(pts.shape[:-1], dtype=bool)
        for cx, cy, r in self.circles:
            d2 = (pts[..., 0] - cx) ** 2 + (pts[..., 1] - cy) ** 2
            inside |= d2 <= r * r * (1.0 + _EPS)
        for poly in self.polygons:
            inside |= _in_convex(pts, poly)
        return inside

    def free_mask(self, grid: Grid) -> np.ndarray:
        """Bool ``(n, n)``: True where a grid node is not inside any obstacle."""
        return ~self.contains(grid.cells_xy).reshape(grid.shape)

    def blocks(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Bool ``(m, c)``: True where the segment from ``a[i]`` to ``b[j]`` meets any obstacle.

        ``a`` is ``(m, 2)`` (vehicle positions), ``b`` is ``(c, 2)`` (cells).
        Touching an obstacle boundary counts as blocked, so a cell inside or on
        an obstacle is always blocked (docs/maths.md#sensor-model: obstacles
        block sight). Circles: closest point of the segment to the centre; polygons:
        Cyrus-Beck clipping of the segment against the edge half-planes.
        """
        pa = _as_points(a, "a").reshape(-1, 2)
        pb = _as_points(b, "b").reshape(-1, 2)
        return self._segments_blocked(pa[:, None, :], pb[None, :, :])

    def blocks_pairs(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Bool ``(p,)``: :meth:`blocks` for matched segments ``a[k] -> b[k]``, each ``(p, 2)``."""
        pa = _as_points(a, "a")
        pb = _as_points(b, "b")
        if pa.ndim != 2 or pa.shape != pb.shape:
            raise ObstacleError(f"a and b must both be (p, 2) arrays, got {pa.shape} and {pb.shape}")
        return self._segments_blocked(pa, pb)

    def _segments_blocked(self, pa: np.ndarray, pb: np.ndarray) -> np.ndarray:
        """Segments from ``pa`` to ``pb`` (broadcastable ``(..., 2)``) meeting any obstacle."""
        d = pb - pa
        out = np.zeros(d.shape[:-1], dtype=bool)
        if self.empty:
            return out
        dd = d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]
        for cx, cy, r in self.circles:
            out |= _segment_hits_disc(pa, d, dd, cx, cy, r)
        for poly in self.polygons:
            out |= _segment_hits_convex(pa, d, poly)
        return out


def _segment_hits_disc(
    pa: np.ndarray, d: np.ndarray, dd: np.ndarray, cx: float, cy: float, r: float
) -> np.ndarray:
    """Segments ``pa + t d``, t in [0, 1], passing within ``r`` of ``(cx, cy)``."""
    acx = cx - pa[..., 0]
    acy = cy - pa[..., 1]
    proj = acx * d[..., 0] + acy * d[..., 1]
    t = np.divide(proj, dd, out=np.zeros(np.broadcast(proj, dd).shape), where=dd > 0.0)
    np.clip(t, 0.0, 1.0, out=t)
    ex = t * d[..., 0] - acx
    ey = t * d[..., 1] - acy
    return ex * ex + ey * ey <= r * r * (1.0 + _EPS)


def _segment_hits_convex(pa: np.ndarray, d: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Segments ``pa + t d``, t in [0, 1], meeting the CCW convex ``poly``.

    Inside the polygon means ``n_k . (p - v_k) >= 0`` for every edge k with the
    inward normal ``n_k``; each edge narrows the admissible t interval.
    """
    shape = d.shape[:-1]
    t_lo = np.zeros(shape)
    t_hi = np.ones(shape)
    feasible = np.ones(shape, dtype=bool)
    scale = _poly_scale(poly)
    for v0, v1 in zip(poly, np.roll(poly, -1, axis=0), strict=True):
        ex, ey = v1 - v0
        nx, ny = -ey, ex  # inward normal for CCW order
        # >= 0 when the segment start is inside this edge's half-plane (with boundary slack)
        num = (pa[..., 0] - v0[0]) * nx + (pa[..., 1] - v0[1]) * ny + _EPS * scale * np.hypot(ex, ey)
        den = d[..., 0] * nx + d[..., 1] * ny
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            t_edge = -num / den  # +-inf for near-parallel edges is the right limit
        np.maximum(t_lo, np.where(den > 0.0, t_edge, -np.inf), out=t_lo)
        np.minimum(t_hi, np.where(den < 0.0, t_edge, np.inf), out=t_hi)
        feasible &= ~((den == 0.0) & (num < 0.0))
    return feasible & (t_lo <= t_hi)


def _in_convex(pts: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """True ``(...)`` for points inside or on the CCW convex ``poly``."""
    inside = np.ones(pts.shape[:-1], dtype=bool)
    scale = _poly_scale(poly)
    for v0, v1 in zip(poly, np.roll(poly, -1, axis=0), strict=True):
        ex, ey = v1 - v0
        cross = ex * (pts[..., 1] - v0[1]) - ey * (pts[..., 0] - v0[0])
        inside &= cross >= -_EPS * scale * np.hypot(ex, ey)
    return inside


def _poly_scale(poly: np.ndarray) -> float:
    return float(np.max(np.abs(poly))) + 1.0


def _as_points(xy: np.ndarray, name: str) -> np.ndarray:
    pts = np.asarray(xy, dtype=float)
    if pts.ndim == 0 or pts.shape[-1] != 2:
        raise ObstacleError(f"{name} must have shape (..., 2), got {pts.shape}")
    return pts


def _check_circles(circles: np.ndarray) -> np.ndarray:
    try:
        arr = np.array(circles, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ObstacleError(f"circles must be numbers in rows [cx, cy, r]: {exc}") from None
    if arr.size == 0:
        arr = np.zeros((0, 3))
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ObstacleError(f"circles must have shape (k, 3) rows [cx, cy, r], got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ObstacleError("circle centres and radii must be finite numbers")
    bad = np.flatnonzero(arr[:, 2] <= 0.0)
    if bad.size:
        raise ObstacleError(f"circle {bad[0]} radius must be > 0 m, got {arr[bad[0], 2]}")
    arr.setflags(write=False)
    return arr


def _check_polygons(polygons: Iterable[np.ndarray]) -> tuple[np.ndarray, ...]:
    if isinstance(polygons, np.ndarray) and polygons.ndim == 2:
        raise ObstacleError("polygons must be a sequence of (v, 2) arrays, got one 2-D array")
    return tuple(_check_polygon(p, k) for k, p in enumerate(polygons))


def _check_polygon(poly: np.ndarray, k: int) -> np.ndarray:
    try:
        pts = np.array(poly, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ObstacleError(f"polygon {k} vertices must be numbers: {exc}") from None
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 3:
        raise ObstacleError(f"polygon {k} must have shape (v, 2) with v >= 3, got {pts.shape}")
    if not np.isfinite(pts).all():
        raise ObstacleError(f"polygon {k} vertices must be finite numbers")
    edges = np.roll(pts, -1, axis=0) - pts
    lengths = np.hypot(edges[:, 0], edges[:, 1])
    scale = _poly_scale(pts)
    if np.any(lengths <= _EPS * scale):
        raise ObstacleError(f"polygon {k} is degenerate: vertex {int(np.argmin(lengths))} is repeated")
    area2 = float(np.sum(pts[:, 0] * np.roll(pts[:, 1], -1) - np.roll(pts[:, 0], -1) * pts[:, 1]))
    if abs(area2) <= _EPS * scale * scale:
        raise ObstacleError(f"polygon {k} is degenerate: zero area")
    if area2 < 0.0:
        pts = pts[::-1].copy()
        edges = np.roll(pts, -1, axis=0) - pts
    nxt = np.roll(edges, -1, axis=0)
    cross = edges[:, 0] * nxt[:, 1] - edges[:, 1] * nxt[:, 0]
    dot = np.einsum("vk,vk->v", edges, nxt)
    turning = np.arctan2(cross, dot)
    tol = 1e-9
    if np.any(cross < -tol * scale * scale) or abs(float(np.sum(turning)) - 2.0 * np.pi) > 1e-6:
        raise ObstacleError(
            f"polygon {k} must be convex and simple (vertices in order around the boundary)"
        )
    pts.setflags(write=False)
    return pts
