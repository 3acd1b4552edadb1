"""Sweeps over the likeliest part of the prior: the starts of long plans (:mod:`planner.planning.windowed`).

Two families of boustrophedon polylines, flown at constant speed with
idealised turns and scored by J on the mission's own samples:

- the *box* sweep: lanes over the bounding box of the cells that hold the
  likeliest ``fraction`` of the prior's mass (the survey a crew would fly, and
  the reference of issue 18);
- the *region* sweep: the same lanes, each cut to the extent of those cells
  within its band, so corners of the box and gaps between likely areas cost no
  lane length.

A sweep shorter than the flight is flown again backwards (a second pass over
the likeliest cells), so no second of the battery is left unused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.patterns.lawnmower import sample_polyline
from planner.program.context import Context
from planner.program.objective import DetectionObjective

FRACTIONS = (0.25, 0.35, 0.45, 0.55, 0.65, 0.75, 0.85)
SPACING_FACTORS = (1.0, 1.25, 1.5)  # lane spacing in camera half-widths
MAX_REPEATS = 100  # passes over a short sweep, at most


@dataclass(frozen=True)
class Sweep:
    """One scored sweep: J, how it was built, and its polyline ``(k, 2)``."""

    objective: float
    kind: str  # "box" or "region"
    fraction: float
    along: str
    spacing_m: float
    path_m: np.ndarray


def camera_half_width(ctx: Context) -> float:
    """Half the camera's swath across the track (m): ``range_max sin(fov / 2)``, the range for fov >= 180 deg."""
    s = ctx.sensor
    return s.range_max_m * (math.sin(0.5 * s.fov_rad) if s.fov_rad < math.pi else 1.0)


def likeliest_mask(prior: np.ndarray, fraction: float) -> np.ndarray:
    """Cells ``(ny, nx)`` holding the likeliest ``fraction`` of the mass (the heaviest first)."""
    flat = prior.ravel()
    order = np.argsort(flat)[::-1]
    cum = np.cumsum(flat[order])
    count = int(np.searchsorted(cum, fraction * cum[-1])) + 1
    mask = np.zeros(flat.shape, dtype=bool)
    mask[order[:count]] = True
    return mask.reshape(prior.shape)


def sweep_polyline(
    start: np.ndarray, xs: np.ndarray, ys: np.ndarray, mask: np.ndarray, *, spacing_m: float, along: str,
    cut: bool, length_m: float, shift_m: float = 0.0,
) -> np.ndarray:
    """Boustrophedon vertices ``(k, 2)`` from ``start`` over the cells of ``mask`` ``(ny, nx)``.

    Lanes run along x (``along='x'``) or y, ``spacing_m`` apart, over the
    bounding box of the mask (``cut`` False) or cut to the mask's extent within
    each lane's band (``cut`` True), shifted across by ``shift_m``. The sweep
    begins at the corner nearest the start and is flown back and forth until it
    is ``length_m`` long (0: once).
    """
    if along == "y":
        flipped = sweep_polyline(start[::-1], ys, xs, mask.T, spacing_m=spacing_m, along="x", cut=cut,
                                 length_m=length_m, shift_m=shift_m)
        return flipped[:, ::-1].copy()
    rows, cols = np.nonzero(mask)  # lanes along x: bands of rows (y)
    y_lo, y_hi = float(ys[rows].min()), float(ys[rows].max())
    x_lo, x_hi = float(xs[cols].min()), float(xs[cols].max())
    count = max(1, int(math.ceil((y_hi - y_lo) / spacing_m)))
    offsets = 0.5 * (y_lo + y_hi) + (np.arange(count) - 0.5 * (count - 1)) * spacing_m + shift_m
    lanes = []
    for y in offsets[(offsets >= y_lo - 0.5 * spacing_m) & (offsets <= y_hi + 0.5 * spacing_m)]:
        if cut:
            band = np.abs(ys[rows] - y) <= 0.5 * spacing_m
            if not band.any():
                continue
            lanes.append((float(y), float(xs[cols[band]].min()), float(xs[cols[band]].max())))
        else:
            lanes.append((float(y), x_lo, x_hi))
    if abs(start[1] - lanes[-1][0]) < abs(start[1] - lanes[0][0]):
        lanes = lanes[::-1]
    left_first = abs(start[0] - lanes[0][1]) <= abs(start[0] - lanes[0][2])
    ys_, lo_, hi_ = (np.array(v, dtype=float) for v in zip(*lanes, strict=True))
    # a turn joins two lanes at one side: both end where the longer one does, so the turn is a
    # plain step across (a semicircle once filleted), never a diagonal dash
    for k in range(len(lanes) - 1):
        if (k % 2 == 0) == left_first:  # lane k ends on the high side
            hi_[k] = hi_[k + 1] = max(hi_[k], hi_[k + 1])
        else:
            lo_[k] = lo_[k + 1] = min(lo_[k], lo_[k + 1])
    pts = []
    for k in range(len(lanes)):
        ends = (lo_[k], hi_[k]) if (k % 2 == 0) == left_first else (hi_[k], lo_[k])
        pts += [(ends[0], ys_[k]), (ends[1], ys_[k])]
    once = np.array(pts)
    path = [np.asarray(start, dtype=float)[None, :], once]
    one_pass = float(np.linalg.norm(np.diff(once, axis=0), axis=1).sum())
    total = float(np.linalg.norm(once[0] - start)) + one_pass
    repeats = min(int(math.ceil(max(length_m - total, 0.0) / one_pass)), MAX_REPEATS) if one_pass >= 1.0 else 0
    for k in range(repeats):  # back over the same lanes, then forward again
        path.append(once[::1 if k % 2 else -1][1:])
    return np.concatenate(path)


