"""Composite plans whose join times are decision variables too (docs/maths.md#free-join-times).

The variables are ``w = (z, T_0 .. T_{S-2})``: the C2 layout's ``z``
(:class:`planner.planning.composite.CompositeLayout`, built for the current durations)
and every segment duration but the last, ``T_{S-1} = t_f - sum``. Each
duration is kept at least ``min_duration_s`` (bounds, and one row for the
last). The join rule depends on ``r_k = T_k / T_{k-1}``, so the control points
``P(w) = A(T) z + b(T)`` are not affine in ``w``; their derivative in ``T`` comes
from the join rule differentiated in ``r`` (forward mode along the segments).
J's derivative in ``T`` adds the motion of every sample along its curve
(``s = (t - t_k) / T_k`` moves with the durations). The dynamics rows are
each segment's rows at its own duration; the certificate, as for fixed
durations, is :func:`planner.planning.composite.certify_segments`, independent of this
program.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from planner.curves import bernstein
from planner.planning.composite import CompositeLayout, CompositeProgram
from planner.program.objective import Objective

MIN_SHARE = 0.25  # a segment lasts at least this share of t_f / S


class _State(NamedTuple):
    """What one iterate ``w`` determines: shared by fun and cons."""

    layout: CompositeLayout
    durations: np.ndarray  # (S,) s, the last one floored for evaluation
    cpts: np.ndarray  # (p, 2) m
    dp: np.ndarray  # (S - 1, p, 2) dP/dtau
    last_s: float  # the last duration as the iterate has it (its row reads this)


@dataclass
class FreeJoinProgram:
    """The composite program with the join times free: the interface of :class:`planner.program.solver.Program`."""

    base: CompositeProgram  # the program at equal (or any) durations: objective inputs, constraints, area
    objective: Objective  # DetectionObjective on identity bases: "control points" are (poses; velocities) at the samples
    times_s: np.ndarray  # (K,) the objective's sample times
    min_duration_s: float
    time_scale: float = 1.0  # the solver's duration variables are T * time_scale (comparable to metres of z)
    bounds: list[tuple[float | None, float | None]] | None = None
    _cache: tuple[bytes, _State] | None = field(default=None, init=False, repr=False)

    @property
    def segments(self) -> int:
        return self.base.layout.segments

    @property
    def tf(self) -> float:
        return self.base.fixed_duration_s

    def durations(self, w: np.ndarray) -> np.ndarray:
        """``(S,)`` segment durations in seconds of the iterate ``w``."""
        tau = w[len(w) - (self.segments - 1):] / self.time_scale
        return np.append(tau, self.tf - tau.sum())

    def layout_at(self, durations: np.ndarray) -> CompositeLayout:
        lay = self.base.layout
        return CompositeLayout(degree=lay.degree, fractions=tuple(durations / self.tf), start_m=lay.start_m,
                               psi0_rad=lay.psi0_rad, goal_m=lay.goal_m)

    def pack(self, z: np.ndarray, durations: np.ndarray) -> np.ndarray:
        return np.concatenate([z, np.asarray(durations, dtype=float)[:-1] * self.time_scale])

    def _state(self, w: np.ndarray) -> _State:
        """Layout, durations, ``P`` and ``dP/dtau`` at ``w``, cached for fun and cons."""
        key = w.tobytes()
        if self._cache is None or self._cache[0] != key:
            raw = self.durations(w)
            # a line search may push the last duration (a row, not a bound) below its floor: evaluate the
            # curve at half the floor there, and let the row (on the raw value) pull it back
            durations = np.append(raw[:-1], max(raw[-1], 0.5 * self.min_duration_s))
            layout = self.layout_at(durations)
            z = w[: layout.n_points_vars]
            cpts = layout.control_points(z)
            d_ratio = join_derivatives(cpts, layout.degree, durations)  # (S - 1, p, 2) per r_k
            self._cache = key, _State(layout, durations, cpts, _to_durations(d_ratio, durations), float(raw[-1]))
        return self._cache[1]

    def split(self, w: np.ndarray) -> tuple[np.ndarray, float]:
        return self._state(w).cpts, self.tf

    def fun(self, w: np.ndarray) -> tuple[float, np.ndarray]:
        layout, durations, cpts, dp, _ = self._state(w)
        pos, vel, acc, k, s = sample_motion(cpts, layout.degree, durations, self.times_s)
        ov = self.objective.evaluate(np.concatenate([pos, vel]), self.tf)
        m = len(self.times_s)
        gx, gv = ov.grad_cpts[:m], ov.grad_cpts[m:]
        big_b, big_d = layout.sample_matrices(self.times_s, self.tf)
        grad_p = big_b.T @ gx + big_d.T @ gv  # dJ / dP (p, 2)
        grad_z = layout.grad_to_z(grad_p)
        # d(sample)/dT_m with P fixed: -v before segment k, -v s in it (and -a, -(a s + v / T_k) for the velocity)
        n_seg = self.segments
        before = (np.arange(n_seg)[None, :] < k[:, None]).astype(float)  # (K, S)
        inside = (np.arange(n_seg)[None, :] == k[:, None]).astype(float)
        t_k = durations[k][:, None]
        dpos = -(before + inside * s[:, None])  # (K, S) times v
        g_time = (gx * vel).sum(axis=1) @ dpos + (gv * acc).sum(axis=1) @ dpos
        g_time -= (gv * vel).sum(axis=1) @ (inside / t_k)
        g_tau = g_time[:-1] - g_time[-1]  # T_{S-1} = t_f - sum(tau)
        g_tau += np.einsum("jpd,pd->j", dp, grad_p)
        scale = self.base.objective_scale
        return ov.value * scale, np.concatenate([grad_z, g_tau / self.time_scale]) * scale

    def cons(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every row ``g >= 0`` and its Jacobian in ``w``: dynamics, clearance, area, the last duration."""
        layout, durations, cpts, dp, last_s = self._state(w)
        prog = self.base
        nz, n_tau, n1 = layout.n_points_vars, self.segments - 1, layout.degree + 1
        dt_dtau = np.vstack([np.eye(n_tau), -np.ones((1, n_tau))]) / self.time_scale  # (S, S - 1)
        gs, js = [], []
        segs = layout.split_segments(cpts)
        for k, seg in enumerate(segs):
            a_k, _ = layout.segment_rows(k)
            dp_k = dp[:, k * n1: (k + 1) * n1].reshape(n_tau, -1).T  # (2 n1, S - 1)
            parts = []
            if prog.dynamics is not None:
                g, dg, dg_dt = prog.dynamics.rows(seg, float(durations[k]))
                parts.append((g, dg.reshape(len(g), -1), dg_dt))
            if prog.clearance is not None and prog.clearance.count:
                g, dg = prog.clearance.rows(seg)
                parts.append((g, dg.reshape(len(g), -1), np.zeros(len(g))))
            for g, dg, dg_dt in parts:
                gs.append(g)
                js.append(np.concatenate([dg @ a_k, dg @ dp_k / self.time_scale + dg_dt[:, None] * dt_dtau[k][None, :]],
                                         axis=1))
        if prog.area_rows is not None and len(layout.joined_rows):
            x0, x1, y0, y1 = prog.area_rows
            rows, scale = layout.joined_rows, 0.1
            flat = cpts.ravel()[rows]
            lo, hi = np.where(rows % 2 == 0, x0, y0), np.where(rows % 2 == 0, x1, y1)
            jac = np.concatenate([layout.A[rows], dp.reshape(n_tau, -1).T[rows] / self.time_scale], axis=1) * scale
            gs += [(flat - lo) * scale, (hi - flat) * scale]
            js += [jac, -jac]
        gs.append(np.array([last_s - self.min_duration_s]))
        js.append(np.concatenate([np.zeros(nz), -np.ones(n_tau) / self.time_scale])[None, :])
        return np.concatenate(gs), np.concatenate(js, axis=0)


