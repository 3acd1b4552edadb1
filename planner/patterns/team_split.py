"""Splitting the likely area between a team's vehicles, and the split-area lawnmowers a crew would fly.

A team's vehicles get strips of one box (the likeliest part of the prior), cut across one axis, each
strip's width in proportion to the vehicle's search capacity ``v_max * W`` (speed times the camera's
sweep width, :func:`planner.patterns.layouts.sweep_width_m`), and the strips given to the vehicles
in the order of their starts along that axis (so no two vehicles cross to reach their strips). The
cut lines extend over the whole area: every cell belongs to one vehicle's strip
(:func:`strip_masks`), which the team planner uses as each vehicle's first prior.

:func:`split_lawnmowers` is the team's reference survey: every vehicle flies a lawnmower over its strip
of the likeliest box (idealised turns, at its v_max, as :func:`planner.patterns.lawnmower.likely_box_lawnmower`
for one vehicle), the best team J over the box's mass fraction, the cut axis, the lane direction and
the spacing.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from planner.formats.mission import Mission
from planner.patterns import iamsar
from planner.patterns.lawnmower import LIKELY_FRACTIONS, sample_polyline
from planner.patterns.layouts import likely_box, sweep_width_m
from planner.program.context import Context, build_context
from planner.program.objective import DetectionObjective
from planner.program.team_objective import pose_exposure, team_miss

Box = tuple[float, float, float, float]

SPACING_FACTORS = (0.75, 1.0, 1.5, 2.0)  # lane spacings, in camera half widths (as the one-vehicle lawnmower)
SPREAD_TIE_M = 1.0  # starts whose spreads along x and y differ by less than this have no preferred cut axis


@dataclass(frozen=True)
class Split:
    """Strips of ``box`` cut across ``axis`` (0: cut lines at x values, 1: at y values); strip k is vehicle ``order[k]``'s."""

    box: Box
    axis: int
    cuts: tuple[float, ...]  # (V + 1,) cut coordinates along the axis, the box's edges first and last
    order: tuple[int, ...]

    def strip_of(self, vehicle: int) -> Box:
        """The strip ``(x0, x1, y0, y1)`` of ``vehicle`` inside the box."""
        k = self.order.index(vehicle)
        x0, x1, y0, y1 = self.box
        lo, hi = self.cuts[k], self.cuts[k + 1]
        return (lo, hi, y0, y1) if self.axis == 0 else (x0, x1, lo, hi)


def capacities(members: Sequence[Mission], contexts: Sequence[Context]) -> np.ndarray:
    """Search capacity ``v_max * W`` (m^2/s) of every vehicle ``(V,)``: speed times the camera's sweep width."""
    return np.array([m.limits.v_max_m_s * sweep_width_m(c.sensor, m.limits.v_max_m_s)
                     for m, c in zip(members, contexts, strict=True)])


def split(box: Box, axis: int, shares: np.ndarray, starts: np.ndarray) -> Split:
    """Strips of ``box`` across ``axis`` with widths in proportion to ``shares`` ``(V,)``, in the order of ``starts`` ``(V, 2)``."""
    w = np.asarray(shares, dtype=float)
    order = tuple(int(v) for v in np.argsort(starts[:, axis], kind="stable"))
    lo, hi = (box[0], box[1]) if axis == 0 else (box[2], box[3])
    widths = w[list(order)] / w.sum() * (hi - lo)
    cuts = lo + np.concatenate([[0.0], np.cumsum(widths)])
    cuts[-1] = hi
    return Split(box, axis, tuple(float(c) for c in cuts), order)


def start_axis(starts: np.ndarray) -> int | None:
    """The axis along which the starts ``(V, 2)`` spread most (strips in that order need no crossing), or None
    when they spread about equally (within ``SPREAD_TIE_M``)."""
    spread = np.ptp(np.asarray(starts, dtype=float), axis=0)
    if abs(float(spread[0] - spread[1])) <= SPREAD_TIE_M:
        return None
    return int(np.argmax(spread))


def strip_masks(ctx: Context, sp: Split) -> np.ndarray:
    """Bool ``(V, N)``: which grid nodes lie in each vehicle's strip, the cut lines extended over the whole area."""
    coord = ctx.grid.cells_xy[:, sp.axis]
    inner = np.asarray(sp.cuts[1:-1])
    strip = np.searchsorted(inner, coord, side="right")  # (N,) strip index 0 .. V - 1
    owner = np.asarray(sp.order)[strip]
    return owner[None, :] == np.arange(len(sp.order))[:, None]


@dataclass(frozen=True)
class SplitLawnmower:
    """The team's split-area lawnmowers: J, the split, and every vehicle's polyline ``(k, 2)`` (start first)."""

    objective: float
    mass_fraction: float
    split: Split
    track_deg: float
    spacing_factor: float
    paths_m: tuple[np.ndarray, ...]


def _half_width(m: Mission) -> float:
    s = m.sensor
    return s.range_max_m * (math.sin(math.radians(min(s.fov_deg, 180.0)) / 2) if s.fov_deg < 180 else 1.0)


def node_objectives(contexts: Sequence[Context]) -> list[DetectionObjective]:
    """Every vehicle's J on every grid node ``(N,)`` (its own camera, the prior as weights), for exposures per node."""
    out = []
    for ctx in contexts:
        m = ctx.mission
        out.append(DetectionObjective(
            degree=1, time_samples=m.planner.time_samples, sensor=ctx.sensor, obstacles=ctx.obstacles,
            cells_xy=ctx.grid.cells_xy, weights=ctx.target_prior().ravel(), start_psi_rad=m.start_psi_rad,
            grid=ctx.grid))
    return out


def split_lawnmowers(mission: Mission, *, fractions: tuple[float, ...] = LIKELY_FRACTIONS,
                     axes: tuple[int, ...] = (0, 1)) -> SplitLawnmower:
    """Best team J of split-area lawnmowers over the likeliest box (module docstring), on the mission's grid and samples.

    ``axes`` are the cut axes tried (0: strips side by side along x, 1: along y).
    """
    members = mission.members()
    contexts = [build_context(m) for m in members]
    objs = node_objectives(contexts)
    shares = capacities(members, contexts)
    starts = np.array([c.start for c in contexts])
    tf = mission.nominal_duration_s
    times = np.linspace(0.0, tf, mission.planner.time_samples)
    best: SplitLawnmower | None = None
    for fraction in fractions:
        box = likely_box(contexts[0], fraction)
        for axis in axes:
            sp = split(box, axis, shares, starts)
            for track in (0.0, 90.0):
                for factor in SPACING_FACTORS:
                    paths, exposures = [], []
                    for v, (m, obj) in enumerate(zip(members, objs, strict=True)):
                        region = iamsar.box_region(*sp.strip_of(v))
                        tracks = iamsar.parallel_track(region, spacing_m=factor * _half_width(m), track_deg=track,
                                                       start=contexts[v].start)
                        path = np.concatenate([contexts[v].start[None], tracks.reshape(-1, 2)])
                        poses, psi = sample_polyline(path, m.limits.v_max_m_s, times)
                        paths.append(path)
                        exposures.append(pose_exposure(obj, poses, psi, tf))
                    value = team_miss(objs[0].weights, exposures)
                    if best is None or value < best.objective:
                        best = SplitLawnmower(value, fraction, sp, track, factor, tuple(paths))
    if best is None:
        raise ValueError("fractions must name at least one mass fraction")
    return best
