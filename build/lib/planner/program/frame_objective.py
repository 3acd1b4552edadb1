"""J of a replan as the map sees it: the chance the target is still undetected after the remaining frames.

The planner's J (``planner.objective``, thesis eq. 4.17) is
``sum_j f_j exp(-dt sum_k r_kj)``: a detection *rate* r, and a target that
stays where the prior put it. The live map that replans are computed on
(``estimator.map``, ``planner.replanning.searchmap``) models the camera frame by frame
instead, with ``p_D = r`` per frame (thesis figure 4.1), and a moving target
that random-walks between frames (eq. 4.11). On a moving target the two
disagree: J counts a cell swept once as still worth ``exp(-dt r)`` of its
mass, and never refills the cells behind the vehicle. :class:`FrameMissObjective`
is the map's own forecast over the frames ``k = 1 .. K - 1`` of the horizon
(frame 0, the switch, is already in the map)::

    u_0 = f,  u_k = (1 - p_D(k)) * A^{s_k} u_{k-1},  J = sum_j u_{K-1}(j)

with ``A`` the map's prediction operator (``estimator.motion``) and ``s_k`` its steps due between
frames ``k - 1`` and ``k`` (none for a fixed target, when J is
``sum_j f_j prod_k (1 - p_D(k, j))``). The gradient is the adjoint recursion
``lambda_{k-1} = A^{s_k T} ((1 - p_D(k)) * lambda_k)`` from ``lambda_{K-1} = 1``;
``dJ / dr_kj = -lambda_k(j) (A^{s_k} u_{k-1})(j)`` then flows to the curve
through the same pose/cell partials as J.

Shapes: ``f`` and ``u_k`` ``(N,)`` over every grid node; ``p_D = r`` (the
correction's constant ``p_detect`` override is not modelled here).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from estimator.motion import neighbour_table
from planner.program.objective import DetectionObjective, ObjectiveValue, chain_to_control_points


@functools.lru_cache(maxsize=8)
def _walk_tables(free_bytes: bytes, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gather tables of the random walk on a free mask ``(n, n)``: neighbours ``(9, N)`` and ``1 / count`` ``(N,)``.

    Cached: every replan of a mission walks on the same mask.
    """
    free = np.frombuffer(free_bytes, dtype=bool).reshape(n, n)
    nbr, count = neighbour_table(free)
    padded = np.ascontiguousarray(np.where(nbr >= 0, nbr, nbr.shape[0]).T)  # -1 (no move) reads a trailing 0
    inv_count = np.where(count > 0, 1.0 / np.maximum(count, 1), 0.0)
    padded.setflags(write=False)
    inv_count.setflags(write=False)
    return padded, inv_count


R_MAX = 1.0 - 1e-12  # p_D = r = 1 (the footprint's sweet spot) would make the fixed-target product's gradient 0 / 0


