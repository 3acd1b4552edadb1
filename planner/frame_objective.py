"""J of a replan as the map sees it: the chance the target is still undetected after the remaining frames.

The planner's J (``planner.objective``, thesis eq. 4.17) is
``sum_j f_j exp(-dt sum_k r_kj)``: a detection *rate* r, and a target that
stays where the prior put it. The live map that replans are computed on
(``estimator.map``, ``planner.searchmap``) models the camera frame by frame
instead, with ``p_D = r`` per frame (thesis figure 4.1), and a moving target
that random-walks between frames (eq. 4.11). On a moving target the two
disagree: J counts a cell swept once as still worth ``exp(-dt r)`` of its
mass, and never refills the cells behind the vehicle. :class:`FrameMissObjective`
is the map's own forecast over the frames ``k = 1 .. K - 1`` of the horizon
(frame 0, the switch, is already in the map)::

    u_0 = f,  u_k = (1 - p_D(k)) * A^{s_k} u_{k-1},  J = sum_j u_{K-1}(j)

with ``A`` the map's prediction operator and ``s_k`` its steps due between
frames ``k - 1`` and ``k`` (none for a fixed target, when J is
``sum_j f_j prod_k (1 - p_D(k, j))``). The gradient is the adjoint recursion
``lambda_{k-1} = A^{s_k T} ((1 - p_D(k)) * lambda_k)`` from ``lambda_{K-1} = 1``;
``dJ / dr_kj = -lambda_k(j) (A^{s_k} u_{k-1})(j)`` then flows to the curve
through the same pose/cell partials as J.

Shapes: ``f`` and ``u_k`` ``(N,)`` over every grid node; ``p_D = r`` (the
correction's constant ``p_detect`` override is not modelled here).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from planner.objective import DetectionObjective, ObjectiveValue


@dataclass(frozen=True)
class FrameMissObjective(DetectionObjective):
    """Miss probability after the frames of a horizon on a map ``weights (N,)`` over all of ``grid``'s nodes.

    ``steps (K,)``: prediction steps due just before each frame (``steps[0]``
    unused); ``operator``: the map's ``A`` (None: a fixed target).
    """

    steps: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    operator: sp.csr_matrix | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.grid is None or len(self.weights) != self.grid.size:
            raise ValueError("a frame objective needs weights on every node of its grid")
        if self.steps.shape != (self.time_samples,):
            raise ValueError(f"steps must be ({self.time_samples},), got {self.steps.shape}")
        if self.operator is None and np.any(self.steps[1:] > 0):
            raise ValueError("prediction steps need the map's operator")

    def value(self, cpts: np.ndarray, duration_s: float) -> float:
        i, j, r, *_ = self.rates(cpts)
        return float(self._forward(i, j, r)[0].sum())

    def value_of_poses(self, poses_xy: np.ndarray, psi: np.ndarray, duration_s: float) -> float:
        """J for a sampled path: poses ``(K, 2)`` and headings ``(K,)`` at the K frames of the horizon."""
        i, j, r = self.sensor.rate_entries_on_grid(self.grid, poses_xy, psi)
        if not self.obstacles.empty and i.size:
            r = r * ~self.obstacles.blocks_pairs(poses_xy[i], self.cells_xy[j])
        return float(self._forward(i, j, r)[0].sum())

    def evaluate(self, cpts: np.ndarray, duration_s: float) -> ObjectiveValue:
        """J, dJ/dP ``(n + 1, 2)`` and dJ/dt_f (0: a replan's horizon is fixed)."""
        i, j, r, rx, ry, rpsi, vel, speed2 = self.rates(cpts)
        u, before, bounds = self._forward(i, j, r)
        k_s = self.time_samples
        lam = np.ones(len(self.weights))
        w = np.zeros(i.size)  # dJ/dr per pair, in the sorted order of bounds
        order = np.argsort(i, kind="stable")
        for k in range(k_s - 1, 0, -1):  # adjoint recursion, one frame at a time (the map's own order)
            sel = order[bounds[k]:bounds[k + 1]]
            w[sel] = -lam[j[sel]] * before[k][j[sel]]
            lam = lam.copy()
            lam[j[sel]] *= 1.0 - r[sel]
            for _ in range(int(self.steps[k])):
                lam = self.operator.T @ lam
        g = np.empty((2 * k_s, 2))
        g[:k_s, 0] = np.bincount(i, weights=w * rx, minlength=k_s)
        g[:k_s, 1] = np.bincount(i, weights=w * ry, minlength=k_s)
        g_psi = np.bincount(i, weights=w * rpsi, minlength=k_s) / np.where(speed2 > 1e-18, speed2, np.inf)
        g[k_s:, 0] = -g_psi * vel[:, 1]
        g[k_s:, 1] = g_psi * vel[:, 0]
        return ObjectiveValue(float(u.sum()), self._bases_t @ g, 0.0)

    def _forward(self, i: np.ndarray, j: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, list, np.ndarray]:
        """``u_{K-1}``, the predicted maps just before each frame's factors, and the pair bounds per frame."""
        k_s = self.time_samples
        order = np.argsort(i, kind="stable")
        bounds = np.searchsorted(i[order], np.arange(k_s + 1))
        u = np.asarray(self.weights, dtype=float).copy()
        before: list = [None] * k_s
        for k in range(1, k_s):  # frame by frame: the map's predict-then-correct order
            for _ in range(int(self.steps[k])):
                u = self.operator @ u
            before[k] = u
            sel = order[bounds[k]:bounds[k + 1]]
            u = u.copy()
            u[j[sel]] *= 1.0 - r[sel]
        return u, before, bounds
