"""Separation of two vehicles' plans, certified for every instant (docs/maths.md#teams).

Two composite plans ``A`` and ``B`` (lists of ``(control points (n + 1, 2),
duration_s)`` pieces flown one after the other, possibly with different
segment breaks and degrees) are cut at the union of their breaks. On each
common interval both are single Bernstein curves (de Casteljau restriction,
eq. 2.16), elevated to a common degree ``d`` (eq. 2.13), so their difference
``D(s) = A(s) - B(s)`` is one BP of degree ``d`` and the squared distance
``|D(s)|^2 = Dx^2 + Dy^2`` is a scalar BP of degree ``2 d`` (the product,
eq. 2.14). Its smallest control point bounds it from below on the interval
(convex hull); its end control points are exact values. A branch and bound
over de Casteljau halvings tightens the bound until it is within a tolerance
of the smallest exact value found, so the certificate gives both a proven
lower bound of ``min_t |A(t) - B(t)|`` and an instant where the distance is
actually that small (the sampled minimum); a pair holds when the lower bound
is at least the separation distance, and is violated at a named instant when
an exact value is below it.

Shapes: pieces' control points ``(n + 1, 2)``; the squared distances of all
intervals are stacked ``(p, 2 d + 1)`` and halved together (one loop over the
depth, none over intervals).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from planner.curves import bernstein
from planner.curves.certify import split_halves

Pieces = Sequence[tuple[np.ndarray, float]]

BREAK_TOL = 1e-9  # of the plan's duration: breaks closer than this are one break
MAX_DEPTH = 40  # halvings of one interval at most (2^-40 of an interval: far below any flight's resolution)
REL_TOL = 1e-7  # of max(separation^2, 1 m^2): how close the lower bound gets to the sampled minimum


@dataclass(frozen=True)
class PairSeparation:
    """The certified minimum distance between two vehicles ``first`` and ``second`` (indices into the team).

    ``lower_bound_m`` holds for every instant of the plans (proven); ``sampled_min_m`` is the
    distance at ``at_time_s``, an instant actually evaluated (so the true minimum lies between
    the two); ``holds`` when the lower bound is at least ``required_m``.
    """

    first: int
    second: int
    lower_bound_m: float
    sampled_min_m: float
    at_time_s: float
    required_m: float

    @property
    def holds(self) -> bool:
        return self.lower_bound_m >= self.required_m

    @property
    def violated(self) -> bool:
        """True when an instant closer than ``required_m`` was found (not only an unproven bound)."""
        return self.sampled_min_m < self.required_m


def breaks_s(pieces: Pieces) -> np.ndarray:
    """Plan times ``(k + 1,)`` of a plan's segment starts and its end, from 0."""
    return np.concatenate([[0.0], np.cumsum([float(t) for _, t in pieces])])


def restrict(cpts: np.ndarray, s0: float, s1: float) -> np.ndarray:
    """Control points ``(n + 1, dim)`` of the curve on ``[s0, s1]`` of its normalised time (two de Casteljau cuts)."""
    pts = np.asarray(cpts, dtype=float)
    if not 0.0 <= s0 < s1 <= 1.0:
        raise ValueError(f"restrict needs 0 <= s0 < s1 <= 1, got {s0} and {s1}")
    left = pts if s1 >= 1.0 else bernstein.split(pts, s1)[0]
    return left if s0 <= 0.0 else bernstein.split(left, s0 / s1)[1]


def common_intervals(a: Pieces, b: Pieces) -> np.ndarray:
    """The union of the two plans' breaks ``(q + 1,)``: every common interval lies in one segment of each."""
    ta, tb = breaks_s(a), breaks_s(b)
    end = float(ta[-1])
    if abs(float(tb[-1]) - end) > 1e-6 * max(1.0, end):
        raise ValueError(f"the two plans must last equally long, got {end} s and {float(tb[-1])} s")
    tol = BREAK_TOL * max(end, 1.0)
    out = [0.0]
    for t in np.unique(np.concatenate([ta[1:-1], tb[1:-1]])):  # a loop over the segments' breaks
        if t - out[-1] > tol and end - t > tol:
            out.append(float(t))
    out.append(end)
    return np.asarray(out)


