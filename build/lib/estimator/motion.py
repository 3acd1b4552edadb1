"""Moving-target prediction (thesis eq. 4.9-4.11, appendix C; docs/maths.md#the-map-correction-prediction-fusion).

A free cell sends its mass in equal parts to the free cells of its 3x3
neighbourhood, itself included; nothing leaves the area and obstacle cells
get and keep zero. The operator ``A`` ``(N, N)``, ``N = n * n``, is column
stochastic on free columns (``A[l, j]`` is the probability of moving from cell
j to cell l), so ``p_next = A @ p`` conserves mass. (The thesis's appendix C
builds the transpose, a row-stochastic matrix; this module keeps it
mass-conserving.) One step every ``dx / speed_max`` seconds (thesis 4.1.2).

Everything is built from index arrays: the only loop is over the 9 offsets.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

from estimator.errors import MapError

_OFFSETS = np.array([(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1)])  # (9, 2)


def neighbour_table(free: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Moves of the random walk over the free cells of ``free`` ``(n, n)`` bool.

    Returns ``(nbr, count)``: ``nbr`` ``(N, 9)`` int, the flat indices of the
    free 3x3 neighbours of each cell first (row-major offset order) and -1
    after them; ``count`` ``(N,)`` how many there are (0 for obstacle cells,
    >= 1 for free cells, which can always stay).
    """
    mask = _square_mask(free)
    n = mask.shape[0]
    iy, ix = np.divmod(np.arange(n * n), n)  # (N,) each
    ty = iy[:, None] + _OFFSETS[None, :, 0]  # (N, 9)
    tx = ix[:, None] + _OFFSETS[None, :, 1]
    inside = (ty >= 0) & (ty < n) & (tx >= 0) & (tx < n)
    target = np.where(inside, ty * n + tx, 0)
    flat = mask.ravel()
    valid = inside & flat[target] & flat[:, None]
    count = valid.sum(axis=1)
    # stable sort puts the valid moves first, in offset order
    order = np.argsort(~valid, axis=1, kind="stable")
    nbr = np.take_along_axis(np.where(valid, target, -1), order, axis=1)
    return nbr, count


def transition_matrix(free: np.ndarray) -> sp.csr_matrix:
    """Column-stochastic prediction operator ``A`` ``(N, N)`` (eq. 4.11) for ``free`` ``(n, n)``.

    Column j (a free cell) holds ``1 / count_j`` on each of its free 3x3
    neighbours; columns and rows of obstacle cells are zero.
    """
    nbr, count = neighbour_table(free)
    size = nbr.shape[0]
    src = np.repeat(np.arange(size), count)
    dst = nbr[nbr >= 0]  # row-major over (source, move): matches src
    weight = 1.0 / count[src]
    return sp.csr_matrix((weight, (dst, src)), shape=(size, size))


def step_period_s(*, dx_m: float, speed_max_m_s: float) -> float:
    """Seconds per prediction step: the time to cross one cell at top speed, ``dx / v_max``."""
    if not (math.isfinite(dx_m) and dx_m > 0.0):
        raise MapError(f"cell size dx_m must be > 0 m, got {dx_m}")
    if not (math.isfinite(speed_max_m_s) and speed_max_m_s > 0.0):
        raise MapError(f"target speed_max_m_s must be > 0 m/s, got {speed_max_m_s}")
    return dx_m / speed_max_m_s


def steps_between(t0_s: float, t1_s: float, *, dx_m: float, speed_max_m_s: float) -> int:
    """Whole prediction steps due in ``(t0_s, t1_s]``, steps falling at multiples of the period.

    Counting on absolute step instants carries the remainder between calls:
    summing over consecutive intervals gives the same total as one interval.
    """
    if not (math.isfinite(t0_s) and math.isfinite(t1_s)) or t1_s < t0_s:
        raise MapError(f"need finite times with t1_s >= t0_s, got t0_s={t0_s}, t1_s={t1_s}")
    period = step_period_s(dx_m=dx_m, speed_max_m_s=speed_max_m_s)
    return _step_count(t1_s / period) - _step_count(t0_s / period)


def steps_at(times_s: np.ndarray, *, dx_m: float, speed_max_m_s: float) -> np.ndarray:
    """Steps due between consecutive times ``(K,)``: ``(K,)`` ints, the first counted from ``times_s[0]`` (0)."""
    t = np.asarray(times_s, dtype=float)
    if t.ndim != 1 or not np.isfinite(t).all() or np.any(np.diff(t) < 0.0):
        raise MapError("times_s must be a finite non-decreasing (K,) array")
    period = step_period_s(dx_m=dx_m, speed_max_m_s=speed_max_m_s)
    k = np.floor(t / period + 1e-9).astype(np.int64)
    return np.concatenate([[0], np.diff(k)]) if t.size else np.zeros(0, dtype=np.int64)


def apply(operator: sp.csr_matrix, maps: np.ndarray, *, steps: int = 1) -> np.ndarray:
    """``steps`` prediction steps on flat maps ``(N,)`` or a batch ``(runs, N)``; returns new arrays."""
    out = np.asarray(maps, dtype=float)
    batch = out.ndim == 2
    cols = out.T if batch else out
    for _ in range(steps):  # loop over steps, each a sparse product over all cells and runs
        cols = operator @ cols
    return np.ascontiguousarray(cols.T) if batch else np.asarray(cols)


def apply_columns(operator: sp.csr_matrix, maps: np.ndarray, *, steps: int = 1) -> np.ndarray:
    """``steps`` prediction steps on a batch stored by columns, ``(N, runs)``; returns a new array."""
    out = np.asarray(maps, dtype=float)
    for _ in range(steps):  # loop over steps, each one sparse product over all cells and runs
        out = operator @ out
    return out


def _step_count(ratio: float) -> int:
    # the small slack keeps t = k * period from landing one step short through rounding
    return math.floor(ratio + 1e-9)


def _square_mask(free: np.ndarray) -> np.ndarray:
    mask = np.asarray(free)
    if mask.ndim != 2 or mask.shape[0] != mask.shape[1] or mask.dtype != np.bool_:
        raise MapError(f"free mask must be a square bool (n, n) array, got {mask.dtype} {mask.shape}")
    return mask
