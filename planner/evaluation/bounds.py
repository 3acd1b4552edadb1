"""A lower bound on the detection objective J that no path of a given length can beat.

docs/maths.md#a-lower-bound-on-j: with ``K`` time samples ``dt`` apart, cell
masses ``f_j`` and exposures ``S_j = dt sum_k r(p_k, psi_k, c_j)``::

    J = sum_j f_j exp(-S_j) >= 1 - F (1 - exp(-K dt f_max R / F))     (spread: Jensen)
    J >= 1 - K f_max R_1                                             (per pose: subadditivity)

where ``R`` bounds the camera's rate summed over the grid's lattice for any
one pose and ``R_1`` the detection ``1 - exp(-dt r)`` one pose alone gives,
summed likewise (:func:`lattice_rate_sum_max`); ``F`` is the heaviest mass
the cells within ``range_max_m`` of a path of length ``L = v_max t_f`` can
hold (:func:`seen_cells_max`). ``j_lower`` is the larger of the two.
Occlusion and the area's edge only lower the rates, so the bound ignores
them. It is sharp when the prior is uniform (every seen cell as heavy as
``f_max``) and holds for every path, flyable or not.

Poses are relative to the lattice: an offset ``(ox, oy)`` in one cell and a
heading ``psi``; reflections of a rectangular lattice about its lines map
any heading into ``[0, pi / 2]``, so the search covers ``[0, dx] x [0, dy]
x [0, pi / 2]``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from estimator.sensor import SensorModel
from planner.formats.mission import Mission
from planner.program.context import Context, build_context

MAX_BOXES = 400_000  # pose boxes the branch and bound may split (a cap on its time)
PROBES = 64  # boxes of largest bound whose centre's exact sum is taken, each round
BOUND_PAIRS = 2_000_000  # (box, node) pairs bounded at once: the fine lattices' searches stay in memory


@dataclass(frozen=True)
class RateSumBound:
    """``sup`` over one pose of the rate summed over the lattice: ``seen <= sup <= upper``."""

    upper: float  # no pose has a larger sum (interval bound over every box of the search)
    seen: float  # the largest sum found at a pose (so the bound is within upper / seen of sharp)
    boxes: int


@dataclass(frozen=True)
class DetectionBound:
    """A lower bound ``j_lower`` on J for every path of ``path_m`` metres flown in ``duration_s``."""

    j_lower: float  # the larger of the two below
    j_spread: float  # 1 - F (1 - exp(-E / F)): the exposure E spread evenly over the seen mass F
    j_per_pose: float  # 1 - K f_max R_1: every pose's own detection, overlaps counted twice
    rate_sum: RateSumBound  # R
    detection_sum: RateSumBound  # R_1
    exposure_max: float  # E = K dt f_max R: the most prior-weighted exposure any K poses collect
    seen_mass_max: float  # F: the most prior mass within range_max_m of the path
    path_m: float
    duration_s: float


def lattice_rate_sum_max(sensor: SensorModel, dx_m: float, dy_m: float, *, exposure_s: float | None = None,
                         rel_tol: float = 0.05, max_boxes: int = MAX_BOXES) -> RateSumBound:
    """Bound ``sup_{pose} sum_{i, j} r(pose, (i dx, j dy))`` over the infinite lattice, by branch and bound.

    With ``exposure_s`` the summand is ``1 - exp(-exposure_s r)`` instead of
    ``r``: the detection one pose alone gives each node in ``exposure_s``
    seconds (increasing in r, so the same box bounds apply).

    Each box of poses gets an interval bound (the footprint's bearing and
    range factors each at their largest over the box, cell by cell) and its
    centre's exact sum (:meth:`SensorModel.rate`). Boxes whose bound exceeds
    ``(1 + rel_tol)`` times the best sum found are halved along their widest
    side (the heading scaled by the mid range) until none is left or
    ``max_boxes`` is reached; ``upper`` is the largest bound of any box kept,
    so it is an upper bound in every case (a looser one when the cap stops it).
    """
    if dx_m <= 0 or dy_m <= 0:
        raise ValueError(f"lattice spacings must be > 0 m, got dx {dx_m}, dy {dy_m}")
    if exposure_s is not None and not exposure_s > 0:
        raise ValueError(f"exposure_s must be > 0 s, got {exposure_s}")

    def summand(r: np.ndarray) -> np.ndarray:
        return r if exposure_s is None else -np.expm1(-exposure_s * r)

    reach = sensor.range_max_m
    ni, nj = math.ceil(reach / dx_m) + 2, math.ceil(reach / dy_m) + 2
    ii, jj = np.meshgrid(np.arange(-ni, ni + 1), np.arange(-nj, nj + 1))
    cells = np.stack([ii.ravel() * dx_m, jj.ravel() * dy_m], axis=1)
    # (c, 2): the nodes any pose of the origin cell can see
    near = np.hypot(np.maximum(np.abs(cells[:, 0] - 0.5 * dx_m) - 0.5 * dx_m, 0.0),
                    np.maximum(np.abs(cells[:, 1] - 0.5 * dy_m) - 0.5 * dy_m, 0.0)) <= reach
    cells = cells[near]
    # boxes (b, 6): x0, x1, y0, y1, psi0, psi1
    splits = 8
    gx, gy, gp = (np.linspace(0.0, top, splits + 1) for top in (dx_m, dy_m, 0.5 * math.pi))
    lo = np.stack(np.meshgrid(gx[:-1], gy[:-1], gp[:-1], indexing="ij"), axis=-1).reshape(-1, 3)
    hi = np.stack(np.meshgrid(gx[1:], gy[1:], gp[1:], indexing="ij"), axis=-1).reshape(-1, 3)
    boxes = np.stack([lo[:, 0], hi[:, 0], lo[:, 1], hi[:, 1], lo[:, 2], hi[:, 2]], axis=1)
    psi_scale = 0.5 * (sensor.range_min_m + sensor.range_max_m)
    best, kept_upper, made = 0.0, 0.0, len(boxes)
    chunk = max(1, BOUND_PAIRS // len(cells))  # boxes per call: a few tens of MB however fine the lattice
    while len(boxes):
        upper = np.concatenate([box_upper(sensor, boxes[a:a + chunk], cells, summand)
                                for a in range(0, len(boxes), chunk)])
        top = boxes[np.argsort(upper)[-PROBES:]]  # the likeliest places of the largest sum
        centre = np.stack([top[:, 0] + top[:, 1], top[:, 2] + top[:, 3]], axis=1) * 0.5
        rates = sensor.rate(centre, 0.5 * (top[:, 4] + top[:, 5]), cells)
        best = max(best, float(summand(rates).sum(axis=1).max()))
        open_ = upper > best * (1.0 + rel_tol)
        kept_upper = max(kept_upper, float(upper[~open_].max(initial=0.0)))
        boxes, upper = boxes[open_], upper[open_]
        if made + len(boxes) > max_boxes:  # stop splitting: what is left keeps its own bound
            kept_upper = max(kept_upper, float(upper.max(initial=0.0)))
            break
        widths = np.stack([boxes[:, 1] - boxes[:, 0], boxes[:, 3] - boxes[:, 2],
                           (boxes[:, 5] - boxes[:, 4]) * psi_scale], axis=1)
        boxes = _halve(boxes, np.argmax(widths, axis=1))
        made += len(boxes)
    return RateSumBound(upper=max(kept_upper, best), seen=best, boxes=made)


def _halve(boxes: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Each box ``(b, 6)`` cut in two along ``axis (b,)`` (0 x, 1 y, 2 psi): ``(2 b, 6)``."""
    lo_col, hi_col = 2 * axis, 2 * axis + 1
    rows = np.arange(len(boxes))
    mid = 0.5 * (boxes[rows, lo_col] + boxes[rows, hi_col])
    left, right = boxes.copy(), boxes.copy()
    left[rows, hi_col] = mid
    right[rows, lo_col] = mid
    return np.concatenate([left, right])


