"""Initial guesses (thesis section 4.2.2): straight line, bowed lines, graph search.

Each returns control points ``(n + 1, 2)``; the caller packs them into the
layout (which projects the second point onto the start-heading ray).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from planner.curves import bernstein

if TYPE_CHECKING:
    from scipy.sparse import csr_matrix


def straight(start: np.ndarray, end: np.ndarray, degree: int) -> np.ndarray:
    """Equally spaced control points on the segment: constant speed along a line."""
    s = np.linspace(0.0, 1.0, degree + 1)[:, None]
    return (1.0 - s) * start + s * end


def bowed(start: np.ndarray, end: np.ndarray, degree: int, offset_m: float) -> np.ndarray:
    """The straight guess pushed sideways by ``offset_m`` (left of the travel direction when > 0).

    The interior control points move by ``offset * sin(pi s_i)`` times a gain
    that makes the curve itself (not its control polygon) reach the offset.
    """
    pts = straight(start, end, degree)
    d = end - start
    normal = np.array([-d[1], d[0]]) / max(np.linalg.norm(d), 1e-9)
    s = np.linspace(0.0, 1.0, degree + 1)
    bump = np.sin(np.pi * s)
    peak = float(bernstein.evaluate(bump, np.array([0.5]))[0, 0])
    return pts + (offset_m / max(peak, 1e-9)) * bump[:, None] * normal


def default_end(start: np.ndarray, psi: float | None, *, reach_m: float, area: tuple[float, float, float, float]) -> np.ndarray:
    """An end point for a free final position: ``reach_m`` along the heading, kept inside the area."""
    direction = np.array([1.0, 0.0]) if psi is None else np.array([np.cos(psi), np.sin(psi)])
    end = start + reach_m * direction
    return np.clip(end, [area[0], area[2]], [area[1], area[3]])


def fit_polyline(points: np.ndarray, degree: int, *, start: np.ndarray, end: np.ndarray | None) -> np.ndarray:
    """Least-squares BP through a polyline parametrised by arc length (not forced through points).

    The end points are held fixed (the end only when ``end`` is given).
    """
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    s = arc / max(arc[-1], 1e-9)
    samples = np.linspace(0.0, 1.0, max(4 * (degree + 1), 50))
    pts = np.stack([np.interp(samples, s, points[:, d]) for d in range(2)], axis=1)
    basis = bernstein.basis_matrix(degree, samples)
    fixed = [0] + ([degree] if end is not None else [])
    free = [i for i in range(degree + 1) if i not in fixed]
    rhs = pts - basis[:, [0]] * start
    if end is not None:
        rhs = rhs - basis[:, [degree]] * end
    sol, *_ = np.linalg.lstsq(basis[:, free], rhs, rcond=None)
    cpts = np.empty((degree + 1, 2))
    cpts[0] = start
    if end is not None:
        cpts[degree] = end
    cpts[free] = sol
    return cpts


def graph_path(
    cells_xy: np.ndarray,
    free: np.ndarray,
    prior: np.ndarray | None,
    start: np.ndarray,
    end: np.ndarray | None,
    *,
    reach_m: float,
) -> np.ndarray:
    """Obstacle-aware polyline: shortest 8-connected grid path start -> prior peak -> end.

    Edge costs are lengths, cheaper through cells with prior mass (a
    detection-weighted shortest path); with a free end the path stops at the
    peak, or at ``reach_m`` of path length, whichever comes first.
    """
    # imported on use: scipy.sparse.csgraph costs ~50 ms at start-up
    from scipy.sparse import coo_matrix

    n = free.shape[0]
    idx = np.arange(n * n).reshape(n, n)
    if prior is None:  # plain shortest path
        weight = np.ones((n, n))
    else:
        weight = 1.0 / (1.0 + 4.0 * prior / max(float(prior.max()), 1e-300))
    rows, cols, costs = [], [], []
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):  # loop over the 4 neighbour directions
        a = idx[max(0, -dy): n - max(0, dy), max(0, -dx): n - max(0, dx)]
        b = np.roll(idx, (-dy, -dx), axis=(0, 1))[max(0, -dy): n - max(0, dy), max(0, -dx): n - max(0, dx)]
        ok = free.ravel()[a.ravel()] & free.ravel()[b.ravel()]
        length = np.hypot(*(cells_xy[b.ravel()] - cells_xy[a.ravel()]).T)
        w = 0.5 * (weight.ravel()[a.ravel()] + weight.ravel()[b.ravel()]) * length
        rows.append(a.ravel()[ok])
        cols.append(b.ravel()[ok])
        costs.append(w[ok])
    r = np.concatenate(rows)
    c = np.concatenate(cols)
    w = np.concatenate(costs)
    graph = coo_matrix((np.concatenate([w, w]), (np.concatenate([r, c]), np.concatenate([c, r]))), shape=(n * n, n * n)).tocsr()

    def nearest_free(p: np.ndarray) -> int:
        d = np.linalg.norm(cells_xy - p, axis=1)
        d[~free.ravel()] = np.inf
        return int(d.argmin())

    s_node = nearest_free(start)
    if prior is None:
        if end is None:
            raise ValueError("a plain shortest path needs an end point")
        nodes = _path(graph, s_node, nearest_free(end))
    else:
        peak = int(np.argmax(np.where(free.ravel(), prior.ravel(), -1.0)))
        nodes = _path(graph, s_node, peak)
        if end is not None:
            nodes = nodes + _path(graph, peak, nearest_free(end))[1:]
    pts = np.concatenate([start[None], cells_xy[nodes]] + ([end[None]] if end is not None else []))
    if end is None:
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        keep = np.concatenate([[True], np.cumsum(seg) <= reach_m])
        pts = pts[keep] if keep.sum() >= 2 else pts[:2]
    return pts


def _path(graph: csr_matrix[np.float64], a: int, b: int) -> list[int]:
    from scipy.sparse.csgraph import dijkstra

    # scipy-stubs lacks the int form of indices that scipy documents (a 1-D result)
    _, pred = dijkstra(graph, indices=a, return_predecessors=True)  # type: ignore[call-overload]
    out = [b]
    while out[-1] != a and pred[out[-1]] >= 0:
        out.append(int(pred[out[-1]]))
    return out[::-1]


def sweep(start: np.ndarray, end: np.ndarray, degree: int, *, lobes: int, length_m: float,
          area: tuple[float, float, float, float]) -> np.ndarray:
    """A serpentine from start to end with ``lobes`` half-waves, about ``length_m`` long.

    ``line(s) + A sin(lobes pi s) n`` fitted by least squares to a degree-n BP,
    with the amplitude A chosen (bisection) for the requested length and the
    curve clipped to the area. Seeds the solver for wide priors, where a
    near-straight path is a poor local optimum.
    """
    d = end - start
    dist = max(float(np.linalg.norm(d)), 1e-9)
    normal = np.array([-d[1], d[0]]) / dist
    s = np.linspace(0.0, 1.0, 200)
    line = start + s[:, None] * d

    def path(a: float) -> np.ndarray:
        pts = line + a * np.sin(lobes * np.pi * s)[:, None] * normal
        return np.clip(pts, [area[0], area[2]], [area[1], area[3]])

    lo, hi = 0.0, 0.5 * max(area[1] - area[0], area[3] - area[2])
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if np.linalg.norm(np.diff(path(mid), axis=0), axis=1).sum() < length_m:
            lo = mid
        else:
            hi = mid
    return fit_polyline(path(lo), degree, start=start, end=end)
