"""Objectives of the control points, with analytic vectorised gradients.

Detection (docs/maths.md#objective, thesis eq. 4.17 and 5.1 without the slip):
with time samples ``t_k = k t_f / (K - 1)``, ``dt = t_f / (K - 1)`` and the
normalised prior ``f_j``::

    J = sum_j f_j exp(-dt * sum_k r(x(t_k), psi(t_k), cell_j))

the expected probability that the target is missed by ``t_f``. Only cells
with ``f_j > 0`` enter, and only the pose/cell pairs inside the sensor range
(``SensorModel.rate_entries``), so the cost scales with what the camera can
see, not with the grid. Occlusion by obstacles zeroes pairs (held constant
in the gradient, as the mask is piecewise constant).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from estimator.grid import Grid
from estimator.obstacles import Obstacles
from estimator.sensor import SensorModel, power_and_slope
from planner.curves import bernstein


def chain_to_control_points(bases_t: np.ndarray, i: np.ndarray, w: np.ndarray, rx: np.ndarray, ry: np.ndarray,
                            rpsi: np.ndarray, vel: np.ndarray, speed2: np.ndarray) -> np.ndarray:
    """dJ/dP ``(n + 1, 2)`` from ``w = dJ/dr`` per (pose i, cell) pair and the rate's derivatives
    ``rx, ry`` (position) and ``rpsi`` (heading) at the K samples: dJ/d(pose) in rows ``[0, K)``
    and dJ/d(velocity) (through psi) in rows ``[K, 2K)``, then one product with the bases."""
    k = len(speed2)
    g = np.empty((2 * k, 2))
    g[:k, 0] = np.bincount(i, weights=w * rx, minlength=k)
    g[:k, 1] = np.bincount(i, weights=w * ry, minlength=k)
    g_psi = np.bincount(i, weights=w * rpsi, minlength=k) / np.where(speed2 > 1e-18, speed2, np.inf)
    g[k:, 0] = -g_psi * vel[:, 1]
    g[k:, 1] = g_psi * vel[:, 0]
    return bases_t @ g

@dataclass(frozen=True)
class ObjectiveValue:
    value: float
    grad_cpts: np.ndarray  # (n + 1, 2)
    grad_duration: float


class Objective(Protocol):
    """An objective of the control points ``(n + 1, 2)`` (m) and the duration (s), as the solver uses it."""

    def value(self, cpts: np.ndarray, duration_s: float) -> float: ...

    def evaluate(self, cpts: np.ndarray, duration_s: float) -> ObjectiveValue: ...


@dataclass(frozen=True)
class DetectionObjective:
    """J of the detection model for a degree-n curve; ``cells_xy (c, 2)`` and ``weights (c,)`` hold f_j > 0."""

    degree: int
    time_samples: int
    sensor: SensorModel
    obstacles: Obstacles
    cells_xy: np.ndarray
    weights: np.ndarray
    start_psi_rad: float | None = None
    virtual_radius_m: float | None = None  # ODO: heading-free footprint of this radius instead of the camera
    grid: Grid | None = None  # when cells_xy are all of grid's nodes: use the windowed pair search
    # (positions, velocities) matrices (K, p) of any p control points at the K time samples, for
    # curves other than one BP (a composite plan); by default one degree-n BP on uniform samples
    sample_bases: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)
    basis: np.ndarray = field(init=False, repr=False)
    dbasis: np.ndarray = field(init=False, repr=False)
    _bases_t: np.ndarray = field(init=False, repr=False, compare=False)  # (p, 2K): basis and dbasis stacked, transposed
    _cx: np.ndarray = field(init=False, repr=False, compare=False)  # (c,) contiguous cell x
    _cy: np.ndarray = field(init=False, repr=False, compare=False)  # (c,) contiguous cell y

    def __post_init__(self) -> None:
        n, k = self.degree, self.time_samples
        if self.sample_bases is not None:
            pos, vel = self.sample_bases
            if pos.shape != vel.shape or pos.shape[0] != k:
                raise ValueError(f"sample_bases must be two ({k}, p) matrices, got {pos.shape} and {vel.shape}")
            object.__setattr__(self, "basis", pos)
            object.__setattr__(self, "dbasis", vel)
        else:
            s = np.linspace(0.0, 1.0, k)
            object.__setattr__(self, "basis", bernstein.basis_matrix(n, s))
            # velocity per unit s: basis of degree n - 1 times the derivative matrix
            object.__setattr__(self, "dbasis", bernstein.basis_matrix(n - 1, s) @ bernstein.derivative_matrix(n))
        object.__setattr__(self, "_bases_t", np.concatenate([self.basis, self.dbasis]).T.copy())
        object.__setattr__(self, "_cx", np.ascontiguousarray(self.cells_xy[:, 0]))
        object.__setattr__(self, "_cy", np.ascontiguousarray(self.cells_xy[:, 1]))

    def rates(self, cpts: np.ndarray) -> tuple[np.ndarray, ...]:
        """Pose/cell pairs in view: ``(i, j, r, dr_dux, dr_duy, dr_dpsi)`` plus velocities and speeds squared."""
        u = self.basis @ cpts
        vel = self.dbasis @ cpts
        speed2 = vel[:, 0] * vel[:, 0] + vel[:, 1] * vel[:, 1]
        # unit heading along the velocity; the start heading where the vehicle has not moved yet
        moving = speed2 > 1e-18
        inv = 1.0 / np.sqrt(np.where(moving, speed2, 1.0))
        hx, hy = np.where(moving, vel[:, 0] * inv, 1.0), np.where(moving, vel[:, 1] * inv, 0.0)
        if self.start_psi_rad is not None and not moving[0]:
            hx[0], hy[0] = np.cos(self.start_psi_rad), np.sin(self.start_psi_rad)
        if self.virtual_radius_m is not None:
            # centred on the middle of the camera's range ring, ahead of the vehicle
            look = 0.5 * (self.sensor.range_min_m + self.sensor.range_max_m)
            ahead = np.empty((len(hx), 2))
            ahead[:, 0], ahead[:, 1] = hx, hy
            i, j, r, rx, ry = _virtual_rate(u + look * ahead, self.cells_xy, self.virtual_radius_m)
            # weak rate: total exposure stays O(1), so J is not saturated and pulls towards mass
            gain = 1.0 / self.time_samples
            r, rx, ry = r * gain, rx * gain, ry * gain
            rpsi = look * (-rx * hy[i] + ry * hx[i])
        else:
            i, j, r, rx, ry, rpsi = self._camera_entries(u, hx, hy)
        return i, j, r, rx, ry, rpsi, vel, speed2

    def _camera_entries(self, u: np.ndarray, hx: np.ndarray, hy: np.ndarray) -> tuple[np.ndarray, ...]:
        """The camera's rate and partials on the pairs it sees, occlusion applied (the hot path).

        The same numbers as ``SensorModel.rate_entries`` followed by
        ``Obstacles.blocks_pairs`` (a test holds them equal), in fewer array
        operations: the bearing comes from the heading vector directly, and
        only pairs with ``r > 0`` are kept (and tested for occlusion).
        """
        sen = self.sensor
        if self.grid is not None:  # every grid node: the sensor's windowed pair search
            i, j = sen.grid_pairs(self.grid, u)
            dx = self._cx[j] - u[i, 0]
            dy = self._cy[j] - u[i, 1]
            d2 = dx * dx + dy * dy
        else:
            dx = self._cx[None, :] - u[:, 0:1]
            dy = self._cy[None, :] - u[:, 1:2]
            d2 = dx * dx + dy * dy
            near = d2 <= sen.range_max_m * sen.range_max_m
            if sen.range_min_m > 0.0:
                near &= d2 >= sen.range_min_m * sen.range_min_m
            i, j = np.nonzero(near)
            dx, dy, d2 = dx[near], dy[near], d2[near]
        hxi, hyi = hx[i], hy[i]
        eta = np.arctan2(hxi * dy - hyi * dx, hxi * dx + hyi * dy)  # 0 at d == 0, as the sensor model
        d = np.sqrt(d2)
        half_fov, span = 0.5 * sen.fov_rad, sen.range_max_m - sen.range_min_m
        a = eta * (1.0 / half_fov)
        b = (2.0 * d - (sen.range_min_m + sen.range_max_m)) * (1.0 / span)
        base_a = np.maximum(1.0 - a * a, 0.0)
        base_b = np.maximum(1.0 - b * b, 0.0)
        k = sen.shape_alpha - 1.0
        fa, dfa = power_and_slope(base_a, k)
        fb, dfb = power_and_slope(base_b, k)
        r = fa * fb
        keep = r > 0.0
        if not keep.all():
            i, j, r, dx, dy, d2, d, a, b, fa, fb, dfa, dfb = (
                x[keep] for x in (i, j, r, dx, dy, d2, d, a, b, fa, fb, dfa, dfb)
            )
        dfa_deta = dfa * (-2.0 / half_fov) * a
        dfb_dd = dfb * (-4.0 / span) * b
        inv_d2 = 1.0 / np.where(d2 > 0.0, d2, 1.0)
        inv_d = np.sqrt(inv_d2)
        ga = fb * dfa_deta * inv_d2  # (d eta / du) = (dy, -dx) / d^2
        gb = fa * dfb_dd * inv_d  # (d d / du) = -(dx, dy) / d
        rx = ga * dy - gb * dx
        ry = -ga * dx - gb * dy
        rpsi = -fb * dfa_deta
        if not self.obstacles.empty and i.size:
            seen = ~self.obstacles.blocks_pairs(u[i], self.cells_xy[j])
            r, rx, ry, rpsi = r * seen, rx * seen, ry * seen, rpsi * seen
        return i, j, r, rx, ry, rpsi

    def value(self, cpts: np.ndarray, duration_s: float) -> float:
        i, j, r, *_ = self.rates(cpts)
        dt = duration_s / (self.time_samples - 1)
        exposure = dt * np.bincount(j, weights=r, minlength=len(self.weights))
        return float(self.weights @ np.exp(-exposure))

    def pose_rates(self, poses_xy: np.ndarray, psi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Detection rates ``(pose i, cell j, rate r)`` of sampled poses ``(K, 2)`` with headings
        ``(K,)``, zero where an obstacle blocks the line of sight."""
        if self.grid is not None:
            i, j, r = self.sensor.rate_entries_on_grid(self.grid, poses_xy, psi)
        else:
            i, j, r = self.sensor.rate_entries(poses_xy, psi, self.cells_xy)
        if not self.obstacles.empty and i.size:
            r = r * ~self.obstacles.blocks_pairs(poses_xy[i], self.cells_xy[j])
        return i, j, r

    def value_of_poses(self, poses_xy: np.ndarray, psi: np.ndarray, duration_s: float) -> float:
        """J for any sampled path: poses ``(K, 2)`` and headings ``(K,)`` at the K time samples."""
        _i, j, r = self.pose_rates(poses_xy, psi)
        dt = duration_s / (len(poses_xy) - 1)
        exposure = dt * np.bincount(j, weights=r, minlength=len(self.weights))
        return float(self.weights @ np.exp(-exposure))

    def evaluate(self, cpts: np.ndarray, duration_s: float) -> ObjectiveValue:
        """J, dJ/dP ``(n + 1, 2)`` (or ``(p, 2)`` with ``sample_bases``) and dJ/dt_f."""
        i, j, r, rx, ry, rpsi, vel, speed2 = self.rates(cpts)
        k = self.time_samples
        dt = duration_s / (k - 1)
        exposure = dt * np.bincount(j, weights=r, minlength=len(self.weights))
        miss = self.weights * np.exp(-exposure)  # f_j e^{-S_j}
        value = float(miss.sum())
        w = -miss[j] * dt  # dJ/dr for every pair
        grad = chain_to_control_points(self._bases_t, i, w, rx, ry, rpsi, vel, speed2)
        grad_tf = float(-(miss * exposure).sum() / duration_s)
        return ObjectiveValue(value, grad, grad_tf)