@dataclass(frozen=True)
class FrameMissObjective(DetectionObjective):
    """Miss probability after the frames of a horizon on a map ``weights (c,)`` over ``cells_xy (c, 2)``.

    ``steps (K,)``: prediction steps due just before each frame (``steps[0]``
    unused); ``free (n, n)`` bool: the free cells of ``grid`` the target
    random-walks on (then ``weights`` is the whole map, ``(N,)``), or None for
    a fixed target (any cells, e.g. only those with mass). ``terminal (c,)``:
    J is ``terminal . u_{K-1}`` (the miss probability of a fixed plan flown
    after the horizon, from :meth:`miss_weights_of_poses`; None: 1).
    """

    steps: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    free: np.ndarray | None = field(default=None, repr=False)
    terminal: np.ndarray | None = field(default=None, repr=False)  # (c,) what a miss at the end is worth (None: 1)
    _walk: tuple[np.ndarray, np.ndarray] | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.steps.shape != (self.time_samples,):
            raise ValueError(f"steps must be ({self.time_samples},), got {self.steps.shape}")
        if self.free is None and np.any(self.steps[1:] > 0):
            raise ValueError("prediction steps need the free cells the target walks on")
        if self.free is not None:
            if self.grid is None or len(self.weights) != self.grid.size:
                raise ValueError("a moving target's frame objective needs weights on every node of its grid")
            free = np.asarray(self.free, dtype=bool)
            object.__setattr__(self, "_walk", _walk_tables(free.tobytes(), free.shape[0]))

    def value(self, cpts: np.ndarray, duration_s: float) -> float:
        i, j, r, *_ = self.rates(cpts)
        return self._value_and_dr(i, j, r, with_grad=False)[0]

    def value_of_poses(self, poses_xy: np.ndarray, psi: np.ndarray, duration_s: float) -> float:
        """J for a sampled path: poses ``(K, 2)`` and headings ``(K,)`` at the K frames of the horizon."""
        i, j, r = self.pose_rates(poses_xy, psi)
        return self._value_and_dr(i, j, r, with_grad=False)[0]

    def miss_weights_of_poses(self, poses_xy: np.ndarray, psi: np.ndarray) -> np.ndarray:
        """``dJ / d weights`` ``(c,)`` of a sampled path: J is linear in the map, ``J = c . weights``.

        For a fixed path flown after a replan's horizon, ``c_j`` is the chance
        that a target in cell j at the path's first frame is missed to its end.
        """
        i, j, r = self.pose_rates(poses_xy, psi)
        end = np.ones(len(self.weights)) if self.terminal is None else self.terminal
        if self.free is None:
            q = np.where(i > 0, np.minimum(r, R_MAX), 0.0)
            return end * np.exp(np.bincount(j, weights=np.log1p(-q), minlength=len(self.weights)))
        return self._moving(i, j, r, with_grad=True)[2]

    def evaluate(self, cpts: np.ndarray, duration_s: float) -> ObjectiveValue:
        """J, dJ/dP ``(n + 1, 2)`` and dJ/dt_f (0: a replan's horizon is fixed)."""
        i, j, r, rx, ry, rpsi, vel, speed2 = self.rates(cpts)
        value, w = self._value_and_dr(i, j, r, with_grad=True)
        return ObjectiveValue(value, chain_to_control_points(self._bases_t, i, w, rx, ry, rpsi, vel, speed2), 0.0)

    def _value_and_dr(self, i: np.ndarray, j: np.ndarray, r: np.ndarray, *, with_grad: bool) -> tuple[float, np.ndarray]:
        """J and dJ/dr per pose/cell pair ``(p,)`` (zeros without ``with_grad``); frame 0 does not count."""
        later = i > 0
        if self.free is None:  # a fixed target: J = sum_j f_j prod_k (1 - r_kj), all pairs at once
            q = np.where(later, np.minimum(r, R_MAX), 0.0)
            log_miss = np.bincount(j, weights=np.log1p(-q), minlength=len(self.weights))
            end = 1.0 if self.terminal is None else self.terminal
            miss = self.weights * end * np.exp(log_miss)
            w = -miss[j] / (1.0 - q) * later if with_grad else np.zeros(i.size)
            return float(miss.sum()), w
        return self._moving(i, j, r, with_grad=with_grad)[:2]

    def _moving(self, i: np.ndarray, j: np.ndarray, r: np.ndarray, *, with_grad: bool) -> tuple[float, np.ndarray, np.ndarray]:
        """J, dJ/dr per pair and dJ/d(weights) ``lambda_0`` (the last two zeros without ``with_grad``)."""
        k_s, size = self.time_samples, len(self.weights)
        factors = np.ones((k_s, size))
        factors[i, j] = 1.0 - r  # one pair per (frame, cell)
        before = np.empty((k_s, size))  # the predicted map just before each frame's factors
        u = np.asarray(self.weights, dtype=float)
        for k in range(1, k_s):  # frame by frame: the map's predict-then-correct order
            for _ in range(int(self.steps[k])):
                u = self._step(u)
            before[k] = u
            u = u * factors[k]
        end = np.ones(size) if self.terminal is None else self.terminal
        if not with_grad:
            return float(end @ u), np.zeros(i.size), np.zeros(size)
        lam = np.empty((k_s, size))  # lambda_k = dJ / du_k
        lam_k = end.copy()
        for k in range(k_s - 1, 0, -1):  # the adjoint recursion, back from lambda_{K-1} = 1
            lam[k] = lam_k
            lam_k = lam_k * factors[k]
            for _ in range(int(self.steps[k])):
                lam_k = self._step_adjoint(lam_k)
        w = np.where(i > 0, -lam[i, j] * before[i, j], 0.0)
        return float(end @ u), w, lam_k

    def _step(self, u: np.ndarray) -> np.ndarray:
        """``A u``: every free cell shares its mass equally with its free 3x3 neighbours (eq. 4.11, ``estimator.motion``).

        The neighbour relation is symmetric, so ``(A u)_l = sum_{j ~ l} u_j / count_j``: a gather, not a sparse product.
        """
        nbr, inv_count = self._walk_tables()
        return np.append(u * inv_count, 0.0)[nbr].sum(axis=0)

    def _step_adjoint(self, lam: np.ndarray) -> np.ndarray:
        """``A^T lam``: ``(A^T lam)_j = sum_{l ~ j} lam_l / count_j``."""
        nbr, inv_count = self._walk_tables()
        return np.append(lam, 0.0)[nbr].sum(axis=0) * inv_count

    def _walk_tables(self) -> tuple[np.ndarray, np.ndarray]:
        """The neighbour tables of the random walk; __post_init__ refuses steps without them."""
        if self._walk is None:
            raise ValueError("prediction steps need the free cells the target walks on")
        return self._walk