def best_sweeps(
    ctx: Context, objective: DetectionObjective, *, speed_m_s: float, kinds: tuple[str, ...] = ("box", "region"),
) -> list[Sweep]:
    """Every (kind, fraction, direction, spacing) sweep scored by J, best first.

    ``objective`` is J on the mission's grid and time samples (its grid path);
    the polylines are flown at ``speed_m_s`` with idealised turns.
    """
    m = ctx.mission
    tf = m.nominal_duration_s
    times = np.linspace(0.0, tf, m.planner.time_samples)
    half = camera_half_width(ctx)
    xs, ys = ctx.grid.xs, ctx.grid.ys
    out = []
    for fraction in FRACTIONS:
        mask = likeliest_mask(ctx.target_prior(), fraction)
        for kind in kinds:
            for along in ("x", "y"):
                for factor in SPACING_FACTORS:
                    path = sweep_polyline(ctx.start, xs, ys, mask, spacing_m=factor * half, along=along,
                                          cut=kind == "region", length_m=speed_m_s * tf)
                    poses, psi = sample_polyline(path, speed_m_s, times)
                    value = objective.value_of_poses(poses, psi, tf)
                    out.append(Sweep(value, kind, fraction, along, factor * half, path))
    return sorted(out, key=lambda s: s.objective)


def timed_poses(path_m: np.ndarray, speed_m_s: float, turn_rate_rad_s: float, times_s: np.ndarray, *,
                turn_share: float = 0.6) -> np.ndarray:
    """Positions ``(K, 2)`` at ``times_s`` flying the polyline ``(k, 2)`` with filleted corners.

    Each corner becomes a circular arc tangent to both legs, as wide as half
    the shorter leg allows (a U-turn between lanes becomes a semicircle); the
    vehicle flies the straights at ``speed_m_s`` and every arc at no more than
    ``turn_share`` ``turn_rate_rad_s`` times its radius, so the turn rate stays within the
    limit. After the end of the path it stays there.
    """
    pts = np.asarray(path_m, dtype=float)
    legs = np.diff(pts, axis=0)
    length = np.linalg.norm(legs, axis=1)
    keep = np.concatenate([[True], length > 1e-9])
    pts = pts[keep]
    legs = np.diff(pts, axis=0)
    length = np.linalg.norm(legs, axis=1)
    if len(length) == 0:
        return np.repeat(pts[:1], len(times_s), axis=0)
    unit = legs / length[:, None]
    d_in, d_out = unit[:-1], unit[1:]  # at the interior vertices
    cos_t = np.clip((d_in * d_out).sum(axis=1), -1.0, 1.0)
    theta = np.arccos(cos_t)  # turning angle
    half_tan = np.tan(0.5 * np.minimum(theta, math.pi - 1e-6))
    tangent = 0.5 * np.minimum(length[:-1], length[1:])  # each fillet takes at most half of either leg
    turning = theta > 1e-6
    radius = np.where(turning, tangent / np.where(turning, half_tan, 1.0), np.inf)
    tangent = np.where(turning, tangent, 0.0)
    cross = d_in[:, 0] * d_out[:, 1] - d_in[:, 1] * d_out[:, 0]
    # dense points with the speed of the piece that ends at each: straights, then arcs, vertex by vertex
    chunks, speeds = [pts[:1]], [np.zeros(1)]
    for v in range(len(pts) - 1):  # a loop over the polyline's vertices, tens to hundreds
        end = pts[v + 1] - (tangent[v] * unit[v] if v < len(tangent) else 0.0)
        chunks.append(end[None])
        speeds.append(np.array([speed_m_s]))
        if v < len(tangent) and turning[v]:
            r = radius[v]
            side = 1.0 if cross[v] > 0 else -1.0
            normal = side * np.array([-unit[v, 1], unit[v, 0]])
            centre = end + r * normal
            steps = max(2, int(math.ceil(theta[v] / (math.pi / 16))))
            angles = np.linspace(0.0, theta[v], steps + 1)[1:]
            start_vec = end - centre
            c, s = np.cos(side * angles), np.sin(side * angles)
            arc = centre + np.stack([c * start_vec[0] - s * start_vec[1], s * start_vec[0] + c * start_vec[1]], axis=1)
            chunks.append(arc)
            speeds.append(np.full(steps, min(speed_m_s, turn_share * turn_rate_rad_s * r)))
    dense = np.concatenate(chunks)
    speed = np.concatenate(speeds)
    step = np.linalg.norm(np.diff(dense, axis=0), axis=1)
    clock = np.concatenate([[0.0], np.cumsum(step / np.maximum(speed[1:], 1e-6))])
    t = np.clip(times_s, 0.0, clock[-1])
    return np.stack([np.interp(t, clock, dense[:, 0]), np.interp(t, clock, dense[:, 1])], axis=1)
