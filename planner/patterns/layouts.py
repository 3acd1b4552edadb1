"""Pattern layouts: the candidates of a ``planner.pattern`` block, from the camera and the prior.

An explicit kind gives one layout (missing parameters from the camera and the
prior); ``auto`` gives many, in two stages: parallel tracks over the bounding
box of the cells holding the likeliest X % of the prior (X in
:data:`MASS_FRACTIONS`), along and across it, ``FIRST_SPACING`` sweep widths
apart, plus expanding squares and sectors around the likeliest cell; then
the best ``REFINE_TOP`` track layouts at ``REFINE_SPACINGS`` sweep widths; then, for a
prior, graded parallel tracks (:mod:`planner.patterns.graded`: lanes closer where the
prior is dense, over its level set rather than a box).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import numpy as np

from estimator.sensor import SensorModel
from planner.formats.pattern_spec import (
    AutoPattern,
    CreepingLine,
    ExpandingSquare,
    ParallelTrack,
    PatternSpec,
    Sector,
)
from planner.patterns import graded, iamsar
from planner.patterns.flight import (
    AREA_MARGIN_M,
    Layout,
    cruise,
    edge_margin,
    keep_out,
    region_of,
    turn_room,
)
from planner.program.context import Context

MASS_FRACTIONS = (0.25, 0.35, 0.45, 0.55, 0.7, 0.85, 1.0)
FIRST_SPACING = 1.4  # stage one: tracks this many sweep widths apart (time is short of full coverage)
REFINE_TOP = 3  # stage two: the best stage-one track layouts ...
REFINE_SPACINGS = (1.0, 1.2, 1.7, 2.0)  # ... at these many sweep widths
SQUARE_SPACINGS = (1.0, 1.4, 1.8)


def sweep_width_m(sensor: SensorModel, speed_m_s: float, *, step_m: float = 0.5) -> float:
    """The camera's effective sweep width (m): ``W = integral (1 - exp(-E(y))) dy`` across track.

    ``E(y)`` is the exposure of a cell at lateral offset ``y`` from a long
    straight track flown at ``speed_m_s``: ``integral r dx / v`` along it
    (the rate ``r`` of eq. 3.14-3.16 in the vehicle's frame). This is search
    theory's sweep width: a track spacing of ``W`` detects, summed over the
    cells, as much as a perfect sensor of width ``W``.
    """
    reach = sensor.range_max_m
    xs = np.arange(-reach, reach + step_m, step_m)
    ys = np.arange(-reach, reach + step_m, step_m)
    gx, gy = np.meshgrid(xs, ys)
    cells = np.stack([gx.ravel(), gy.ravel()], axis=1)
    rate = sensor.rate(np.zeros((1, 2)), np.zeros(1), cells)[0].reshape(gy.shape)
    exposure = rate.sum(axis=1) * step_m / speed_m_s  # (len(ys),)
    return float((1.0 - np.exp(-exposure)).sum() * step_m)


def likely_box(ctx: Context, fraction: float) -> tuple[float, float, float, float]:
    """Bounding box ``(x0, x1, y0, y1)`` of the fewest cells holding ``fraction`` of the prior, half a cell wider."""
    flat = np.asarray(ctx.prior, dtype=float).ravel()
    order = np.argsort(flat)[::-1]
    count = int(np.searchsorted(np.cumsum(flat[order]), fraction * flat.sum() - 1e-12) + 1)
    cells = ctx.grid.cells_xy[order[:count]]
    hx, hy = 0.5 * ctx.grid.dx_m, 0.5 * ctx.grid.dy_m
    x0, x1, y0, y1 = ctx.area
    return (max(x0, float(cells[:, 0].min()) - hx), min(x1, float(cells[:, 0].max()) + hx),
            max(y0, float(cells[:, 1].min()) - hy), min(y1, float(cells[:, 1].max()) + hy))


def likeliest_cell(ctx: Context) -> np.ndarray:
    if ctx.prior is None:
        x0, x1, y0, y1 = ctx.area
        return np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    return ctx.grid.cells_xy[int(np.argmax(ctx.prior.ravel()))].copy()


def layouts_for(ctx: Context, spec: PatternSpec, *, spacing_m: float) -> list[Layout]:
    """The candidate layouts of a pattern block (one for an explicit kind with every parameter; many for ``auto``)."""
    accel = spec.accel_max_m_s2
    start = ctx.start
    radius = cruise(ctx, accel)[1]
    inset = radius + edge_margin(radius) + AREA_MARGIN_M  # a Dubins turn reaches one radius beyond a track end
    tf = ctx.mission.nominal_duration_s
    reach = 2.0 * ctx.mission.limits.v_max_m_s * tf
    if isinstance(spec, ParallelTrack | CreepingLine):
        box = None if spec.box_m is None else (spec.box_m.x_min_m, spec.box_m.x_max_m, spec.box_m.y_min_m, spec.box_m.y_max_m)
        region = region_of(ctx, box, spec.polygon_m)
        room = turn_room(region_of(ctx, None), radius)
        spacing = spec.spacing_m or spacing_m
        if isinstance(spec, ParallelTrack):
            track = spec.track_deg if spec.track_deg is not None else iamsar.long_axis_deg(region)
            lanes = iamsar.parallel_track(region, spacing_m=spacing, track_deg=track, start=start, end_inset_m=inset,
                                          min_gap_m=2 * radius, keep_out=keep_out(ctx, radius), room=room)
            params: dict[str, Any] = {"spacing_m": spacing, "track_deg": track}
        else:
            lanes = iamsar.creeping_line(region, spacing_m=spacing, creep_deg=spec.creep_deg, start=start, end_inset_m=inset,
                                         min_gap_m=2 * radius, keep_out=keep_out(ctx, radius), room=room)
            params = {"spacing_m": spacing, "creep_deg": spec.creep_deg}
        return [Layout(f"{spec.kind} {_params_text(params)}", spec.kind, {**params, "box": box, "accel_max_m_s2": accel},
                       tuple(lanes))]
    if isinstance(spec, ExpandingSquare):
        datum = np.asarray(spec.datum_m, dtype=float) if spec.datum_m is not None else likeliest_cell(ctx)
        spacing = spec.spacing_m or spacing_m
        pts = _inside_prefix(ctx, _roomy_start(iamsar.expanding_square(
            datum, spacing_m=spacing, first_leg_deg=spec.first_leg_deg, reach_m=reach), radius), inset)
        params = {"datum_m": datum.tolist(), "spacing_m": spacing, "first_leg_deg": spec.first_leg_deg}
        return [Layout(f"expanding_square {_params_text(params)}", spec.kind, {**params, "accel_max_m_s2": accel}, (pts,))]
    if isinstance(spec, Sector):
        datum = np.asarray(spec.datum_m, dtype=float) if spec.datum_m is not None else likeliest_cell(ctx)
        pts = iamsar.sector(datum, radius_m=spec.radius_m, first_leg_deg=spec.first_leg_deg)
        params = {"datum_m": datum.tolist(), "radius_m": spec.radius_m, "first_leg_deg": spec.first_leg_deg}
        return [Layout(f"sector {_params_text(params)}", spec.kind, {**params, "accel_max_m_s2": accel}, (pts,))]
    if isinstance(spec, AutoPattern):
        return _auto_layouts(ctx, spacing_m=spacing_m, accel=accel, reach=reach, inset=inset, radius=radius)
    raise TypeError(f"unknown pattern kind {type(spec).__name__}")


def _roomy_start(pts: np.ndarray, radius: float) -> np.ndarray:
    """The expanding square from its first corner whose next leg has room for two turns of ``radius``.

    The innermost legs (one spacing) are shorter than two turn radii when the
    spacing is below ``2 r``; the camera, looking ahead, sees the datum from
    the first wider ring.
    """
    legs = np.hypot(*np.diff(pts, axis=0).T)
    roomy = np.flatnonzero(legs[1:] >= 2 * radius - 1e-9)
    first = int(roomy[0]) if len(roomy) else 0
    return pts[first:]


def _inside_prefix(ctx: Context, pts: np.ndarray, margin: float) -> np.ndarray:
    """The way points up to the first one closer than ``margin`` to the area's edge (at least the first two)."""
    ok = np.array([iamsar.inside(region_of(ctx, None), p[None], margin_m=margin) for p in pts])
    bad = np.flatnonzero(~ok)
    stop = len(pts) if not len(bad) else max(2, int(bad[0]))
    return pts[:stop]


def _params_text(params: dict[str, Any]) -> str:
    parts = []
    for k, v in params.items():
        if v is None:
            continue
        if isinstance(v, list):
            parts.append(f"{k} [{', '.join(f'{c:.0f}' for c in v)}]")
        else:
            parts.append(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}")
    return ", ".join(parts)


def _auto_layouts(ctx: Context, *, spacing_m: float, accel: float | None, reach: float, inset: float,
                  radius: float) -> list[Layout]:
    """Stage one of ``auto``: every likeliest box, both track directions, at ``FIRST_SPACING`` sweep widths;
    expanding squares and sectors around the likeliest cell."""
    out: list[Layout] = []
    seen: set[tuple[float, ...]] = set()
    for fraction in MASS_FRACTIONS:
        box = likely_box(ctx, fraction)
        key = tuple(round(b, 3) for b in box)
        if key in seen:
            continue
        seen.add(key)
        long_deg = iamsar.long_axis_deg(region_of(ctx, box))
        for track in (long_deg, long_deg + 90.0):
            lay = _track_layout(ctx, box, fraction, track % 360.0, FIRST_SPACING * spacing_m, accel=accel,
                                inset=inset, radius=radius)
            if lay is not None:
                out.append(lay)
    datum = likeliest_cell(ctx)
    for factor in SQUARE_SPACINGS:
        spacing = factor * spacing_m
        pts = _inside_prefix(ctx, _roomy_start(iamsar.expanding_square(
            datum, spacing_m=spacing, first_leg_deg=0.0, reach_m=reach), radius), inset)
        params = {"datum_m": datum.tolist(), "spacing_m": spacing}
        out.append(Layout(f"expanding_square {_params_text(params)}", "expanding_square",
                          {**params, "accel_max_m_s2": accel}, (pts,)))
    for fraction in (0.55, 0.85):
        x0, x1, y0, y1 = likely_box(ctx, fraction)
        sector_r = 0.5 * max(x1 - x0, y1 - y0)
        params = {"datum_m": datum.tolist(), "radius_m": sector_r, "mass_fraction": fraction}
        out.append(Layout(f"sector {_params_text(params)}", "sector", {**params, "accel_max_m_s2": accel},
                          (iamsar.sector(datum, radius_m=sector_r, first_leg_deg=0.0),)))
    return out


def _track_layout(ctx: Context, box: tuple[float, float, float, float], fraction: float, track: float,
                  spacing: float, *, accel: float | None, inset: float, radius: float) -> Layout | None:
    try:
        lanes = iamsar.parallel_track(region_of(ctx, box), spacing_m=spacing, track_deg=track, start=ctx.start,
                                      end_inset_m=inset, min_gap_m=2 * radius, keep_out=keep_out(ctx, radius),
                                      room=turn_room(region_of(ctx, None), radius))
    except ValueError:
        return None
    params = {"spacing_m": spacing, "track_deg": track, "mass_fraction": fraction}
    return Layout(f"parallel_track {_params_text(params)}", "parallel_track",
                  {**params, "box": box, "accel_max_m_s2": accel}, tuple(lanes))


def refined(ctx: Context, scored: list[tuple[float, Layout]], *, spacing_m: float, accel: float | None) -> list[Layout]:
    """Stage two of ``auto``: the best ``REFINE_TOP`` track layouts of stage one at ``REFINE_SPACINGS`` sweep widths."""
    radius = cruise(ctx, accel)[1]
    inset = radius + edge_margin(radius) + AREA_MARGIN_M
    tracks = [lay for _, lay in sorted(scored, key=lambda item: item[0]) if lay.kind == "parallel_track"]
    out = []
    for lay in tracks[:REFINE_TOP]:
        for factor in REFINE_SPACINGS:
            new = _track_layout(ctx, lay.params["box"], lay.params["mass_fraction"], lay.params["track_deg"],
                                factor * spacing_m, accel=accel, inset=inset, radius=radius)
            if new is not None:
                out.append(new)
    return out



GRADED_SHARES = (1.0,)  # graded layouts fill this share of the path v t_f with lanes and turns


def graded_layouts(ctx: Context, *, accel: float | None, deadline: float | None = None) -> Iterator[Layout]:
    """Stage three of ``auto``: graded parallel tracks (:mod:`planner.patterns.graded`) along the grid's axes
    and the prior's principal axis, built one at a time; none is built past ``deadline`` (``time.perf_counter()``)."""
    if ctx.prior is None:
        return
    v, radius = cruise(ctx, accel)
    inset = radius + edge_margin(radius) + AREA_MARGIN_M
    region = region_of(ctx, None)
    ko = keep_out(ctx, radius)
    path_m = v * ctx.mission.nominal_duration_s
    for track in _graded_directions(ctx):
        for share in GRADED_SHARES:
            if deadline is not None and time.perf_counter() > deadline:
                return
            lay = graded.graded_layout(ctx, region, ko, track_deg=track, speed_m_s=v, radius_m=radius,
                                       end_inset_m=inset, length_m=share * path_m, accel=accel,
                                       label_extra=f", path share {share:g}", deadline=deadline)
            if lay is not None:
                yield lay


def _graded_directions(ctx: Context) -> list[float]:
    """Compass directions of graded tracks: north and east (the grid's axes), and the prior's long axis."""
    prior = ctx.target_prior().ravel()
    xy = ctx.grid.cells_xy
    mean = prior @ xy
    d = xy - mean
    cov = (d * prior[:, None]).T @ d
    w, vecs = np.linalg.eigh(cov)
    major = vecs[:, int(np.argmax(w))]
    deg = float(np.degrees(np.arctan2(major[0], major[1]))) % 180.0  # compass of the long axis
    out = [0.0, 90.0]
    if w.max() > 1.2 * w.min() and min(abs(deg - a) % 180.0 for a in (0.0, 90.0, 180.0)) > 10.0:
        out.append(deg)
    return out
