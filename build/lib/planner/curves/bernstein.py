"""Bernstein polynomial algebra (thesis section 2, eq. 2.1 and 2.9-2.16).

A degree-n Bernstein polynomial (BP) on the normalised interval s in [0, 1] is
``C(s) = sum_i P_i * b_{i,n}(s)`` with ``b_{i,n}(s) = comb(n, i) s^i (1 - s)^(n - i)``.
Control points are ``(n + 1, dim)``; a scalar BP uses ``dim == 1`` or a 1-D array
where stated. Physical time ``t = s * t_f`` only enters through derivatives, which
scale by ``1 / t_f`` per order.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

__all__ = [
    "basis_matrix",
    "evaluate",
    "de_casteljau",
    "split",
    "halving_matrices",
    "derivative",
    "derivative_matrix",
    "segment_bases",
    "elevate",
    "elevation_matrix",
    "product",
    "product_matrices",
    "bounds",
]


def _as_cpts(cpts: np.ndarray) -> np.ndarray:
    arr = np.asarray(cpts, dtype=float)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[0] < 1:
        raise ValueError(f"control points must be (n + 1, dim), got shape {arr.shape}")
    return arr


@lru_cache(maxsize=128)
def _pascal(n_max: int) -> np.ndarray:
    """``(n_max + 1, n_max + 1)`` table of ``comb(n, k)`` as floats, 0 above the diagonal (read-only)."""
    table = np.zeros((n_max + 1, n_max + 1))
    for n in range(n_max + 1):
        table[n, : n + 1] = [math.comb(n, k) for k in range(n + 1)]
    table.setflags(write=False)
    return table


def binomial(n: np.ndarray | int, k: np.ndarray | int) -> np.ndarray:
    """``comb(n, k)`` elementwise as floats (broadcast), 0 where ``k < 0`` or ``k > n``.

    The degrees of Bernstein curves are small, so a cached Pascal table serves every call
    (and keeps SciPy off the import path of everything that only evaluates curves).
    """
    n_arr, k_arr = np.broadcast_arrays(np.asarray(n, dtype=np.int64), np.asarray(k, dtype=np.int64))
    if n_arr.size == 0:
        return np.zeros(n_arr.shape)
    if int(n_arr.min()) < 0:
        raise ValueError("binomial: n must be >= 0")
    table = _pascal(int(n_arr.max()))
    inside = (k_arr >= 0) & (k_arr <= n_arr)
    return np.where(inside, table[n_arr, np.clip(k_arr, 0, table.shape[1] - 1)], 0.0)


@lru_cache(maxsize=256)
def _binomials(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``comb(n, i)``, ``i`` and ``n - i`` for ``i = 0..n`` (read-only)."""
    i = np.arange(n + 1)
    out = (binomial(n, i), i, n - i)
    for a in out:
        a.setflags(write=False)
    return out


def basis_matrix(n: int, s: np.ndarray) -> np.ndarray:
    """Bernstein basis ``b_{i,n}(s_k)`` as an ``(m, n + 1)`` matrix (eq. 2.1).

    ``evaluate(cpts, s) == basis_matrix(n, s) @ cpts``. Computed with powers,
    which is accurate for the degrees used here (n <= 60); use
    :func:`de_casteljau` for a single very high-degree evaluation. It is on
    the solver's hot path (a few small arrays per call), so it does no more
    than the formula: ``0 ** 0 == 1`` in numpy, which is what the end points need.
    """
    s = np.asarray(s, dtype=float).reshape(-1, 1)
    binom, i, rest = _binomials(n)
    return binom * s**i * (1.0 - s) ** rest


