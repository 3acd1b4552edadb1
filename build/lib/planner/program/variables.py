"""Decision variables of the planning problem and their affine map to control points.

The solver works on a vector ``z``; the control points ``P`` ``(n + 1, 2)`` are an
affine function of it, which builds the boundary conditions of eq. 3.10 in
exactly: ``P_0`` is the start; with a start heading, ``P_1 = P_0 + lam * u(psi_0)``
with one scalar ``lam >= 0`` (so the initial direction is the heading for every
iterate, not only at convergence); ``P_n`` is the goal unless the goal is free.
With a free duration the last entry of ``z`` is ``t_f`` in seconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Layout:
    """Affine map ``vec(P) = A @ z[:n_p] + b`` (``vec`` is row-major ``P.ravel()``)."""

    degree: int
    start_m: np.ndarray
    psi0_rad: float | None
    goal_m: np.ndarray | None
    free_duration: bool
    A: np.ndarray = field(init=False, repr=False)
    b: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        n = self.degree
        rows = 2 * (n + 1)
        cols: list[np.ndarray] = []
        b = np.zeros(rows)
        b[0:2] = self.start_m
        first_free = 1
        if self.psi0_rad is not None:
            u = np.array([np.cos(self.psi0_rad), np.sin(self.psi0_rad)])
            col = np.zeros(rows)
            col[2:4] = u
            cols.append(col)
            b[2:4] = self.start_m
            first_free = 2
        last_free = n - 1 if self.goal_m is not None else n
        for i in range(first_free, last_free + 1):
            for d in range(2):
                col = np.zeros(rows)
                col[2 * i + d] = 1.0
                cols.append(col)
        if self.goal_m is not None:
            b[2 * n : 2 * n + 2] = self.goal_m
        a = np.stack(cols, axis=1) if cols else np.zeros((rows, 0))
        a.setflags(write=False)
        b.setflags(write=False)
        object.__setattr__(self, "A", a)
        object.__setattr__(self, "b", b)

    @property
    def n_points_vars(self) -> int:
        return self.A.shape[1]

    @property
    def size(self) -> int:
        return self.n_points_vars + int(self.free_duration)

    @property
    def has_heading(self) -> bool:
        return self.psi0_rad is not None

    def control_points(self, z: np.ndarray) -> np.ndarray:
        """Control points ``(n + 1, 2)`` of the iterate ``z``."""
        return (self.A @ z[: self.n_points_vars] + self.b).reshape(self.degree + 1, 2)

    def duration(self, z: np.ndarray, fixed_s: float) -> float:
        return float(z[-1]) if self.free_duration else fixed_s

    def pack(self, cpts: np.ndarray, duration_s: float | None = None) -> np.ndarray:
        """Least-squares ``z`` for given control points (exact when they obey the layout)."""
        target = np.asarray(cpts, dtype=float).ravel() - self.b
        zp, *_ = np.linalg.lstsq(self.A, target, rcond=None)
        if self.has_heading:
            zp[0] = max(zp[0], 0.0)
        if self.free_duration:
            if duration_s is None:
                raise ValueError("this layout's duration is a variable: pack needs duration_s, got None")
            return np.append(zp, duration_s)
        return zp

    def grad_to_z(self, grad_p: np.ndarray) -> np.ndarray:
        """Chain rule: ``(..., n + 1, 2)`` gradient w.r.t. P to ``(..., n_p)`` w.r.t. z."""
        lead = grad_p.shape[:-2]
        return grad_p.reshape(*lead, -1) @ self.A

    def bounds(self, area: tuple[float, float, float, float] | None, *, tf_range: tuple[float, float] | None) -> list[tuple[float | None, float | None]]:
        """Variable bounds: ``lam >= 0`` (and P_1 inside the area), control points in the area."""
        out: list[tuple[float | None, float | None]] = []
        if self.psi0_rad is not None:
            hi = None
            if area is not None:
                hi = _ray_box_length(self.start_m, self.psi0_rad, area)
            out.append((0.0, hi))
        n_free = (self.n_points_vars - int(self.has_heading)) // 2
        for _ in range(n_free):
            if area is None:
                out.extend([(None, None), (None, None)])
            else:
                out.extend([(area[0], area[1]), (area[2], area[3])])
        if self.free_duration:
            if tf_range is None:
                raise ValueError("a free duration needs tf_range")
            out.append(tf_range)
        return out


def _ray_box_length(p0: np.ndarray, psi: float, area: tuple[float, float, float, float]) -> float:
    """Distance along the heading ray from ``p0`` to the area boundary."""
    u = np.array([np.cos(psi), np.sin(psi)])
    lengths = []
    for d, (lo, hi) in enumerate(((area[0], area[1]), (area[2], area[3]))):
        if u[d] > 1e-12:
            lengths.append((hi - p0[d]) / u[d])
        elif u[d] < -1e-12:
            lengths.append((lo - p0[d]) / u[d])
    return float(max(min(lengths), 0.0)) if lengths else np.inf
