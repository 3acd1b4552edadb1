"""Graded parallel tracks: lanes closer where the prior is dense, over its level set, none in its tails.

J depends only on how the search effort is spread over the cells (docs/maths.md#objective).
For the exponential detection law the optimal spread (Koopman's theory of
search) gives cell ``j`` the exposure ``max(0, ln(f_j / lambda))``: graded, more
near the peak, none below a level set of the prior. A plain lawnmower spreads
its effort uniformly over a box. The graded layout approaches Koopman's spread
with straight lanes along one direction:

- the exposure a lane gives a cell at cross-track offset ``y`` is the camera's
  lateral profile ``E(y) = integral r dx / v`` (the same rate as J);
- the prior's mass is binned along the track (one grid step) and across it
  (``CROSS_BIN_M``), so lanes are placed against the grid's own nodes;
- lanes are added greedily: each time the lane (cross-track position and
  along-track extent) whose gain in detected mass, less ``mu`` per metre of
  lane and ``mu`` times a turn's length, is largest; the residual mass
  ``f e^{-E}`` then drops under it, so a second lane over the core is added
  only when it pays (several passes over the core when the effort is large);
- the lanes and their turns fill the path the vehicle flies in ``t_f``; of
  several ``mu`` (the value of a metre of path) the one whose lanes leave the
  least mass undetected is kept, and the lanes are rebuilt near it while
  their flight (with the way to them) overruns the path;
- the lanes are flown in a nearest-neighbour order of U-turns.

The layout is a :class:`planner.patterns.flight.Layout` like the others:
flown, compiled, certified and scored by J by :mod:`planner.patterns.plans`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import LineString, MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry

from estimator.sensor import SensorModel
from planner.patterns import iamsar
from planner.patterns.flight import Layout, edge_margin
from planner.program.context import Context

CROSS_BIN_M = 2.0  # width of the cross-track bins (and the step between candidate lane positions)
MU_STEPS = 9  # values of mu, the value of a metre of path, tried first (a factor 2 apart)
MU_NEAR = 1.4  # a rebuild tries the best mu, and it times and over this
TURN_SHARE = math.pi  # a U-turn between lanes costs about pi turn radii of path
MAX_LANES = 400
CALIBRATIONS = 3  # rebuilds of the lanes until their flight fits in the path


def lateral_exposure(sensor: SensorModel, speed_m_s: float, offsets_m: np.ndarray, *, step_m: float = 0.5) -> np.ndarray:
    """Exposure ``(len(offsets),)`` of a cell at each cross-track offset from a long straight track at ``speed_m_s``."""
    reach = sensor.range_max_m
    xs = np.arange(-reach, reach + step_m, step_m)
    gx, gy = np.meshgrid(xs, np.asarray(offsets_m, dtype=float))
    cells = np.stack([gx.ravel(), gy.ravel()], axis=1)
    rate = sensor.rate(np.zeros((1, 2)), np.zeros(1), cells)[0].reshape(gy.shape)
    return np.asarray(rate.sum(axis=1) * step_m / speed_m_s)


@dataclass(frozen=True)
class Lane:
    """One lane in the track frame: cross-track position ``v``, along-track extent ``[a, b]`` (m)."""

    v: float
    a: float
    b: float


def _correlate_across(values: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """``values`` correlated with ``kernel`` along axis 0 (across the tracks), zero beyond the field."""
    # imported on use: 0.2 s at import, which every service start would pay
    from scipy.ndimage import correlate1d

    return np.asarray(correlate1d(values, kernel, axis=0, mode="constant"))


def _best_runs(x: np.ndarray, allowed: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per row of ``x`` ``(R, U)``: the largest sum of a run of allowed columns, its first and last column.

    The sum of columns ``lo..hi`` is ``C[hi] - C[lo - 1]`` with ``C`` the prefix sums; a column that is not
    allowed subtracts a large constant from every later prefix, so the lowest earlier prefix always lies
    after the last such column (no run crosses it). Rows without an allowed column get ``-inf``.
    """
    rows, cols = x.shape
    if cols == 0:
        return np.full(rows, -np.inf), np.zeros(rows, dtype=int), np.zeros(rows, dtype=int)
    big = 1e3 * (float(np.abs(x).sum()) + 1.0)
    step = np.where(allowed, x, -big)
    prefix = np.concatenate([np.zeros((rows, 1)), np.cumsum(step, axis=1)], axis=1)  # (R, U + 1): C[-1], C[0..]
    low = np.minimum.accumulate(prefix[:, :-1], axis=1)  # lowest prefix before each column
    ending = np.where(allowed, prefix[:, 1:] - low, -np.inf)  # best run ending at each column
    hi = np.argmax(ending, axis=1)
    best = ending[np.arange(rows), hi]
    before = np.where(np.arange(cols + 1)[None, :] <= hi[:, None], prefix, np.inf)
    lo = np.argmin(before, axis=1)  # the run starts after the lowest prefix
    return best, lo, hi