def free_join_program(base: CompositeProgram, objective_on_samples: Objective, times_s: np.ndarray, *,
                      time_scale: float = 1.0) -> FreeJoinProgram:
    """The free-join-time form of ``base``; durations start from ``base``'s and stay >= MIN_SHARE t_f / S.

    ``time_scale`` (e.g. ``v_max``: metres of path per second) sets the solver's
    unit of duration, so that SLSQP's first steps move joins and points alike.
    """
    segs, tf = base.layout.segments, base.fixed_duration_s
    if segs < 2:
        raise ValueError(f"free join times need at least 2 segments, got {segs}")
    if not time_scale > 0:
        raise ValueError(f"time_scale must be > 0, got {time_scale}")
    t_min = MIN_SHARE * tf / segs
    bounds = list(base.bounds or ()) + [(t_min * time_scale, (tf - (segs - 1) * t_min) * time_scale)] * (segs - 1)
    return FreeJoinProgram(base=base, objective=objective_on_samples, times_s=np.asarray(times_s, dtype=float),
                           min_duration_s=t_min, time_scale=time_scale, bounds=bounds)


def sample_motion(cpts: np.ndarray, degree: int, durations: np.ndarray, times_s: np.ndarray) -> tuple[np.ndarray, ...]:
    """Positions, velocities, accelerations ``(m, 2)`` at ``times_s``, their segment ``k`` and local ``s`` ``(m,)``."""
    n, segs = degree, len(durations)
    ends = np.cumsum(durations)
    k = np.minimum(np.searchsorted(ends, times_s, side="right"), segs - 1)
    begin = ends[k] - durations[k]
    s = np.clip((times_s - begin) / durations[k], 0.0, 1.0)
    pieces = cpts.reshape(segs, n + 1, 2)[k]  # (m, n + 1, 2)
    d1 = bernstein.derivative_matrix(n)
    d2 = bernstein.derivative_matrix(n - 1) @ d1
    pos = np.einsum("mi,mid->md", bernstein.basis_matrix(n, s), pieces)
    vel = np.einsum("mi,mid->md", bernstein.basis_matrix(n - 1, s) @ d1, pieces) / durations[k][:, None]
    acc = np.einsum("mi,mid->md", bernstein.basis_matrix(n - 2, s) @ d2, pieces) / durations[k][:, None] ** 2
    return pos, vel, acc, k, s


