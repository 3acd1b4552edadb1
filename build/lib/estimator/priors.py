"""Prior target maps (thesis section 3.2, appendix A; docs/formats.md#mission-file-v1 ``target``).

Every function returns a new ``(n, n)`` float map (y rows) that is zero on
obstacle nodes (``free`` False), non-negative and sums to 1. Bad input raises
PriorError naming the argument and the reason.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from estimator.errors import EstimatorError, PriorError
from estimator.grid import Grid


def known(grid: Grid, free: np.ndarray, *, position_m: Sequence[float]) -> np.ndarray:
    """Scenario 1 (thesis 3.2.1): all mass on the node nearest ``position_m`` ``[x, y]`` metres."""
    mask = _mask(grid, free)
    pos = _pair(position_m, "position_m")
    j = int(grid.cell_index(pos))
    if j < 0:
        raise PriorError(
            f"known target position_m {pos.tolist()} is outside the area "
            f"[{grid.x_min_m}, {grid.x_max_m}] x [{grid.y_min_m}, {grid.y_max_m}]"
        )
    if not mask.ravel()[j]:
        raise PriorError(f"known target position_m {pos.tolist()} is inside an obstacle")
    out = np.zeros(grid.size)
    out[j] = 1.0
    return out.reshape(grid.shape)


def beta(
    grid: Grid,
    free: np.ndarray,
    *,
    center_m: Sequence[float],
    extent_m: Sequence[float],
    alpha: float,
) -> np.ndarray:
    """Scenario 2 (eq. 3.18-3.19 with beta == alpha): symmetric Beta on a rectangle.

    The rectangle has sides ``extent_m`` ``[D_x, D_y]`` metres centred on
    ``center_m``; per axis ``f(x) = (x - x0)^(alpha-1) (D - (x - x0))^(alpha-1)``
    with ``x0 = center - D / 2``, zero outside the rectangle. ``alpha >= 1``
    (1 gives a uniform rectangle). Normalised by the sum over the nodes.

    Note: on the thesis's 41 x 41 grid (alpha 3, 70 m sides at (165, 165)) this
    gives a peak of 1.794e-2. The thesis quotes 3.0899e-2 for its figure 3.6b,
    which is what the exponent 2 (alpha - 1) = 4 would give; eq. 3.19 as
    printed (exponent alpha - 1) is what is implemented here.
    """
    mask = _mask(grid, free)
    center = _pair(center_m, "center_m")
    extent = _pair(extent_m, "extent_m")
    if np.any(extent <= 0.0):
        raise PriorError(f"beta extent_m must be > 0 m on both axes, got {extent.tolist()}")
    a = _number(alpha, "alpha")
    if a < 1.0:
        raise PriorError(f"beta alpha must be >= 1, got {a}")
    fx = _symmetric_beta(grid.xs, center[0] - extent[0] / 2.0, extent[0], a)
    fy = _symmetric_beta(grid.ys, center[1] - extent[1] / 2.0, extent[1], a)
    return _normalise(np.outer(fy, fx), mask, "beta prior")


def beta_area(
    grid: Grid,
    free: np.ndarray,
    *,
    mode_m: Sequence[float],
    alpha: float | Sequence[float],
) -> np.ndarray:
    """Appendix A: Beta over the whole area per axis, with its mode at ``mode_m``.

    On each axis ``u = (x - x_min) / (x_max - x_min)``, density
    ``u^(alpha-1) (1 - u)^(beta-1)``; ``alpha`` (scalar or ``[alpha_x, alpha_y]``,
    each > 1) is given and beta solves the Beta mode
    ``(alpha - 1) / (alpha + beta - 2) = u_mode``, i.e.
    ``beta = 1 + (alpha - 1) (1 - u_mode) / u_mode`` (eq. A.2 prints
    ``alpha + beta - 1``, a slip: docs/maths.md#corrections-to-the-thesis). ``mode_m`` must be strictly inside
    the area. Evaluated in log space so large alpha (the thesis uses 45) is safe.
    """
    mask = _mask(grid, free)
    mode = _pair(mode_m, "mode_m")
    alphas = np.broadcast_to(np.asarray(alpha, dtype=float), (2,)) if np.ndim(alpha) == 0 else (
        _pair(alpha, "alpha")
    )
    if not np.isfinite(alphas).all() or np.any(alphas <= 1.0):
        raise PriorError(f"beta_area alpha must be > 1 on both axes, got {np.asarray(alphas).tolist()}")
    logs = []
    for axis, (nodes, lo, hi) in enumerate(
        ((grid.xs, grid.x_min_m, grid.x_max_m), (grid.ys, grid.y_min_m, grid.y_max_m))
    ):
        u_mode = (mode[axis] - lo) / (hi - lo)
        if not 0.0 < u_mode < 1.0:
            raise PriorError(
                f"beta_area mode_m[{axis}] must be strictly inside ({lo}, {hi}), got {mode[axis]}"
            )
        a = float(alphas[axis])
        b = 1.0 + (a - 1.0) * (1.0 - u_mode) / u_mode
        u = (nodes - lo) / (hi - lo)
        with np.errstate(divide="ignore"):
            log_f = (a - 1.0) * np.log(u) + (b - 1.0) * np.log1p(-u)
        logs.append(log_f - np.max(log_f))
    return _normalise(np.exp(logs[1][:, None] + logs[0][None, :]), mask, "beta_area prior")


def uniform(grid: Grid, free: np.ndarray) -> np.ndarray:
    """Scenario 3 (thesis 3.2.3): ``1 / N_free`` on every free node."""
    mask = _mask(grid, free)
    return _normalise(np.ones(grid.shape), mask, "uniform prior")


def from_values(grid: Grid, free: np.ndarray, *, values: Sequence[float] | np.ndarray) -> np.ndarray:
    """An operator's map: ``values`` row-major (y rows from y_min), ``n * n`` numbers or ``(n, n)``.

    Rejects a wrong size, non-finite or negative entries, and a map whose mass
    is all on obstacle nodes. Obstacle nodes are zeroed, then the map is
    normalised.
    """
    mask = _mask(grid, free)
    try:
        arr = np.array(values, dtype=float)
    except (TypeError, ValueError) as exc:
        raise PriorError(f"grid values must be numbers: {exc}") from None
    if arr.shape not in ((grid.size,), grid.shape):
        raise PriorError(
            f"grid values must have {grid.size} entries ({grid.n} x {grid.n}), got shape {arr.shape}"
        )
    arr = arr.reshape(grid.shape)
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise PriorError(f"grid values must be finite, entry {bad[0]} is {arr.ravel()[bad[0]]}")
    neg = np.flatnonzero(arr < 0.0)
    if neg.size:
        raise PriorError(f"grid values must be >= 0, entry {neg[0]} is {arr.ravel()[neg[0]]}")
    return _normalise(arr, mask, "grid values")


def _symmetric_beta(nodes: np.ndarray, origin: float, extent: float, alpha: float) -> np.ndarray:
    u = (nodes - origin) / extent  # scaled to [0, 1] on the rectangle for range safety
    inside = (u >= 0.0) & (u <= 1.0)
    if alpha == 1.0:
        return inside.astype(float)
    return np.where(inside, np.power(np.clip(u * (1.0 - u), 0.0, None), alpha - 1.0), 0.0)


def _normalise(values: np.ndarray, mask: np.ndarray, what: str) -> np.ndarray:
    masked = np.where(mask, values, 0.0)
    total = float(np.sum(masked))
    if not total > 0.0 or not math.isfinite(total):
        raise PriorError(f"{what} has no mass on free grid nodes (sum after masking is {total})")
    return masked / total


def _mask(grid: Grid, free: np.ndarray) -> np.ndarray:
    try:
        return grid.check_mask(free)
    except EstimatorError as exc:
        raise PriorError(str(exc)) from None


def _pair(value: ArrayLike, name: str) -> np.ndarray:
    """``value`` as a finite ``(2,)`` float array; PriorError naming ``name`` for anything else."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise PriorError(f"{name} must be two numbers [x, y], got {value!r}") from None
    if arr.shape != (2,):
        raise PriorError(f"{name} must be two numbers [x, y], got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise PriorError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def _number(value: float, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise PriorError(f"{name} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise PriorError(f"{name} must be finite, got {value}")
    return float(value)
