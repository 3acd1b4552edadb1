"""The lawnmower (boustrophedon) baseline: the pattern a crew would fly without a planner.

Flown by the same vehicle (at its maximum speed) for the same duration, with the
same camera and the same J (docs/maths.md#objective), so the comparison is fair.
To keep the baseline strong we try both lane directions and several lane
spacings and keep the best J; it is also allowed to fly over obstacles (only
their occlusion of the camera counts), which can only flatter it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.formats.mission import Mission
from planner.patterns import iamsar
from planner.patterns.layouts import likely_box
from planner.program.assemble import objective_for
from planner.program.context import Context, build_context
from planner.program.objective import DetectionObjective


@dataclass(frozen=True)
class Lawnmower:
    objective: float
    lanes_along: str
    spacing_m: float
    path_m: np.ndarray  # (k, 2) polyline vertices


def lawnmower_polyline(start: np.ndarray, area: tuple[float, float, float, float], *, spacing_m: float, along: str) -> np.ndarray:
    """Boustrophedon vertices from ``start``: lanes parallel to x (``along='x'``) or y, ``spacing_m`` apart.

    The first lane passes through the start; lanes then step towards the far
    side of the area, and once there sweep back over the near side.
    """
    x0, x1, y0, y1 = area
    axis = 0 if along == "x" else 1
    other = 1 - axis
    lo, hi = (x0, x1) if axis == 0 else (y0, y1)
    olo, ohi = (y0, y1) if axis == 0 else (x0, x1)
    inset = min(spacing_m / 2, (hi - lo) / 4)
    a_lo, a_hi = lo + inset, hi - inset
    s0 = float(start[other])
    direction = 1.0 if (ohi - s0) >= (s0 - olo) else -1.0
    far = np.arange(s0, ohi + 1e-9 if direction > 0 else olo - 1e-9, direction * spacing_m)
    near_start = s0 - direction * spacing_m
    near = np.arange(near_start, olo - 1e-9 if direction > 0 else ohi + 1e-9, -direction * spacing_m)
    offsets = np.concatenate([far, near])
    go_high = abs(float(start[axis]) - a_lo) <= abs(float(start[axis]) - a_hi)
    pts = [np.asarray(start, dtype=float)]
    for off in offsets:
        ends = (a_lo, a_hi) if go_high else (a_hi, a_lo)
        for e in ends:
            p = np.empty(2)
            p[axis] = e
            p[other] = off
            pts.append(p)
        go_high = not go_high
    return np.array(pts)


def sample_polyline(path: np.ndarray, speed_m_s: float, times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Poses ``(K, 2)`` and headings ``(K,)`` flying the polyline at constant speed (stops at its end)."""
    seg = np.diff(path, axis=0)
    length = np.linalg.norm(seg, axis=1)
    keep = length > 1e-9
    seg, length, starts = seg[keep], length[keep], path[:-1][keep]
    cum = np.concatenate([[0.0], np.cumsum(length)])
    dist = np.clip(speed_m_s * times_s, 0.0, cum[-1])
    k = np.clip(np.searchsorted(cum, dist, side="right") - 1, 0, len(length) - 1)
    frac = (dist - cum[k]) / length[k]
    poses = starts[k] + frac[:, None] * seg[k]
    psi = np.arctan2(seg[k, 1], seg[k, 0])
    return poses, psi


def lawnmower(mission: Mission, *, ctx: Context | None = None, duration_s: float | None = None) -> Lawnmower:
    """Best lawnmower J over lane directions and spacings, for the mission's duration."""
    ctx = ctx or build_context(mission)
    tf = duration_s if duration_s is not None else mission.nominal_duration_s
    cells, weights = ctx.weighted_cells()
    obj = DetectionObjective(
        degree=1, time_samples=mission.planner.time_samples, sensor=ctx.sensor, obstacles=ctx.obstacles,
        cells_xy=cells, weights=weights,
    )
    s = mission.sensor
    half_width = s.range_max_m * (math.sin(math.radians(min(s.fov_deg, 180.0)) / 2) if s.fov_deg < 180 else 1.0)
    times = np.linspace(0.0, tf, mission.planner.time_samples)
    tried = []
    for along in ("x", "y"):
        for factor in (0.75, 1.0, 1.5, 2.0):
            spacing = factor * half_width
            path = lawnmower_polyline(ctx.start, ctx.area, spacing_m=spacing, along=along)
            poses, psi = sample_polyline(path, mission.limits.v_max_m_s, times)
            tried.append(Lawnmower(obj.value_of_poses(poses, psi, tf), along, spacing, path))
    return min(tried, key=lambda lm: lm.objective)  # the first of equal ones


LIKELY_FRACTIONS = tuple(round(0.25 + 0.05 * k, 2) for k in range(13))  # 0.25 .. 0.85


@dataclass(frozen=True)
class BoxLawnmower:
    """The reference survey of issue 18: a lawnmower over the likeliest box, idealised turns."""

    objective: float
    mass_fraction: float
    box: tuple[float, float, float, float]
    spacing_m: float
    track_deg: float
    path_m: np.ndarray  # (k, 2) polyline vertices, the start first


def likely_box_lawnmower(mission: Mission, *, ctx: Context | None = None,
                         fractions: tuple[float, ...] = LIKELY_FRACTIONS) -> BoxLawnmower:
    """Best J of a lawnmower over the bounding box of the cells holding the likeliest X of the prior.

    X runs over ``fractions`` (25 to 85 % by default); lanes along x and y at
    the spacings of :func:`lawnmower`; the polyline (from the start straight
    to the nearest lane end, then boustrophedon) is flown at v_max with
    idealised turns (no turn radius, no slowing), J on the mission's grid and
    time samples.
    """
    ctx = ctx or build_context(mission)
    tf = mission.nominal_duration_s
    obj = objective_for(ctx, 1, stage="report")  # J on every cell, windowed pairs on a large grid
    if not isinstance(obj, DetectionObjective):
        raise ValueError(f"the lawnmower baseline needs planner.objective 'detection', got {mission.planner.objective!r}")
    s = mission.sensor
    half_width = s.range_max_m * (math.sin(math.radians(min(s.fov_deg, 180.0)) / 2) if s.fov_deg < 180 else 1.0)
    times = np.linspace(0.0, tf, mission.planner.time_samples)
    best: BoxLawnmower | None = None
    for fraction in fractions:
        box = likely_box(ctx, fraction)
        region = iamsar.box_region(*box)
        for track in (0.0, 90.0):
            for factor in (0.75, 1.0, 1.5, 2.0):
                spacing = factor * half_width
                tracks = iamsar.parallel_track(region, spacing_m=spacing, track_deg=track, start=ctx.start)
                path = np.concatenate([ctx.start[None], tracks.reshape(-1, 2)])
                poses, psi = sample_polyline(path, mission.limits.v_max_m_s, times)
                value = obj.value_of_poses(poses, psi, tf)
                if best is None or value < best.objective:
                    best = BoxLawnmower(value, fraction, box, spacing, track, path)
    if best is None:
        raise ValueError("fractions must name at least one mass fraction")
    return best