def join_derivatives(cpts: np.ndarray, degree: int, durations: np.ndarray) -> np.ndarray:
    """``dP / dr_j`` ``(S - 1, p, 2)`` of the stacked points, ``r_j = T_{j+1} / T_j`` (the join rule, forward mode).

    Only the points a join fixes (``Q_1``, ``Q_2``) depend on the ratios:
    directly through their own join, and through earlier joins when they are
    built from points an earlier join fixed (degree 4).
    """
    n1 = degree + 1
    segs = len(durations)
    d = np.zeros((segs - 1, len(cpts), 2))
    for k in range(1, segs):  # a loop over the joins
        base, j = k * n1, k - 1
        r = durations[k] / durations[k - 1]
        pn, pn1, pn2 = cpts[base - 1], cpts[base - 2], cpts[base - 3]
        dn, dn1, dn2 = d[:, base - 1], d[:, base - 2], d[:, base - 3]
        d[:, base] = dn
        d[:, base + 1] = (1 + r) * dn - r * dn1
        d[j, base + 1] += pn - pn1
        second = pn - 2 * pn1 + pn2
        d[:, base + 2] = 2 * d[:, base + 1] - d[:, base] + r * r * (dn - 2 * dn1 + dn2)
        d[j, base + 2] += 2 * r * second
    return d


def _to_durations(d_ratio: np.ndarray, durations: np.ndarray) -> np.ndarray:
    """``dP / dtau_m`` ``(S - 1, p, 2)`` from ``dP / dr_j``, with ``T_{S-1} = t_f - sum(tau)``."""
    segs = len(durations)
    # dr_j / dT_m: r_j = T_{j+1} / T_j
    dr = np.zeros((segs - 1, segs))
    j = np.arange(segs - 1)
    dr[j, j + 1] = 1.0 / durations[:-1]
    dr[j, j] = -durations[1:] / durations[:-1] ** 2
    dr_dtau = dr[:, :-1] - dr[:, -1:]  # (S - 1 ratios, S - 1 taus)
    return np.einsum("jm,jpd->mpd", dr_dtau, d_ratio)