def evaluate(cpts: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Curve points ``(m, dim)`` at normalised times ``s`` ``(m,)``."""
    pts = _as_cpts(cpts)
    return basis_matrix(pts.shape[0] - 1, s) @ pts


def de_casteljau(cpts: np.ndarray, s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """De Casteljau's algorithm at one ``s`` (eq. 2.16).

    Returns the point ``(dim,)`` and the control points ``(n + 1, dim)`` of the
    left piece on ``[0, s]`` and of the right piece on ``[s, 1]``.
    """
    pts = _as_cpts(cpts).copy()
    n_pts = pts.shape[0]
    left = np.empty_like(pts)
    right = np.empty_like(pts)
    left[0] = pts[0]
    right[-1] = pts[-1]
    for level in range(1, n_pts):  # loop over the degree, not over samples
        pts = (1.0 - s) * pts[:-1] + s * pts[1:]
        left[level] = pts[0]
        right[n_pts - 1 - level] = pts[-1]
    return pts[0], left, right


def split(cpts: np.ndarray, s: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Control points of the two pieces of the curve cut at ``s``."""
    _, left, right = de_casteljau(cpts, s)
    return left, right


@lru_cache(maxsize=256)
@lru_cache(maxsize=128)
def halving_matrices(d: int) -> tuple[np.ndarray, np.ndarray]:
    """``(L, R)``, each ``(d + 1, d + 1)``: the halves at s = 1/2 of degree-d BPs are ``P @ L`` and ``P @ R``.

    De Casteljau at 1/2 is linear in the control points (``P`` is ``(p, d + 1)``,
    one BP per row): left control point i is ``sum_j C(i, j) P_j / 2^i``, and
    the right half mirrors it. Read-only, cached per degree.
    """
    i = np.arange(d + 1)[:, None]
    j = np.arange(d + 1)[None, :]
    left = np.where(j <= i, binomial(i, j) / 2.0**i, 0.0)  # (i, j): left_i from P_j
    out = (np.ascontiguousarray(left.T), np.ascontiguousarray(left[::-1, ::-1].T))
    for m in out:
        m.setflags(write=False)
    return out


def derivative_matrix(n: int) -> np.ndarray:
    """``(n, n + 1)`` matrix D with ``derivative(P) == D @ P`` (per unit s, eq. 2.9)."""
    d = np.zeros((n, n + 1))
    idx = np.arange(n)
    d[idx, idx] = -n
    d[idx, idx + 1] = n
    return d


def derivative(cpts: np.ndarray, *, duration_s: float = 1.0) -> np.ndarray:
    """Control points ``(n, dim)`` of dC/dt for ``t = s * duration_s`` (eq. 2.9)."""
    pts = _as_cpts(cpts)
    n = pts.shape[0] - 1
    if n == 0:
        return np.zeros((1, pts.shape[1]))
    return derivative_matrix(n) @ pts / duration_s


def segment_bases(n: int, durations_s: np.ndarray, times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position and velocity bases ``(K, m (n + 1))`` of ``m`` degree-``n`` segments flown one after
    the other for ``durations_s``, at times ``times_s`` from the first's start: row k times the
    stacked control points (one coordinate) is the position (velocity, per second) at ``times_s[k]``.
    A time past the end reads the last segment's end."""
    d = np.asarray(durations_s, dtype=float)
    t = np.asarray(times_s, dtype=float)
    ends = np.cumsum(d)
    k = np.minimum(np.searchsorted(ends, t, side="right"), len(d) - 1)
    s = np.clip((t - (ends[k] - d[k])) / d[k], 0.0, 1.0)
    pos = basis_matrix(n, s)
    vel = (basis_matrix(n - 1, s) @ derivative_matrix(n)) / d[k][:, None]
    big_b = np.zeros((len(t), len(d) * (n + 1)))
    big_d = np.zeros_like(big_b)
    cols = k[:, None] * (n + 1) + np.arange(n + 1)[None, :]
    rows = np.arange(len(t))[:, None]
    big_b[rows, cols] = pos
    big_d[rows, cols] = vel
    return big_b, big_d


@lru_cache(maxsize=512)
def elevation_matrix(n: int, m: int) -> np.ndarray:
    """``(m + 1, n + 1)`` matrix E with ``elevate(P, m) == E @ P`` (eq. 2.13).

    ``E[k, i] = comb(n, i) comb(m - n, k - i) / comb(m, k)``.
    """
    if m < n:
        raise ValueError(f"cannot elevate a degree {n} BP to lower degree {m}")
    k = np.arange(m + 1)[:, None]
    i = np.arange(n + 1)[None, :]
    e = binomial(n, i) * binomial(m - n, k - i) / binomial(m, k)
    e[(k - i < 0) | (k - i > m - n)] = 0.0
    e.setflags(write=False)
    return e


def elevate(cpts: np.ndarray, degree: int) -> np.ndarray:
    """Control points ``(degree + 1, dim)`` of the same curve at a higher degree."""
    pts = _as_cpts(cpts)
    return elevation_matrix(pts.shape[0] - 1, degree) @ pts


@lru_cache(maxsize=256)
def product_matrices(n: int, m: int) -> np.ndarray:
    """Tensor T ``(n + m + 1, n + 1, m + 1)`` with ``(P Q)_k = sum_ij T[k,i,j] P_i Q_j`` (eq. 2.14)."""
    t = np.zeros((n + m + 1, n + 1, m + 1))
    i = np.arange(n + 1)[:, None]
    j = np.arange(m + 1)[None, :]
    coef = binomial(n, i) * binomial(m, j) / binomial(n + m, i + j)
    ii, jj = np.broadcast_arrays(i, j)
    t[(ii + jj).ravel(), ii.ravel(), jj.ravel()] = coef.ravel()
    t.setflags(write=False)
    return t


def product(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Control points of the product of two scalar BPs, or of the component-wise products.

    ``p`` is ``(n + 1, dim)`` and ``q`` is ``(m + 1, dim)``; the result is
    ``(n + m + 1, dim)`` (eq. 2.14).
    """
    a = _as_cpts(p)
    b = _as_cpts(q)
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"product needs equal dimensions, got {a.shape[1]} and {b.shape[1]}")
    t = product_matrices(a.shape[0] - 1, b.shape[0] - 1)
    return np.einsum("kij,id,jd->kd", t, a, b)


def bounds(cpts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Convex-hull bounds ``(lower, upper)`` per dimension, valid for every s in [0, 1]."""
    pts = _as_cpts(cpts)
    return pts.min(axis=0), pts.max(axis=0)


@lru_cache(maxsize=64)
def dynamics_tensors(n: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """``(Q, S)`` ``(m + 1, n + 1, n + 1)``: speed squared and cross product as quadratic forms.

    For a degree-n curve with ``t_f = 1``, elevated to degree ``m >= 2n - 2``:
    ``V2_k = Px^T Q_k Px + Py^T Q_k Py`` and ``cross_k = Px^T S_k Py`` are the
    control points of ``|x'|^2`` and ``x' y'' - x'' y'`` (thesis eq. 3.4-3.13).
    """
    if n < 1:
        raise ValueError(f"degree must be >= 1, got {n}")
    m = max(m, 2 * n - 2)
    l1 = derivative_matrix(n)  # (n, n + 1)
    t11 = product_matrices(n - 1, n - 1)  # (2n - 1, n, n)
    e_v = elevation_matrix(2 * n - 2, m)
    q = np.einsum("kp,pij,ia,jb->kab", e_v, t11, l1, l1, optimize=True)
    q = 0.5 * (q + q.transpose(0, 2, 1))
    if n >= 2:
        l2 = derivative_matrix(n - 1) @ l1  # (n - 1, n + 1)
        t12 = product_matrices(n - 1, n - 2)  # (2n - 2, n, n - 1)
        e_c = elevation_matrix(2 * n - 3, m)
        w = np.einsum("kp,pij,ia,jb->kab", e_c, t12, l1, l2, optimize=True)
        s = w - w.transpose(0, 2, 1)
    else:
        s = np.zeros_like(q)
    q.setflags(write=False)
    s.setflags(write=False)
    return q, s
