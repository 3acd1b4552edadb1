"""Judging flights where the grid resolves the camera: the idealised polyline, and a bound no flight beats.

:mod:`planner.program.resolved` says why J is judged on a finer grid. Here:

- :class:`Polyline` flies a polyline at one speed with instant turns (the
  lawnmower references), as a flight :func:`planner.program.resolved_miss` judges;
- :func:`reach_bound` is a lower bound on the J of every flight of a
  mission, flyable or not: Koopman's optimal spread of the cameras' total
  exposure, with the exposure a cell can get before a vehicle can first see
  it taken away (a vehicle is within ``v_max t`` of its start at time ``t``),
  certified by weak duality. On :func:`planner.program.resolved_mission` no
  placement between nodes can get under it.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy.optimize import LinearConstraint, minimize

from estimator.sensor import SensorModel
from planner.evaluation.bounds import lattice_rate_sum_max
from planner.evaluation.team import water_filling
from planner.formats.mission import Mission
from planner.patterns.lawnmower import sample_polyline
from planner.program.context import build_context

REACH_BIN_S = 5.0  # the reach bound groups cells by the first time a camera can see them, to this step


@dataclass(frozen=True)
class Polyline:
    """A polyline flown at a constant speed with idealised (instant) turns, stopping at its end."""

    path_m: np.ndarray  # (k, 2) vertices
    speed_m_s: float

    def position(self, t_s: np.ndarray) -> np.ndarray:
        return sample_polyline(np.asarray(self.path_m, dtype=float), self.speed_m_s, np.asarray(t_s, dtype=float))[0]

    def heading_psi(self, t_s: np.ndarray) -> np.ndarray:
        return sample_polyline(np.asarray(self.path_m, dtype=float), self.speed_m_s, np.asarray(t_s, dtype=float))[1]


@dataclass(frozen=True)
class ReachBound:
    """A lower bound ``j_lower`` on the J of every flight of a mission (module docstring) and its parts."""

    j_lower: float  # weak duality's value: no flight's J is below it
    j_primal: float  # the best spread found (the bound is sharp when it meets j_lower)
    j_spread: float  # Koopman's spread with no reach (lower: the reach only takes exposure away)
    rate_sum: float  # R: the most rate one pose sums over the grid's nodes, certified
    samples: int  # K: the time samples each camera looks at


@functools.lru_cache(maxsize=16)
def _rate_sum_upper(sensor: SensorModel, dx_m: float, dy_m: float) -> float:
    """``R`` to 1 %: a fine grid's summed rate varies little, so the bound is only as sharp as this."""
    return lattice_rate_sum_max(sensor, dx_m, dy_m, rel_tol=0.01).upper


def reach_bound(mission: Mission, *, rate_sum: float | None = None, bin_s: float = REACH_BIN_S) -> ReachBound:
    """Koopman's bound with the reach from the starts, on ``mission``'s own grid and samples.

    Call it on :func:`resolved_mission` for a bound that no placement between
    nodes can get under. ``rate_sum`` is the certified most rate one pose sums
    over the grid (default: :func:`planner.evaluation.lattice_rate_sum_max`'s upper
    bound, at 1 %; it takes seconds on a fine grid).

    Cells are grouped by the first time ``tau`` any camera can see them
    (``(|c - start| - range_max_m) / v_max``, least over the vehicles) in
    ``bin_s`` steps; the exposure of the cells first seen at ``tau >= t`` comes
    from the samples at ``t`` or later, at most ``R dt`` each per vehicle. The
    spread minimising ``sum f_j exp(-S_j)`` under those caps is found by SLSQP,
    and its water levels, made non-decreasing in ``tau``, give the dual's value,
    a bound whatever the solver's accuracy.
    """
    if mission.target is not None and mission.target.kind == "unknown":
        raise ValueError("the bound holds for a target that stays put; target.kind 'unknown' moves between frames")
    members = mission.members()
    ctx = build_context(members[0])
    if ctx.prior is None:
        raise ValueError("a bound on J needs a mission with a target prior (target.kind 'beta', 'beta_area', 'grid' ...)")
    if rate_sum is None:
        rate_sum = _rate_sum_upper(ctx.sensor, ctx.grid.dx_m, ctx.grid.dy_m)
    f = ctx.target_prior().ravel()
    cells = ctx.grid.cells_xy
    tau = np.full(len(f), np.inf)
    for m in members:  # a loop over the vehicles: the first time any of them can see each cell
        d = np.hypot(*(cells - np.asarray(m.start.position_m, dtype=float)).T)
        tau = np.minimum(tau, np.maximum(0.0, (d - m.sensor.range_max_m) / m.limits.v_max_m_s))
    keep = f > 0
    f, tau = f[keep], tau[keep]
    k = mission.planner.time_samples
    tf = mission.nominal_duration_s
    dt = tf / (k - 1)
    times = np.linspace(0.0, tf, k)
    per_sample = rate_sum * dt * len(members)  # exposure all cameras give the grid at one sample, at most
    edges = np.arange(0.0, tf + bin_s, bin_s)
    which = np.minimum(np.floor(tau / bin_s).astype(int), len(edges) - 2)
    bins = [int(b) for b in np.unique(which)]
    groups = [f[which == b] for b in bins]
    # cap_i: the exposure the samples at edges[bin_i] or later can give (every cell of bins >= i waits for them)
    cap = np.array([per_sample * np.count_nonzero(times >= edges[b] - 1e-9) for b in bins])
    spread = float(f @ np.exp(-water_filling(f, per_sample * k)))

    def level(group: np.ndarray, x: float) -> tuple[float, float]:
        """The group's least miss with ``x`` of exposure, and its water level (minus the derivative)."""
        if x <= 0.0:
            return float(group.sum()), float(group.max())
        s = water_filling(group, x)
        lam = float(np.min(group[s > 0] * np.exp(-s[s > 0]))) if np.any(s > 0) else float(group.max())
        return float(group @ np.exp(-s)), lam

    def fun(x: np.ndarray) -> tuple[float, np.ndarray]:
        parts = [level(g, float(xi)) for g, xi in zip(groups, x, strict=True)]
        return sum(v for v, _ in parts), -np.array([lam for _, lam in parts])

    nb = len(groups)
    suffix = LinearConstraint(np.triu(np.ones((nb, nb))), -np.inf, cap)  # row i: the bins from i on
    x0 = np.full(nb, float(cap.min()) / nb)  # within every cap
    out = minimize(fun, x0, jac=True, bounds=[(0.0, None)] * nb, constraints=[suffix], method="SLSQP",
                   options={"maxiter": 400, "ftol": 1e-13})
    x = np.clip(out.x, 0.0, None)
    primal = float(fun(x)[0])
    mu = np.maximum.accumulate(np.array([level(g, float(xi))[1] for g, xi in zip(groups, x, strict=True)]))
    lam = np.diff(np.r_[0.0, mu])
    dual = -float(lam @ cap)
    for g, m in zip(groups, mu, strict=True):  # min over S >= 0 of f exp(-S) + mu S, cell by cell
        dual += float(np.where(g <= m, g, m * (1.0 + np.log(g / m))).sum())
    return ReachBound(j_lower=min(dual, primal), j_primal=primal, j_spread=spread, rate_sum=float(rate_sum), samples=k)