def _virtual_rate(u: np.ndarray, cells: np.ndarray, radius: float) -> tuple[np.ndarray, ...]:
    """Heading-free footprint ``(1 - (d / R)^2)^2`` for the detection-first stage (thesis FOV_ODO)."""
    diff = cells[None, :, :] - u[:, None, :]
    d2 = np.einsum("kcd,kcd->kc", diff, diff)
    i, j = np.nonzero(d2 < radius * radius)
    base = 1.0 - d2[i, j] / radius**2
    r = base * base
    # dr/du = 2 base * (2 (c - u) / R^2)
    coef = 4.0 * base / radius**2
    return i, j, r, coef * diff[i, j, 0], coef * diff[i, j, 1]


@dataclass(frozen=True)
class LengthObjective:
    """Path length in metres, from ``samples`` points of the curve (the thesis's obstacle runs, section 5.3.1)."""

    degree: int
    samples: int = 101
    basis: np.ndarray = field(init=False, repr=False)  # (samples - 1, n + 1): chords between the samples

    def __post_init__(self) -> None:
        chords = np.diff(bernstein.basis_matrix(self.degree, np.linspace(0.0, 1.0, self.samples)), axis=0)
        object.__setattr__(self, "basis", chords)

    def value(self, cpts: np.ndarray, duration_s: float) -> float:
        seg = self.basis @ cpts
        return float(np.sqrt((seg * seg).sum(axis=1)).sum())

    def evaluate(self, cpts: np.ndarray, duration_s: float) -> ObjectiveValue:
        seg = self.basis @ cpts
        length = np.sqrt((seg * seg).sum(axis=1))
        unit = seg / np.maximum(length, 1e-12)[:, None]
        return ObjectiveValue(float(length.sum()), self.basis.T @ unit, 0.0)


@dataclass(frozen=True)
class ProximityObjective:
    """``sum_i |P_i - T_i|^2 / scale^2``: the nearest curve to ``target`` that meets the constraints (a projection)."""

    target: np.ndarray  # (n + 1, 2)
    scale_m: float = 10.0

    @property
    def degree(self) -> int:
        return len(self.target) - 1

    def value(self, cpts: np.ndarray, duration_s: float) -> float:
        return float(((cpts - self.target) ** 2).sum()) / self.scale_m**2

    def evaluate(self, cpts: np.ndarray, duration_s: float) -> ObjectiveValue:
        diff = cpts - self.target
        return ObjectiveValue(float((diff * diff).sum()) / self.scale_m**2, 2.0 * diff / self.scale_m**2, 0.0)


@dataclass(frozen=True)
class NoObjective:
    """Any feasible plan: a constant objective."""

    degree: int

    def value(self, cpts: np.ndarray, duration_s: float) -> float:
        return 0.0

    def evaluate(self, cpts: np.ndarray, duration_s: float) -> ObjectiveValue:
        return ObjectiveValue(0.0, np.zeros_like(cpts), 0.0)
