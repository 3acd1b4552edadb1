"""The square search grid (docs/maths.md#grid-and-priors).

``n`` nodes per axis from min to max inclusive; cell ``j = iy * n + ix`` is the
node at ``(xs[ix], ys[iy])``. Values on the grid are ``(n, n)`` arrays with y
rows (see the package docstring).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from estimator.errors import GridError


@dataclass(frozen=True)
class Grid:
    """Grid of ``n x n`` nodes over ``[x_min_m, x_max_m] x [y_min_m, y_max_m]`` metres."""

    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float
    n: int

    def __post_init__(self) -> None:
        if isinstance(self.n, bool) or not isinstance(self.n, int | np.integer):
            raise GridError(f"grid n must be an integer, got {self.n!r}")
        if self.n < 2:
            raise GridError(f"grid needs n >= 2 nodes per axis, got {self.n}")
        for name in ("x_min_m", "x_max_m", "y_min_m", "y_max_m"):
            value = getattr(self, name)
            if not isinstance(value, int | float | np.floating | np.integer) or not math.isfinite(value):
                raise GridError(f"grid {name} must be a finite number, got {value!r}")
        if not self.x_max_m > self.x_min_m:
            raise GridError(f"grid needs x_max_m > x_min_m, got {self.x_max_m} <= {self.x_min_m}")
        if not self.y_max_m > self.y_min_m:
            raise GridError(f"grid needs y_max_m > y_min_m, got {self.y_max_m} <= {self.y_min_m}")
        object.__setattr__(self, "n", int(self.n))

    @property
    def shape(self) -> tuple[int, int]:
        """``(ny, nx) == (n, n)``."""
        return (self.n, self.n)

    @property
    def size(self) -> int:
        """Number of cells ``n * n``."""
        return self.n * self.n

    @property
    def dx_m(self) -> float:
        """Node spacing along x, metres."""
        return (self.x_max_m - self.x_min_m) / (self.n - 1)

    @property
    def dy_m(self) -> float:
        """Node spacing along y, metres."""
        return (self.y_max_m - self.y_min_m) / (self.n - 1)

    @cached_property
    def xs(self) -> np.ndarray:
        """Node x coordinates ``(n,)`` metres, read-only."""
        return _frozen(np.linspace(self.x_min_m, self.x_max_m, self.n))

    @cached_property
    def ys(self) -> np.ndarray:
        """Node y coordinates ``(n,)`` metres, read-only."""
        return _frozen(np.linspace(self.y_min_m, self.y_max_m, self.n))

    @cached_property
    def cells_xy(self) -> np.ndarray:
        """Node positions ``(n * n, 2)`` as ``[x, y]`` metres in flat-index order, read-only."""
        gx, gy = np.meshgrid(self.xs, self.ys)  # (n, n) each, y rows
        return _frozen(np.column_stack([gx.ravel(), gy.ravel()]))

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """True ``(...)`` where the points ``xy (..., 2)`` lie in the closed area (NaN -> False)."""
        pts = _points(xy)
        x, y = pts[..., 0], pts[..., 1]
        return (x >= self.x_min_m) & (x <= self.x_max_m) & (y >= self.y_min_m) & (y <= self.y_max_m)

    def cell_index(self, xy: np.ndarray) -> np.ndarray:
        """Flat index ``(...)`` of the nearest node to each point ``xy (..., 2)``; -1 outside the area.

        Points on the area boundary are inside. Non-finite points get -1.
        """
        pts = _points(xy)
        inside = self.contains(pts)
        safe = np.where(inside[..., None], pts, [self.x_min_m, self.y_min_m])
        ix = np.clip(np.rint((safe[..., 0] - self.x_min_m) / self.dx_m), 0, self.n - 1).astype(np.int64)
        iy = np.clip(np.rint((safe[..., 1] - self.y_min_m) / self.dy_m), 0, self.n - 1).astype(np.int64)
        return np.where(inside, iy * self.n + ix, -1)

    def check_values(self, values: np.ndarray, *, name: str = "values") -> np.ndarray:
        """Return ``values`` as a float ``(n, n)`` array, or raise GridError naming the shape."""
        arr = np.asarray(values, dtype=float)
        if arr.shape != self.shape:
            raise GridError(f"{name} must have shape {self.shape}, got {arr.shape}")
        return arr

    def check_mask(self, mask: np.ndarray, *, name: str = "free mask") -> np.ndarray:
        """Return ``mask`` as a bool ``(n, n)`` array, or raise GridError naming the problem."""
        arr = np.asarray(mask)
        if arr.shape != self.shape:
            raise GridError(f"{name} must have shape {self.shape}, got {arr.shape}")
        if arr.dtype != np.bool_:
            raise GridError(f"{name} must be a bool array, got dtype {arr.dtype}")
        return arr


def _points(xy: np.ndarray) -> np.ndarray:
    pts = np.asarray(xy, dtype=float)
    if pts.ndim == 0 or pts.shape[-1] != 2:
        raise GridError(f"points must have shape (..., 2), got {pts.shape}")
    return pts


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr
