"""Composite plans: ``S`` Bernstein segments of degree ``n`` joined C2, as one nonlinear program.

Segment ``k`` flies ``[T_0 + ... + T_{k-1}, T_0 + ... + T_k]`` with control points
``P^k`` ``(n + 1, 2)``. With ``r = T_{k+1} / T_k`` the joins are continuous in
position, velocity and acceleration exactly when

    Q_0 = P_n
    Q_1 = P_n + r (P_n - P_{n-1})
    Q_2 = 2 Q_1 - Q_0 + r^2 (P_n - 2 P_{n-1} + P_{n-2})

(``Q = P^{k+1}``; eq. 2.9 once and twice). These are linear in ``P^k``, so, as
for a single curve (:mod:`planner.program.variables`), the stacked control points are an
affine function ``vec(P) = A z + b`` of the solver's variables and every
iterate is C2: the free variables are ``P_3 .. P_n`` of every segment after
the first (the join points ``P_n`` among them), and the first segment's as in
the single-curve layout. The segment durations are fixed fractions of ``t_f``
here; :mod:`planner.planning.composite_times` makes them variables too.

Each segment is certified on its own by :func:`planner.curves.certify.certify`, exactly
as a single curve is; the plan's bounds are the worst over its segments.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from planner.curves import bernstein
from planner.curves.certify import Bounds, certify_pieces
from planner.program.constraints import Clearance, Dynamics, FixedDurationRows
from planner.program.objective import Objective, ObjectiveValue
from planner.program.variables import _ray_box_length


@dataclass(frozen=True)
class CompositeLayout:
    """Affine map ``vec(P) = A @ z + b`` of ``segments`` C2-joined degree-``degree`` segments.

    ``P`` is the stacked ``(segments (degree + 1), 2)`` control points, row-major.
    """

    degree: int
    fractions: tuple[float, ...]  # segment durations as fractions of t_f, summing to 1
    start_m: np.ndarray
    psi0_rad: float | None
    goal_m: np.ndarray | None
    free_duration: bool = False
    A: np.ndarray = field(init=False, repr=False)
    b: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        n, segs = self.degree, len(self.fractions)
        if n < 3:
            raise ValueError(f"C2 joins need segments of degree >= 3, got {n}")
        if self.free_duration:
            raise ValueError("a composite plan has a fixed duration (segments > 1 with a free duration)")
        if self.psi0_rad is not None and n < 4 and segs > 1:
            raise ValueError("a start heading with C2 joins needs segments of degree >= 4")
        pts: list[tuple[np.ndarray, np.ndarray]] = []  # per control point: ((2, nz) coefficients, (2,) constant)
        cols = 0

        def new_point() -> tuple[np.ndarray, np.ndarray]:
            nonlocal cols
            coef = np.zeros((2, cols + 2))
            coef[0, cols], coef[1, cols + 1] = 1.0, 1.0
            cols += 2
            return coef, np.zeros(2)

        start = np.asarray(self.start_m, dtype=float)
        pts.append((np.zeros((2, 0)), start.copy()))
        if self.psi0_rad is not None:
            u = np.array([math.cos(self.psi0_rad), math.sin(self.psi0_rad)])
            cols = 1
            pts.append((u[:, None].copy(), start.copy()))
        last = segs * (n + 1) - 1
        for k in range(segs):
            base = k * (n + 1)
            if k > 0:
                r = self.fractions[k] / self.fractions[k - 1]
                p = [pts[base - 1 - i] for i in range(3)]  # P_n, P_{n-1}, P_{n-2} of segment k - 1
                q0 = p[0]
                q1 = _lin((1 + r, p[0]), (-r, p[1]))
                q2 = _lin((2.0, q1), (-1.0, q0), (r * r, p[0]), (-2 * r * r, p[1]), (r * r, p[2]))
                pts += [q0, q1, q2]
            while len(pts) < base + n + 1:
                if len(pts) == last and self.goal_m is not None:
                    pts.append((np.zeros((2, 0)), np.asarray(self.goal_m, dtype=float).copy()))
                else:
                    pts.append(new_point())
        a = np.zeros((2 * len(pts), cols))
        b = np.zeros(2 * len(pts))
        for i, (coef, const) in enumerate(pts):
            a[2 * i: 2 * i + 2, : coef.shape[1]] = coef
            b[2 * i: 2 * i + 2] = const
        a.setflags(write=False)
        b.setflags(write=False)
        object.__setattr__(self, "A", a)
        object.__setattr__(self, "b", b)

    @property
    def segments(self) -> int:
        return len(self.fractions)

    @property
    def joined_rows(self) -> np.ndarray:
        """Rows of ``vec(P)`` of the points a join fixes (``Q_1``, ``Q_2`` after each join): no variable bounds them."""
        n1 = self.degree + 1
        points = [k * n1 + i for k in range(1, self.segments) for i in (1, 2)]
        return np.array([2 * p + d for p in points for d in (0, 1)], dtype=int)

    @property
    def n_points_vars(self) -> int:
        return self.A.shape[1]

    @property
    def size(self) -> int:
        return self.n_points_vars

    @property
    def has_heading(self) -> bool:
        return self.psi0_rad is not None

    def durations(self, duration_s: float) -> np.ndarray:
        return np.asarray(self.fractions) * duration_s

    def segment_rows(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """``(A_k, b_k)``: the affine map of segment ``k``'s own control points."""
        rows = slice(2 * k * (self.degree + 1), 2 * (k + 1) * (self.degree + 1))
        return self.A[rows], self.b[rows]

    def control_points(self, z: np.ndarray) -> np.ndarray:
        """Stacked control points ``(segments (n + 1), 2)``."""
        return (self.A @ z[: self.n_points_vars] + self.b).reshape(-1, 2)

    def split_segments(self, cpts: np.ndarray) -> list[np.ndarray]:
        return list(cpts.reshape(self.segments, self.degree + 1, 2))

    def duration(self, z: np.ndarray, fixed_s: float) -> float:
        return fixed_s

    def pack(self, cpts: np.ndarray, duration_s: float | None = None) -> np.ndarray:
        """Least-squares ``z`` for stacked control points (exact when they are C2 and obey the layout)."""
        zp, *_ = np.linalg.lstsq(self.A, np.asarray(cpts, dtype=float).ravel() - self.b, rcond=None)
        if self.has_heading:
            zp[0] = max(zp[0], 0.0)
        return zp

    def grad_to_z(self, grad_p: np.ndarray) -> np.ndarray:
        lead = grad_p.shape[:-2]
        return grad_p.reshape(*lead, -1) @ self.A

    def bounds(self, area: tuple[float, float, float, float] | None, *, tf_range: tuple[float, float] | None = None) -> list[tuple[float | None, float | None]] | None:
        """Variable bounds: ``lam >= 0`` and the free points inside the area.

        The points fixed by a join (``Q_1``, ``Q_2``) are kept inside by
        ``keep_in_area`` rows of the program, not by bounds.
        """
        out: list[tuple[float | None, float | None]] = []
        if self.psi0_rad is not None:
            out.append((0.0, _ray_box_length(self.start_m, self.psi0_rad, area) if area is not None else None))
        for _ in range((self.n_points_vars - int(self.has_heading)) // 2):
            out.extend([(area[0], area[1]), (area[2], area[3])] if area is not None else [(None, None)] * 2)
        return out

    def sample_matrices(self, times_s: np.ndarray, duration_s: float) -> tuple[np.ndarray, np.ndarray]:
        """``(B, D)`` ``(m, segments (n + 1))``: positions ``B @ P`` and velocities (m/s) ``D @ P`` at ``times_s``."""
        return bernstein.segment_bases(self.degree, self.durations(duration_s), times_s)

    def fit(self, times_s: np.ndarray, points_m: np.ndarray, duration_s: float) -> np.ndarray:
        """Least-squares ``z`` whose curve passes nearest ``points_m`` ``(m, 2)`` at ``times_s``."""
        big_b, _ = self.sample_matrices(times_s, duration_s)
        # position(t) = (B kron I2) (A z + b): one linear least-squares problem in z
        lhs = np.kron(big_b, np.eye(2)) @ self.A
        rhs = np.asarray(points_m, dtype=float).ravel() - np.kron(big_b, np.eye(2)) @ self.b
        reg = 1e-6 * np.eye(self.n_points_vars)  # keeps unobserved variables (none in practice) at 0
        z, *_ = np.linalg.lstsq(np.vstack([lhs, reg]), np.concatenate([rhs, np.zeros(self.n_points_vars)]), rcond=None)
        if self.has_heading:
            z[0] = max(z[0], 0.0)
        return z


def _lin(*terms: tuple[float, tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """``sum w_i p_i`` of affine points, padding the coefficient blocks to the widest."""
    width = max(p[0].shape[1] for _, p in terms)
    coef = np.zeros((2, width))
    const = np.zeros(2)
    for w, (c, k) in terms:
        coef[:, : c.shape[1]] += w * c
        const += w * k
    return coef, const


@dataclass
class CompositeProgram:
    """The program of a composite plan: the same interface as :class:`planner.program.solver.Program`."""

    layout: CompositeLayout
    objective: Objective  # an objective of the stacked control points (DetectionObjective with sample bases)
    dynamics: Dynamics | None
    clearance: Clearance | None
    fixed_duration_s: float
    area_rows: tuple[float, float, float, float] | None = None  # keep the join-fixed points inside the area
    duration_weight: float = 0.0
    objective_scale: float = 1.0
    bounds: list[tuple[float | None, float | None]] | None = None
    _rows: FixedDurationRows | None = field(default=None, init=False, repr=False)

    def with_objective(self, objective: Objective, *, objective_scale: float = 1.0, clearance: bool = True,
                       dynamics: bool = True) -> CompositeProgram:
        out = dataclasses.replace(self, objective=objective, objective_scale=objective_scale,
                                  clearance=self.clearance if clearance else None,
                                  dynamics=self.dynamics if dynamics else None)
        if dynamics:
            out._rows = self._rows
        return out

    def _dynamics_rows(self, dynamics: Dynamics) -> FixedDurationRows:
        """``dynamics`` (this program's) in the variables, each segment at its duration."""
        if self._rows is None:
            parts = []
            for k, tk in enumerate(self.layout.durations(self.fixed_duration_s)):
                a_k, b_k = self.layout.segment_rows(k)
                parts.append(dynamics.in_variables(a_k, b_k).at_duration(float(tk)))
            nz = self.layout.n_points_vars
            self._rows = FixedDurationRows(
                nz=nz, h2=np.concatenate([p.h2 for p in parts]), lin=np.concatenate([p.lin for p in parts]),
                const=np.concatenate([p.const for p in parts]),
            )
        return self._rows

    def split(self, z: np.ndarray) -> tuple[np.ndarray, float]:
        return self.layout.control_points(z), self.fixed_duration_s

    def fun(self, z: np.ndarray) -> tuple[float, np.ndarray]:
        cpts = self.layout.control_points(z)
        ov = self.objective.evaluate(cpts, self.fixed_duration_s)
        return ov.value * self.objective_scale, self.layout.grad_to_z(ov.grad_cpts) * self.objective_scale

    def cons(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every constraint row ``g >= 0`` and its Jacobian in ``z``."""
        lay = self.layout
        nz = lay.n_points_vars
        gs, js = [], []
        if self.dynamics is not None:
            g, jac = self._dynamics_rows(self.dynamics).rows(z)
            gs.append(g)
            js.append(jac)
        cpts = lay.control_points(z)
        if self.clearance is not None and self.clearance.count:
            for k, seg in enumerate(lay.split_segments(cpts)):
                gc, dgc = self.clearance.rows(seg)
                a_k, _ = lay.segment_rows(k)
                gs.append(gc)
                js.append(dgc.reshape(len(gc), -1) @ a_k)
        if self.area_rows is not None and len(lay.joined_rows):
            x0, x1, y0, y1 = self.area_rows
            scale = 0.1
            rows = lay.joined_rows
            flat = cpts.ravel()[rows]
            lo = np.where(rows % 2 == 0, x0, y0)
            hi = np.where(rows % 2 == 0, x1, y1)
            gs += [(flat - lo) * scale, (hi - flat) * scale]
            js += [lay.A[rows] * scale, -lay.A[rows] * scale]
        if not gs:
            return np.zeros(0), np.zeros((0, nz))
        return np.concatenate(gs), np.concatenate(js, axis=0)


def certify_segments(
    segments: list[np.ndarray], durations: np.ndarray, *, hull_degree: int, circles: np.ndarray,
    polygons: tuple[np.ndarray, ...], area: tuple[float, float, float, float] | None,
    outside: tuple[np.ndarray, ...] = (),
) -> tuple[Bounds, list[Bounds]]:
    """Certify every segment as a single curve, and the plan's bounds: the worst over the segments."""
    return certify_pieces(list(zip(segments, durations, strict=True)), hull_degree=hull_degree, circles=circles,
                          polygons=polygons, area=area, outside=outside)


@dataclass(frozen=True)
class PerSegment:
    """An additive objective of one curve (path length) summed over the segments of a composite plan."""

    single: Objective  # LengthObjective or NoObjective of one degree-n segment
    layout: CompositeLayout

    def value(self, cpts: np.ndarray, duration_s: float) -> float:
        return float(sum(self.single.value(c, float(t)) for c, t in
                         zip(self.layout.split_segments(cpts), self.layout.durations(duration_s), strict=True)))

    def evaluate(self, cpts: np.ndarray, duration_s: float) -> ObjectiveValue:
        parts = [self.single.evaluate(c, float(t)) for c, t in
                 zip(self.layout.split_segments(cpts), self.layout.durations(duration_s), strict=True)]
        return ObjectiveValue(float(sum(p.value for p in parts)), np.concatenate([p.grad_cpts for p in parts]), 0.0)