def box_upper(sensor: SensorModel, boxes: np.ndarray, cells: np.ndarray,
               summand: Callable[[np.ndarray], np.ndarray] | None = None) -> np.ndarray:
    """Upper bound ``(b,)`` of the lattice sum of ``summand(r)`` (increasing; r itself by default) over each pose box.

    Per cell, r is at most its largest range factor times its largest bearing factor over the box.
    """
    x0, x1, y0, y1, p0, p1 = (boxes[:, k: k + 1] for k in range(6))
    cx, cy = cells[None, :, 0], cells[None, :, 1]
    # ground distance from the box to the cell: nearest and farthest points of the box
    ex = np.maximum(np.maximum(x0 - cx, cx - x1), 0.0)
    ey = np.maximum(np.maximum(y0 - cy, cy - y1), 0.0)
    d_near = np.hypot(ex, ey)
    d_far = np.hypot(np.maximum(np.abs(cx - x0), np.abs(cx - x1)), np.maximum(np.abs(cy - y0), np.abs(cy - y1)))
    rmin, rmax = sensor.range_min_m, sensor.range_max_m
    mid = 0.5 * (rmin + rmax)
    d_best = np.clip(mid, d_near, d_far)
    reach = (d_near <= rmax) & (d_far >= rmin)
    b = (2.0 * d_best - rmin - rmax) / (rmax - rmin)
    k = sensor.shape_alpha - 1.0
    fb = np.where(reach, _factor(1.0 - b * b, k), 0.0)
    # bearing from the box to the cell: outside the box its range is spanned by the corners (< pi wide)
    centre_angle = np.arctan2(cy - 0.5 * (y0 + y1), cx - 0.5 * (x0 + x1))
    corners = [np.arctan2(cy - y, cx - x) for x in (x0, x1) for y in (y0, y1)]
    rel = np.stack([_wrap(a - centre_angle) for a in corners])
    th_lo, th_hi = centre_angle + rel.min(axis=0), centre_angle + rel.max(axis=0)
    eta_lo, eta_hi = th_lo - p1, th_hi - p0
    # the bearing nearest to 0 (mod 2 pi) in [eta_lo, eta_hi]
    shift = 2.0 * math.pi * np.round(0.5 * (eta_lo + eta_hi) / (2.0 * math.pi))
    lo, hi = eta_lo - shift, eta_hi - shift
    to_zero = np.where((lo <= 0.0) & (hi >= 0.0), 0.0, np.minimum(np.abs(lo), np.abs(hi)))
    gap = np.minimum(to_zero, np.minimum(np.abs(2.0 * math.pi - hi), np.abs(lo + 2.0 * math.pi)))
    gap = np.where(hi - lo >= 2.0 * math.pi, 0.0, gap)
    gap = np.where(d_near == 0.0, 0.0, gap)  # the cell inside the box: any bearing, eta = 0 included
    a = gap / (0.5 * sensor.fov_rad)
    fa = np.where(gap <= 0.5 * sensor.fov_rad, _factor(1.0 - a * a, k), 0.0)
    top = fa * fb
    return (top if summand is None else summand(top)).sum(axis=1)