def _piece_at(pieces: Pieces, starts: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """The plan on ``[t0, t1]``, an interval inside one of its segments, as one curve."""
    mid = 0.5 * (t0 + t1)
    k = int(np.clip(np.searchsorted(starts, mid, side="right") - 1, 0, len(pieces) - 1))
    cpts, dur = pieces[k]
    s0 = min(max((t0 - starts[k]) / float(dur), 0.0), 1.0)
    s1 = min(max((t1 - starts[k]) / float(dur), 0.0), 1.0)
    return restrict(np.asarray(cpts, dtype=float), s0, s1)


def squared_distance_bp(diff: np.ndarray) -> np.ndarray:
    """Control points ``(2 d + 1,)`` of ``|D(s)|^2`` for a difference curve ``D`` ``(d + 1, 2)`` (eq. 2.14)."""
    d = np.asarray(diff, dtype=float)
    return bernstein.product(d, d).sum(axis=1)


def difference_polys(a: Pieces, b: Pieces) -> tuple[np.ndarray, np.ndarray]:
    """The squared distance on every common interval: BPs ``(q, 2 d + 1)`` and interval ends ``(q + 1,)`` in s.

    Every interval's two curves are elevated to the highest degree of either plan, so all
    squared distances share one degree and are halved together.
    """
    times = common_intervals(a, b)
    starts_a, starts_b = breaks_s(a)[:-1], breaks_s(b)[:-1]
    degree = max(max(len(c) - 1 for c, _ in a), max(len(c) - 1 for c, _ in b))
    polys = np.empty((len(times) - 1, 2 * degree + 1))
    for q in range(len(times) - 1):  # a loop over the intervals (segments), not over samples
        pa = _piece_at(a, starts_a, times[q], times[q + 1])
        pb = _piece_at(b, starts_b, times[q], times[q + 1])
        diff = bernstein.elevate(pa, degree) - bernstein.elevate(pb, degree)
        polys[q] = squared_distance_bp(diff)
    return polys, times


def min_bound(polys: np.ndarray, lo_s: np.ndarray, hi_s: np.ndarray, *, tol: float,
              max_depth: int = MAX_DEPTH) -> tuple[float, float, float]:
    """Branch and bound of ``min`` over many scalar BPs ``(p, d + 1)``, each on its time span ``[lo, hi]``.

    Returns ``(lower bound, smallest exact value found, its time)``: the first holds for every
    point of every span (the smallest control point of each open piece, closed pieces' bounds),
    the second is a value the BPs actually take there (end control points). Pieces whose hull
    cannot go more than ``tol`` below the best exact value are closed.
    """
    pieces = np.asarray(polys, dtype=float)
    lo, hi = np.asarray(lo_s, dtype=float), np.asarray(hi_s, dtype=float)
    best, best_t = math.inf, 0.0
    closed = math.inf
    for _ in range(max_depth):
        ends = np.concatenate([pieces[:, 0], pieces[:, -1]])
        ends_t = np.concatenate([lo, hi])
        k = int(np.argmin(ends))
        if ends[k] < best:
            best, best_t = float(ends[k]), float(ends_t[k])
        lb = pieces.min(axis=1)
        done = lb >= best - tol
        if done.any():
            closed = min(closed, float(lb[done].min()))
        keep = ~done
        if not keep.any():
            return min(closed, best), best, best_t
        left, right = split_halves(pieces[keep])
        mid = 0.5 * (lo[keep] + hi[keep])
        pieces = np.concatenate([left, right])
        lo, hi = np.concatenate([lo[keep], mid]), np.concatenate([mid, hi[keep]])
    ends = np.concatenate([pieces[:, 0], pieces[:, -1]])
    k = int(np.argmin(ends))
    if ends[k] < best:
        best, best_t = float(ends[k]), float(np.concatenate([lo, hi])[k])
    return min(closed, best, float(pieces.min())), best, best_t


def pair_separation(a: Pieces, b: Pieces, *, separation_m: float, first: int = 0, second: int = 1) -> PairSeparation:
    """Certify the distance between plans ``a`` and ``b`` for every instant (module docstring)."""
    polys, times = difference_polys(a, b)
    tol = REL_TOL * max(separation_m * separation_m, 1.0)
    lb2, best2, at = min_bound(polys, times[:-1], times[1:], tol=tol)
    return PairSeparation(first, second, math.sqrt(max(lb2, 0.0)), math.sqrt(max(best2, 0.0)), at, float(separation_m))


def team_separation(plans: Sequence[Pieces], *, separation_m: float) -> tuple[PairSeparation, ...]:
    """:func:`pair_separation` of every pair ``(i, j)``, ``i < j``, of the team's plans."""
    return tuple(pair_separation(plans[i], plans[j], separation_m=separation_m, first=i, second=j)
                 for i in range(len(plans)) for j in range(i + 1, len(plans)))
