"""Objectives of the control points, with analytic vectorised gradients.

Detection (DESIGN.md "Objective", thesis eq. 4.17 and 5.1 without the slip):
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

import numpy as np

from estimator.grid import Grid
from estimator.obstacles import Obstacles
from estimator.sensor import SensorModel
from planner import bernstein


@dataclass(frozen=True)
class ObjectiveValue:
    value: float
    grad_cpts: np.ndarray  # (n + 1, 2)
    grad_duration: float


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
    basis: np.ndarray = field(init=False, repr=False)
    dbasis: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        n, k = self.degree, self.time_samples
        s = np.linspace(0.0, 1.0, k)
        object.__setattr__(self, "basis", bernstein.basis_matrix(n, s))
        # velocity per unit s: basis of degree n - 1 times the derivative matrix
        object.__setattr__(self, "dbasis", bernstein.basis_matrix(n - 1, s) @ bernstein.derivative_matrix(n))

    def rates(self, cpts: np.ndarray) -> tuple[np.ndarray, ...]:
        """Pose/cell pairs in view: ``(i, j, r, dr_dux, dr_duy, dr_dpsi)`` plus poses and headings."""
        u = self.basis @ cpts
        vel = self.dbasis @ cpts
        speed2 = np.einsum("kd,kd->k", vel, vel)
        psi = np.arctan2(vel[:, 1], vel[:, 0])
        if self.start_psi_rad is not None and speed2[0] < 1e-18:
            psi[0] = self.start_psi_rad
        if self.virtual_radius_m is not None:
            # centred on the middle of the camera's range ring, ahead of the vehicle
            look = 0.5 * (self.sensor.range_min_m + self.sensor.range_max_m)
            ahead = np.stack([np.cos(psi), np.sin(psi)], axis=1)
            i, j, r, rx, ry = _virtual_rate(u + look * ahead, self.cells_xy, self.virtual_radius_m)
            # weak rate: total exposure stays O(1), so J is not saturated and pulls towards mass
            gain = 1.0 / self.time_samples
            r, rx, ry = r * gain, rx * gain, ry * gain
            rpsi = look * (-rx * ahead[i, 1] + ry * ahead[i, 0])
        else:
            if self.grid is not None:
                i, j, r, rx, ry, rpsi = self.sensor.rate_entries_on_grid(self.grid, u, psi, with_grad=True)
            else:
                i, j, r, rx, ry, rpsi = self.sensor.rate_entries(u, psi, self.cells_xy, with_grad=True)
            if not self.obstacles.empty and i.size:
                seen = ~self.obstacles.blocks_pairs(u[i], self.cells_xy[j])
                r, rx, ry, rpsi = r * seen, rx * seen, ry * seen, rpsi * seen
        return i, j, r, rx, ry, rpsi, vel, speed2

    def value(self, cpts: np.ndarray, duration_s: float) -> float:
        i, j, r, *_ = self.rates(cpts)
        dt = duration_s / (self.time_samples - 1)
        exposure = dt * np.bincount(j, weights=r, minlength=len(self.weights))
        return float(self.weights @ np.exp(-exposure))

    def value_of_poses(self, poses_xy: np.ndarray, psi: np.ndarray, duration_s: float) -> float:
        """J for any sampled path: poses ``(K, 2)`` and headings ``(K,)`` at the K time samples."""
        if self.grid is not None:
            i, j, r = self.sensor.rate_entries_on_grid(self.grid, poses_xy, psi)
        else:
            i, j, r = self.sensor.rate_entries(poses_xy, psi, self.cells_xy)
        if not self.obstacles.empty and i.size:
            r = r * ~self.obstacles.blocks_pairs(poses_xy[i], self.cells_xy[j])
        dt = duration_s / (len(poses_xy) - 1)
        exposure = dt * np.bincount(j, weights=r, minlength=len(self.weights))
        return float(self.weights @ np.exp(-exposure))

    def evaluate(self, cpts: np.ndarray, duration_s: float) -> ObjectiveValue:
        """J, dJ/dP ``(n + 1, 2)`` and dJ/dt_f."""
        i, j, r, rx, ry, rpsi, vel, speed2 = self.rates(cpts)
        k = self.time_samples
        dt = duration_s / (k - 1)
        exposure = dt * np.bincount(j, weights=r, minlength=len(self.weights))
        miss = self.weights * np.exp(-exposure)  # f_j e^{-S_j}
        value = float(miss.sum())
        w = -miss[j] * dt  # dJ/dr for every pair
        g_u = np.stack([np.bincount(i, weights=w * rx, minlength=k), np.bincount(i, weights=w * ry, minlength=k)], axis=1)
        g_psi = np.bincount(i, weights=w * rpsi, minlength=k)
        safe = np.where(speed2 > 1e-18, speed2, np.inf)
        g_vel = g_psi[:, None] * np.stack([-vel[:, 1], vel[:, 0]], axis=1) / safe[:, None]
        grad = self.basis.T @ g_u + self.dbasis.T @ g_vel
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
    basis: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "basis", bernstein.basis_matrix(self.degree, np.linspace(0.0, 1.0, self.samples)))

    def value(self, cpts: np.ndarray, duration_s: float) -> float:
        pts = self.basis @ cpts
        return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())

    def evaluate(self, cpts: np.ndarray, duration_s: float) -> ObjectiveValue:
        pts = self.basis @ cpts
        seg = np.diff(pts, axis=0)
        length = np.linalg.norm(seg, axis=1)
        unit = seg / np.maximum(length, 1e-12)[:, None]
        g_pts = np.zeros_like(pts)
        g_pts[1:] += unit
        g_pts[:-1] -= unit
        return ObjectiveValue(float(length.sum()), self.basis.T @ g_pts, 0.0)


@dataclass(frozen=True)
class NoObjective:
    """Any feasible plan: a constant objective."""

    degree: int

    def value(self, cpts: np.ndarray, duration_s: float) -> float:
        return 0.0

    def evaluate(self, cpts: np.ndarray, duration_s: float) -> ObjectiveValue:
        return ObjectiveValue(0.0, np.zeros_like(cpts), 0.0)
