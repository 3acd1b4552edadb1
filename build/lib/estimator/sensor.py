"""Instantaneous detection rate of the forward-looking camera (thesis eq. 3.14-3.16).

docs/maths.md#sensor-model: with ``eta = wrap(atan2(cy - uy, cx - ux) - psi)`` in
``(-pi, pi]`` and the ground distance ``d = |c - u|``::

    r = (1 - (2 eta / fov)^2)^(alpha - 1) * (1 - ((2 d - dmin - dmax) / (dmax - dmin))^2)^(alpha - 1)

inside ``|eta| <= fov / 2`` and ``dmin <= d <= dmax``, else 0. This is
eq. 3.16 (the product of eq. 3.14 and 3.15 normalised to 1 at the centre of
the field of view) rewritten on the normalised coordinates. Occluded cells
(``visible`` False) get ``r = 0``.

This is the planner's hot path. Every kernel first selects the (pose, cell)
pairs inside the range annulus (a cheap squared-distance test), then evaluates
angles and powers on those pairs only; no Python loop over poses or cells.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from estimator.errors import SensorError
from estimator.grid import Grid


@dataclass(frozen=True)
class SensorModel:
    """Camera footprint: field of view ``fov_rad`` (radians, full angle), range ring
    ``[range_min_m, range_max_m]`` (ground distance, metres), Beta shape
    ``shape_alpha >= 1`` and ``false_alarm_ratio`` in ``[0, 1]`` (p_F = ratio * p_D,
    thesis section 4.1.1)."""

    fov_rad: float
    range_min_m: float
    range_max_m: float
    shape_alpha: float
    false_alarm_ratio: float

    def __post_init__(self) -> None:
        for name in ("fov_rad", "range_min_m", "range_max_m", "shape_alpha", "false_alarm_ratio"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
                raise SensorError(f"sensor {name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise SensorError(f"sensor {name} must be finite, got {value}")
            object.__setattr__(self, name, float(value))
        if not 0.0 < self.fov_rad <= 2.0 * math.pi:
            raise SensorError(f"sensor fov_rad must be in (0, 2 pi], got {self.fov_rad}")
        if self.range_min_m < 0.0:
            raise SensorError(f"sensor range_min_m must be >= 0 m, got {self.range_min_m}")
        if not self.range_max_m > self.range_min_m:
            raise SensorError(
                f"sensor range_max_m must be > range_min_m = {self.range_min_m}, got {self.range_max_m}"
            )
        if self.shape_alpha < 1.0:
            raise SensorError(f"sensor shape_alpha must be >= 1, got {self.shape_alpha}")
        if not 0.0 <= self.false_alarm_ratio <= 1.0:
            raise SensorError(
                f"sensor false_alarm_ratio must be in [0, 1], got {self.false_alarm_ratio}"
            )

    @classmethod
    def from_degrees(
        cls,
        *,
        fov_deg: float,
        range_min_m: float,
        range_max_m: float,
        shape_alpha: float,
        false_alarm_ratio: float,
    ) -> SensorModel:
        """Build from the mission file's ``sensor`` block (field of view in degrees)."""
        if isinstance(fov_deg, bool) or not isinstance(fov_deg, int | float | np.integer | np.floating):
            raise SensorError(f"sensor fov_deg must be a number, got {fov_deg!r}")
        return cls(
            fov_rad=math.radians(fov_deg),
            range_min_m=range_min_m,
            range_max_m=range_max_m,
            shape_alpha=shape_alpha,
            false_alarm_ratio=false_alarm_ratio,
        )

    def pairs_in_range(
        self, vehicle_xy: np.ndarray, cells_xy: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Indices ``(i, j)`` (each ``(p,)``) of the pose/cell pairs with ``dmin <= d <= dmax``.

        A superset of the pairs with ``r > 0``; the cheap prefilter of every kernel.
        """
        u, c = _check_poses(vehicle_xy, None), _check_cells(cells_xy)
        return self._pairs(u, c)

    def rate(
        self,
        vehicle_xy: np.ndarray,
        psi: np.ndarray,
        cells_xy: np.ndarray,
        *,
        visible: np.ndarray | None = None,
    ) -> np.ndarray:
        """Detection rate ``r`` ``(m, c)`` in [0, 1] for poses ``(m, 2)``, ``(m,)`` and cells ``(c, 2)``.

        ``visible`` ``(m, c)`` bool (line of sight, see Obstacles.blocks) zeroes
        occluded pairs. At ``d == 0`` the bearing is undefined: the cell under
        the camera is taken as centred (eta = 0), so r there is the range factor
        alone (0 whenever ``range_min_m > 0`` or ``shape_alpha > 1``).
        """
        u, h, c, vis = self._check(vehicle_xy, psi, cells_xy, visible)
        i, j = self._pairs(u, c)
        out = np.zeros((u.shape[0], c.shape[0]))
        if i.size:
            out[i, j] = self._entries(u[i], h[i], c[j], with_grad=False)[0]
        if vis is not None:
            out *= vis
        return out

    def rate_and_grad(
        self,
        vehicle_xy: np.ndarray,
        psi: np.ndarray,
        cells_xy: np.ndarray,
        *,
        visible: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(r, dr_dux, dr_duy, dr_dpsi)``, each ``(m, c)``: the rate and its analytic partials.

        Derivatives are with respect to the vehicle position (per metre) and
        heading (per radian), with the occlusion mask held constant. Where r is
        not differentiable (``d == 0``, or the edge of the support when
        ``shape_alpha < 2``) the one-sided value 0 is returned; nothing is NaN.
        """
        u, h, c, vis = self._check(vehicle_xy, psi, cells_xy, visible)
        i, j = self._pairs(u, c)
        m, nc = u.shape[0], c.shape[0]
        rate, d_dx, d_dy, d_dpsi = (np.zeros((m, nc)) for _ in range(4))
        outs = (rate, d_dx, d_dy, d_dpsi)
        if i.size:
            for out, val in zip(outs, self._entries(u[i], h[i], c[j], with_grad=True), strict=True):
                out[i, j] = val
        if vis is not None:
            for out in outs:
                out *= vis
        return outs

    def rate_entries(
        self,
        vehicle_xy: np.ndarray,
        psi: np.ndarray,
        cells_xy: np.ndarray,
        *,
        with_grad: bool = False,
    ) -> tuple[np.ndarray, ...]:
        """Sparse form: ``(i, j, r)`` or ``(i, j, r, dr_dux, dr_duy, dr_dpsi)``, each ``(p,)``.

        Only the pose/cell pairs inside the range ring are listed (occlusion not
        applied); ``i`` indexes poses, ``j`` cells. Cheaper than the dense form
        when few cells are in range.
        """
        u, h, c, _ = self._check(vehicle_xy, psi, cells_xy, None)
        i, j = self._pairs(u, c)
        return (i, j, *self._entries(u[i], h[i], c[j], with_grad=with_grad))

    # grid-accelerated forms -------------------------------------------------

    def grid_pairs(self, grid: Grid, vehicle_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Like :meth:`pairs_in_range` for ``grid.cells_xy``, using the grid's regularity.

        Only the window of nodes within ``range_max_m`` of each pose is tested
        (about ``(2 dmax / dx)^2`` candidates per pose instead of ``n^2``);
        the result is identical to ``pairs_in_range(vehicle_xy, grid.cells_xy)``.
        """
        u = _check_poses(vehicle_xy, None)
        wx = math.ceil(self.range_max_m / grid.dx_m + 0.5)
        wy = math.ceil(self.range_max_m / grid.dy_m + 0.5)
        ox, oy = _window(wx, wy)  # (W,) row-major: flat indices increase within a pose
        # clip far-away poses: their window then lies wholly outside the grid, as it should
        cx = np.rint((u[:, 0] - grid.x_min_m) / grid.dx_m)
        cy = np.rint((u[:, 1] - grid.y_min_m) / grid.dy_m)
        cx = np.minimum(np.maximum(cx, -wx - 1), grid.n + wx).astype(np.int64)
        cy = np.minimum(np.maximum(cy, -wy - 1), grid.n + wy).astype(np.int64)
        ix = cx[:, None] + ox[None, :]  # (m, W)
        iy = cy[:, None] + oy[None, :]
        valid = (ix >= 0) & (ix < grid.n) & (iy >= 0) & (iy < grid.n)
        i = np.nonzero(valid)[0]
        ix, iy = ix[valid], iy[valid]
        dx = grid.xs[ix] - u[i, 0]  # the same node coordinates as grid.cells_xy
        dy = grid.ys[iy] - u[i, 1]
        d2 = dx * dx + dy * dy
        keep = d2 <= self.range_max_m * self.range_max_m
        if self.range_min_m > 0.0:
            keep &= d2 >= self.range_min_m * self.range_min_m
        return i[keep], iy[keep] * grid.n + ix[keep]

    def rate_entries_on_grid(
        self, grid: Grid, vehicle_xy: np.ndarray, psi: np.ndarray, *, with_grad: bool = False
    ) -> tuple[np.ndarray, ...]:
        """:meth:`rate_entries` over ``grid.cells_xy``, with the windowed prefilter of :meth:`grid_pairs`."""
        u, h, c, _ = self._check(vehicle_xy, psi, grid.cells_xy, None)
        i, j = self.grid_pairs(grid, u)
        return (i, j, *self._entries(u[i], h[i], c[j], with_grad=with_grad))

    def rate_on_grid(
        self, grid: Grid, vehicle_xy: np.ndarray, psi: np.ndarray, *, visible: np.ndarray | None = None
    ) -> np.ndarray:
        """:meth:`rate` over ``grid.cells_xy`` ``(m, n * n)``, computed on the windowed pairs only."""
        u, h, c, vis = self._check(vehicle_xy, psi, grid.cells_xy, visible)
        i, j = self.grid_pairs(grid, u)
        out = np.zeros((u.shape[0], c.shape[0]))
        out[i, j] = self._entries(u[i], h[i], c[j], with_grad=False)[0]
        return out * vis if vis is not None else out

    def rate_and_grad_on_grid(
        self, grid: Grid, vehicle_xy: np.ndarray, psi: np.ndarray, *, visible: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`rate_and_grad` over ``grid.cells_xy``: four ``(m, n * n)`` arrays."""
        u, h, c, vis = self._check(vehicle_xy, psi, grid.cells_xy, visible)
        i, j = self.grid_pairs(grid, u)
        rate, d_dx, d_dy, d_dpsi = (np.zeros((u.shape[0], c.shape[0])) for _ in range(4))
        outs = (rate, d_dx, d_dy, d_dpsi)
        for out, val in zip(outs, self._entries(u[i], h[i], c[j], with_grad=True), strict=True):
            out[i, j] = val
            if vis is not None:
                out *= vis
        return outs

    # kernels ---------------------------------------------------------------

    def _pairs(self, u: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        dx = c[None, :, 0] - u[:, None, 0]
        dy = c[None, :, 1] - u[:, None, 1]
        d2 = dx * dx + dy * dy
        inside = d2 <= self.range_max_m * self.range_max_m
        if self.range_min_m > 0.0:
            inside &= d2 >= self.range_min_m * self.range_min_m
        i, j = np.nonzero(inside)
        return i, j

    def _entries(
        self, u: np.ndarray, psi: np.ndarray, c: np.ndarray, *, with_grad: bool
    ) -> tuple[np.ndarray, ...]:
        """Rate (and partials) for matched rows ``u (p, 2)``, ``psi (p,)``, ``c (p, 2)``."""
        dx = c[:, 0] - u[:, 0]
        dy = c[:, 1] - u[:, 1]
        d2 = dx * dx + dy * dy
        d = np.sqrt(d2)
        at_zero = d2 == 0.0
        eta = _wrap(np.arctan2(dy, dx) - psi)
        eta[at_zero] = 0.0
        half_fov = 0.5 * self.fov_rad
        span = self.range_max_m - self.range_min_m
        a = eta / half_fov
        b = (2.0 * d - self.range_min_m - self.range_max_m) / span
        in_view = (np.abs(eta) <= half_fov) & (d >= self.range_min_m) & (d <= self.range_max_m)
        base_a = np.where(in_view, np.maximum(1.0 - a * a, 0.0), 0.0)
        base_b = np.where(in_view, np.maximum(1.0 - b * b, 0.0), 0.0)
        k = self.shape_alpha - 1.0
        fa = _power(base_a, k)
        fb = _power(base_b, k)
        r = np.where(in_view, fa * fb, 0.0)
        if not with_grad:
            return (r,)
        # d/d(eta) of base_a^k is k base_a^(k-1) * (-2 a / half_fov); same pattern for d.
        dfa_deta = _dpower(base_a, k) * (-2.0 * a / half_fov)
        dfb_dd = _dpower(base_b, k) * (-2.0 * b * 2.0 / span)
        safe_d2 = np.where(at_zero, 1.0, d2)
        safe_d = np.where(at_zero, 1.0, d)
        # eta = atan2(cy - uy, cx - ux) - psi: d eta/d ux = dy / d^2, d eta/d uy = -dx / d^2.
        deta_dux = dy / safe_d2
        deta_duy = -dx / safe_d2
        dd_dux = -dx / safe_d
        dd_duy = -dy / safe_d
        live = in_view & ~at_zero
        dr_dux = np.where(live, fb * dfa_deta * deta_dux + fa * dfb_dd * dd_dux, 0.0)
        dr_duy = np.where(live, fb * dfa_deta * deta_duy + fa * dfb_dd * dd_duy, 0.0)
        dr_dpsi = np.where(live, -fb * dfa_deta, 0.0)
        return r, dr_dux, dr_duy, dr_dpsi

    def _check(
        self,
        vehicle_xy: np.ndarray,
        psi: np.ndarray,
        cells_xy: np.ndarray,
        visible: np.ndarray | None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        u = _check_poses(vehicle_xy, psi)
        h = np.atleast_1d(np.asarray(psi, dtype=float))
        c = _check_cells(cells_xy)
        if visible is None:
            return u, h, c, None
        vis = np.asarray(visible)
        if vis.shape != (u.shape[0], c.shape[0]) or vis.dtype != np.bool_:
            raise SensorError(
                f"visible must be a bool array of shape {(u.shape[0], c.shape[0])}, "
                f"got {vis.dtype} {vis.shape}"
            )
        return u, h, c, vis


@functools.lru_cache(maxsize=32)
def _window(wx: int, wy: int) -> tuple[np.ndarray, np.ndarray]:
    """Node offsets ``(ox, oy)``, each ``((2 wx + 1) (2 wy + 1),)``, row-major; read-only."""
    gx, gy = np.meshgrid(np.arange(-wx, wx + 1), np.arange(-wy, wy + 1))
    ox, oy = gx.ravel(), gy.ravel()
    ox.setflags(write=False)
    oy.setflags(write=False)
    return ox, oy


def power_and_slope(base: np.ndarray, k: float) -> tuple[np.ndarray, np.ndarray]:
    """``base ** k`` and ``k * base ** (k - 1)`` for ``base >= 0``, as the footprint factors use them.

    For kernels that do not mask the field of view afterwards: ``base == 0``
    is outside the footprint, so with ``k == 0`` the power is 0 there (the
    indicator of ``base > 0``), and the slope is 0 wherever it is infinite.
    """
    power = _power(base, k) if k != 0.0 else (base > 0.0).astype(float)
    return power, _dpower(base, k)


def _power(base: np.ndarray, k: float) -> np.ndarray:
    """``base ** k`` for ``base >= 0``; integer k uses repeated products (much faster)."""
    if k == 0.0:
        return np.ones_like(base)
    if k == int(k) and k <= 8:
        out = base.copy()
        for _ in range(int(k) - 1):  # loop over the exponent, not the samples
            out *= base
        return out
    return np.power(base, k)


def _dpower(base: np.ndarray, k: float) -> np.ndarray:
    """``k * base ** (k - 1)``, with 0 where that is infinite (k < 1 at base == 0)."""
    if k == 0.0:
        return np.zeros_like(base)
    if k >= 1.0:
        return k * _power(base, k - 1.0)
    pos = base > 0.0
    return np.where(pos, k * np.power(np.where(pos, base, 1.0), k - 1.0), 0.0)


def _wrap(angle: np.ndarray) -> np.ndarray:
    """Wrap radians to ``(-pi, pi]``."""
    wrapped = np.mod(angle + np.pi, 2.0 * np.pi) - np.pi
    return np.where(wrapped == -np.pi, np.pi, wrapped)


def _check_poses(vehicle_xy: np.ndarray, psi: np.ndarray | None) -> np.ndarray:
    u = np.asarray(vehicle_xy, dtype=float)
    if u.ndim == 1 and u.shape == (2,):
        u = u[None, :]
    if u.ndim != 2 or u.shape[1] != 2:
        raise SensorError(f"vehicle_xy must have shape (m, 2), got {u.shape}")
    if not np.isfinite(u).all():
        raise SensorError("vehicle_xy must be finite")
    if psi is not None:
        h = np.atleast_1d(np.asarray(psi, dtype=float))
        if h.shape != (u.shape[0],):
            raise SensorError(f"psi must have shape ({u.shape[0]},) to match vehicle_xy, got {h.shape}")
        if not np.isfinite(h).all():
            raise SensorError("psi must be finite")
    return u


def _check_cells(cells_xy: np.ndarray) -> np.ndarray:
    c = np.asarray(cells_xy, dtype=float)
    if c.ndim != 2 or c.shape[1] != 2:
        raise SensorError(f"cells_xy must have shape (c, 2), got {c.shape}")
    return c
