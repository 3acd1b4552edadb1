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
SPACING_FACTORS = (1.0, 1.25, 1.5, 2.0)  # lane spacing in camera half-widths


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
    pts = []
    for k, (y, a, b) in enumerate(lanes):
        ends = (a, b) if (k % 2 == 0) == left_first else (b, a)
        pts += [(ends[0], y), (ends[1], y)]
    once = np.array(pts)
    path = [np.asarray(start, dtype=float)[None, :], once]
    total = float(np.linalg.norm(once[0] - start) + np.linalg.norm(np.diff(once, axis=0), axis=1).sum())
    one_pass = float(np.linalg.norm(np.diff(once, axis=0), axis=1).sum())
    forward = False
    while total < length_m and one_pass > 0.0:
        path.append(once[::1 if forward else -1][1:])
        total += one_pass
        forward = not forward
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
        mask = likeliest_mask(ctx.prior, fraction)
        for kind in kinds:
            for along in ("x", "y"):
                for factor in SPACING_FACTORS:
                    path = sweep_polyline(ctx.start, xs, ys, mask, spacing_m=factor * half, along=along,
                                          cut=kind == "region", length_m=speed_m_s * tf)
                    poses, psi = sample_polyline(path, speed_m_s, times)
                    value = objective.value_of_poses(poses, psi, tf)
                    out.append(Sweep(value, kind, fraction, along, factor * half, path))
    return sorted(out, key=lambda s: s.objective)