def _factor(base: np.ndarray, k: float) -> np.ndarray:
    """``max(base, 0) ** k``, as the footprint's factors (1 on the whole support when ``k == 0``)."""
    return np.ones_like(base) if k == 0.0 else np.maximum(base, 0.0) ** k


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def seen_cells_max(path_m: float, range_m: float, dx_m: float, dy_m: float) -> int:
    """Most lattice nodes within ``range_m`` of a curve of length ``path_m``.

    Each such node's own ``dx x dy`` cell lies within ``range_m + rho`` of the
    curve (``rho`` the half diagonal), the cells are disjoint, and the
    ``w``-neighbourhood of a curve of length ``L`` has area at most
    ``2 w L + pi w^2`` (a polyline's stadiums, each past the first adding at
    most ``2 w`` per metre).
    """
    w = range_m + 0.5 * math.hypot(dx_m, dy_m)
    return int(math.floor((2.0 * w * path_m + math.pi * w * w) / (dx_m * dy_m)))


def detection_bound(mission: Mission, *, ctx: Context | None = None, duration_s: float | None = None,
                    rel_tol: float = 0.05) -> DetectionBound:
    """The lower bound on J for the mission's prior, camera and time samples, over paths of ``v_max t_f``."""
    ctx = ctx or build_context(mission)
    if ctx.prior is None:
        raise ValueError("a bound on J needs a mission with a target prior (target.kind 'unknown', 'beta', 'grid' ...)")
    tf = duration_s if duration_s is not None else mission.nominal_duration_s
    k = mission.planner.time_samples
    dt = tf / (k - 1)
    weights = np.sort(ctx.prior.ravel())[::-1]
    weights = weights[weights > 0.0] / float(weights.sum())
    f_max = float(weights[0])
    rate = _rate_sum_cached(ctx.sensor, ctx.grid.dx_m, ctx.grid.dy_m, None, rel_tol)
    detection = _rate_sum_cached(ctx.sensor, ctx.grid.dx_m, ctx.grid.dy_m, dt, rel_tol)
    exposure = k * dt * f_max * rate.upper
    path = mission.limits.v_max_m_s * tf
    seen = min(seen_cells_max(path, ctx.sensor.range_max_m, ctx.grid.dx_m, ctx.grid.dy_m), len(weights))
    mass = float(weights[:seen].sum())
    j_spread = 1.0 - mass * (1.0 - math.exp(-exposure / mass)) if mass > 0 else 1.0
    j_per_pose = max(1.0 - k * f_max * detection.upper, 0.0)
    return DetectionBound(j_lower=max(j_spread, j_per_pose), j_spread=j_spread, j_per_pose=j_per_pose,
                          rate_sum=rate, detection_sum=detection, exposure_max=exposure, seen_mass_max=mass,
                          path_m=path, duration_s=tf)


@functools.lru_cache(maxsize=16)
def _rate_sum_cached(sensor: SensorModel, dx_m: float, dy_m: float, exposure_s: float | None,
                     rel_tol: float) -> RateSumBound:
    """:func:`lattice_rate_sum_max` once per camera, grid spacing and exposure (missions often share them)."""
    return lattice_rate_sum_max(sensor, dx_m, dy_m, exposure_s=exposure_s, rel_tol=rel_tol)