@dataclass
class _Field:
    """The prior binned in the track frame, the candidate lanes' allowed extents, the lateral kernel."""

    mass: np.ndarray  # (V, U) prior mass per (cross-track, along-track) bin
    u_edges: np.ndarray  # (U + 1,)
    v_centres: np.ndarray  # (V,)
    allowed: np.ndarray  # (V, U): a lane at this bin's centre may cover this along-track bin
    kernel: np.ndarray  # (2 h + 1,) exposure at cross-track offsets -h..h bins
    du: float

    def greedy(self, mu: float, overhead_m: float, budget_m: float) -> tuple[list[tuple[int, int, int]], float]:
        """Lanes ``(row, first column, last column)`` while one gains more than ``mu`` per metre and turn and
        the lanes and their turns fit in ``budget_m``; and the mass they leave undetected (the model's J)."""
        h = (len(self.kernel) - 1) // 2
        gain_kernel = 1.0 - np.exp(-self.kernel)
        exposure = np.zeros_like(self.mass)
        residual = self.mass.copy()
        gain = _correlate_across(residual, gain_kernel)
        best, lo, hi = _best_runs(gain - mu * self.du, self.allowed)
        lanes: list[tuple[int, int, int]] = []
        rows = len(self.v_centres)
        used = 0.0
        while len(lanes) < MAX_LANES:
            net = best - mu * overhead_m
            c = int(np.argmax(net))
            if not net[c] > 0.0:
                break
            a, b = int(lo[c]), int(hi[c])
            cost = (b - a + 1) * self.du + overhead_m
            if used + cost > budget_m:
                spare = int((budget_m - used - overhead_m) / self.du)  # a shorter lane, centred on the best run
                if spare < 2:
                    break
                mid = (a + b) // 2
                a, b = max(a, mid - spare // 2), min(b, mid - spare // 2 + spare - 1)
                cost = (b - a + 1) * self.du + overhead_m
            used += cost
            lanes.append((c, a, b))
            r0, r1 = max(c - h, 0), min(c + h + 1, rows)
            exposure[r0:r1, a:b + 1] += self.kernel[r0 - c + h:r1 - c + h, None]
            residual[r0:r1, a:b + 1] = self.mass[r0:r1, a:b + 1] * np.exp(-exposure[r0:r1, a:b + 1])
            g0, g1 = max(c - 2 * h, 0), min(c + 2 * h + 1, rows)
            s0, s1 = max(g0 - h, 0), min(g1 + h, rows)  # the rows the correlation of rows g0..g1 reads
            part = _correlate_across(residual[s0:s1], gain_kernel)
            gain[g0:g1] = part[g0 - s0:g1 - s0]
            best[g0:g1], lo[g0:g1], hi[g0:g1] = _best_runs(gain[g0:g1] - mu * self.du, self.allowed[g0:g1])
        return lanes, float(residual.sum())


def _frame(track_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors along the track and across it (to its left), in the mission frame."""
    t = iamsar.unit_of_compass(track_deg)
    return t, np.array([-t[1], t[0]])


def _field(ctx: Context, region: iamsar.Region, keep_out: Polygon | MultiPolygon | None, *, track_deg: float,
           speed_m_s: float, radius_m: float, end_inset_m: float) -> _Field:
    prior = ctx.target_prior().ravel()
    t, n = _frame(track_deg)
    cells = ctx.grid.cells_xy
    keep = prior > 0.0
    u_c, v_c, f = cells[keep] @ t, cells[keep] @ n, prior[keep]
    du = max(abs(float(t[0])) * ctx.grid.dx_m, abs(float(t[1])) * ctx.grid.dy_m)  # the grid's step along the track
    corners = shapely.get_coordinates(region)  # every vertex of every piece
    cu, cv = corners @ t, corners @ n
    u_edges = np.arange(cu.min() - 0.5 * du, cu.max() + du, du)
    v_centres = np.arange(cv.min(), cv.max() + 0.5 * CROSS_BIN_M, CROSS_BIN_M)
    ui = np.clip(np.searchsorted(u_edges, u_c) - 1, 0, len(u_edges) - 2)
    vi = np.clip(np.round((v_c - v_centres[0]) / CROSS_BIN_M).astype(int), 0, len(v_centres) - 1)
    mass = np.zeros((len(v_centres), len(u_edges) - 1))
    np.add.at(mass, (vi, ui), f)
    # where a lane may run: inside the region (edge margin across, room for the turns along), off the obstacles
    margin = edge_margin(radius_m)
    free: BaseGeometry = region.buffer(-margin, join_style="mitre")
    if keep_out is not None:
        free = free.difference(keep_out)
    along = max(end_inset_m - margin, 0.0)
    allowed = np.zeros(mass.shape, dtype=bool)
    centres_u = 0.5 * (u_edges[:-1] + u_edges[1:])
    lo_u, hi_u = float(u_edges[0]) - 1.0, float(u_edges[-1]) + 1.0
    for k, v in enumerate(v_centres):  # a loop over the candidate lane positions (hundreds)
        line = LineString([tuple(lo_u * t + v * n), tuple(hi_u * t + v * n)])
        cut = free.intersection(line)
        for g in getattr(cut, "geoms", [cut]):
            if not isinstance(g, LineString) or g.length <= 1e-6:
                continue
            us = np.asarray(g.coords) @ t
            a, b = float(us.min()) + along, float(us.max()) - along
            if b > a:
                allowed[k] |= (centres_u >= a) & (centres_u <= b)
    h = int(math.ceil(ctx.sensor.range_max_m / CROSS_BIN_M))
    kernel = lateral_exposure(ctx.sensor, speed_m_s, CROSS_BIN_M * np.arange(-h, h + 1))
    return _Field(mass, u_edges, v_centres, allowed, kernel, du)


def graded_lanes(ctx: Context, region: iamsar.Region, keep_out: Polygon | MultiPolygon | None, *, track_deg: float,
                 speed_m_s: float, radius_m: float, end_inset_m: float, length_m: float,
                 mus: tuple[float, ...] | None = None) -> tuple[list[Lane], float]:
    """The greedy lanes whose length and turns fill ``length_m`` of path, in the track frame (unordered), and
    the ``mu`` they were built with.

    ``mus`` are the values of a metre of path tried, as shares of the largest
    gain per metre of a lane (default ``MU_STEPS`` from 1 to 10^-2.5); the lanes of
    each fill the budget greedily and the best by the model's J is kept.
    """
    fld = _field(ctx, region, keep_out, track_deg=track_deg, speed_m_s=speed_m_s, radius_m=radius_m,
                 end_inset_m=end_inset_m)
    return _lanes(fld, TURN_SHARE * radius_m, length_m, mus)


def _lanes(fld: _Field, overhead: float, length_m: float, mus: tuple[float, ...] | None,
           deadline: float | None = None) -> tuple[list[Lane], float]:
    # the largest gain per metre of any lane bin: mu at or above it adds no lane
    top = float(_correlate_across(fld.mass, 1.0 - np.exp(-fld.kernel)).max()) / fld.du
    shares = mus if mus is not None else tuple(float(x) for x in np.logspace(0.0, -2.5, MU_STEPS))
    best: tuple[float, list[tuple[int, int, int]], float] | None = None
    for share in shares:
        if best is not None and deadline is not None and time.perf_counter() > deadline:
            break  # past the deadline: the best lanes so far
        lanes, miss = fld.greedy(top * share, overhead, length_m)
        if lanes and (best is None or miss < best[0]):
            best = (miss, lanes, share)
    if best is None:
        return [], shares[0]
    return ([Lane(float(fld.v_centres[c]), float(fld.u_edges[a]), float(fld.u_edges[b + 1])) for c, a, b in best[1]],
            best[2])


def order_lanes(lanes: list[Lane], start_uv: np.ndarray, radius_m: float) -> tuple[list[tuple[np.ndarray, np.ndarray]], float]:
    """Lanes in flight order, each as (entry, exit) in the track frame: nearest next lane by a U-turn's length.

    The cost from a lane's exit (heading ``h``, +1 or -1 along the track) to
    another's entry is the turn (``pi r``, plus the cross-track gap beyond
    ``2 r``, plus a penalty for a gap tighter than ``2 r`` that needs a wider
    loop) and the along-track offset; entering against the U-turn's direction
    costs a full loop more. Also returns the estimated length of the whole
    flight (from the start, lanes and turns).
    """
    if not lanes:
        return [], 0.0
    v = np.array([ln.v for ln in lanes])
    a = np.array([ln.a for ln in lanes])
    b = np.array([ln.b for ln in lanes])
    left = np.ones(len(lanes), dtype=bool)
    # the first lane: the one whose nearer end is nearest the start
    da = np.hypot(a - start_uv[0], v - start_uv[1])
    db = np.hypot(b - start_uv[0], v - start_uv[1])
    k = int(np.argmin(np.minimum(da, db)))
    forward = bool(da[k] <= db[k])  # enter at a, fly towards +u
    out = []
    total = float(min(da[k], db[k])) + math.pi * radius_m
    r = radius_m
    while True:
        left[k] = False
        entry, exit_ = (a[k], b[k]) if forward else (b[k], a[k])
        out.append((np.array([entry, v[k]]), np.array([exit_, v[k]])))
        total += float(b[k] - a[k])
        if not left.any():
            break
        pos_u, pos_v, head = exit_, v[k], 1.0 if forward else -1.0
        gap = np.abs(v - pos_v)
        turn = math.pi * r + np.maximum(gap - 2 * r, 0.0) + 2.5 * np.maximum(2 * r - gap, 0.0)
        # after a U-turn the vehicle heads -head: entering at b (flying -u) when head is +1
        enter_u = np.where(head > 0, b, a)  # the entry reached by the U-turn
        cost_u = turn + np.abs(enter_u - pos_u)
        other_u = np.where(head > 0, a, b)  # the other end: the vehicle must loop round
        cost_o = 2 * math.pi * r + np.hypot(other_u - pos_u, gap)
        cost = np.where(left, np.minimum(cost_u, cost_o), np.inf)
        k = int(np.argmin(cost))
        total += float(cost[k])
        use_u = cost_u[k] <= cost_o[k]
        forward = (head < 0) if use_u else (head > 0)
    return out, total


def graded_layout(ctx: Context, region: iamsar.Region, keep_out: Polygon | MultiPolygon | None, *, track_deg: float,
                  speed_m_s: float, radius_m: float, end_inset_m: float, length_m: float,
                  accel: float | None, label_extra: str = "", deadline: float | None = None) -> Layout | None:
    """The graded parallel-track layout along ``track_deg`` filling ``length_m`` of lanes and turns, or None.

    Past ``deadline`` (``time.perf_counter()``) the lanes found so far are kept and not rebuilt.
    """
    t, n = _frame(track_deg)
    start_uv = np.array([float(ctx.start @ t), float(ctx.start @ n)])
    budget = length_m
    ordered: list[tuple[np.ndarray, np.ndarray]] = []
    lanes: list[Lane] = []
    fld = _field(ctx, region, keep_out, track_deg=track_deg, speed_m_s=speed_m_s, radius_m=radius_m,
                 end_inset_m=end_inset_m)
    overhead = TURN_SHARE * radius_m
    mus: tuple[float, ...] | None = None
    for step in range(CALIBRATIONS + 1):  # the lanes' budget less the way to them and the turns' along-track legs
        lanes, mu = _lanes(fld, overhead, budget, mus, deadline)
        mus = (mu / MU_NEAR, mu, mu * MU_NEAR)  # a rebuild looks near the best mu only
        if not lanes:
            return None
        ordered, flown = order_lanes(lanes, start_uv, radius_m)
        if step and flown <= length_m * 1.01:  # the first rebuild refines mu even when the flight fits
            break
        if deadline is not None and time.perf_counter() > deadline:
            break
        lane_turns = sum(ln.b - ln.a for ln in lanes) + overhead * len(lanes)
        budget = max(budget - max(flown - length_m, 0.0) * budget / max(lane_turns, 1.0), 0.3 * budget)
    tracks = tuple(np.array([p[0] * t + p[1] * n, q[0] * t + q[1] * n]) for p, q in ordered)
    lane_m = sum(ln.b - ln.a for ln in lanes)
    params = {"track_deg": float(track_deg), "lanes": len(lanes), "lane_m": round(lane_m, 1),
              "path_m": round(length_m, 1), "accel_max_m_s2": accel}
    label = f"graded_track track_deg {track_deg:.3g}, lanes {len(lanes)}, lane length {lane_m:.0f} m{label_extra}"
    return Layout(label, "graded_track", params, tracks)

