"""Graded parallel tracks: lanes closer where the prior is dense, certified like every pattern, and better than
uniform spacing on a peaked prior."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from planner import build_context, parse_mission
from planner.patterns import (
    best_pattern,
    compile_layout,
    graded,
    graded_layouts,
    likely_box,
    likely_box_lawnmower,
    sweep_width_m,
)

WIDE = Path(__file__).resolve().parents[2] / "gcs" / "scenarios" / "wide"
N = 31  # grid nodes per axis: 20 m cells over 600 m


def _peaked_mission() -> dict:
    """600 m square, 4 minutes at 10 m/s, a 40 m camera; a grid prior with a sharp peak and a wide shoulder."""
    xs = np.linspace(0.0, 600.0, N)
    gx, gy = np.meshgrid(xs, xs)
    peak = np.exp(-((gx - 380) ** 2 + (gy - 330) ** 2) / (2 * 45.0**2))
    shoulder = 0.15 * np.exp(-((gx - 300) ** 2 + (gy - 300) ** 2) / (2 * 150.0**2))
    return {
        "name": "graded-peak",
        "area": {"x_min_m": 0, "x_max_m": 600, "y_min_m": 0, "y_max_m": 600},
        "flight_altitude_m": 40,
        "obstacles": [],
        "safety_distance_m": 1.0,
        "vehicle": {"v_min_m_s": 0.0, "v_max_m_s": 10.0, "turn_rate_max_deg_s": 45.0},
        "sensor": {"fov_deg": 90, "range_min_m": 0, "range_max_m": 40, "shape_alpha": 3, "false_alarm_ratio": 0.1},
        "target": {"kind": "grid", "values": (peak + shoulder).round(8).tolist()},
        "start": {"position_m": [20.0, 20.0], "heading_deg": 45.0},
        "duration_s": 240.0,
        "planner": {"degree": "auto", "segments": "auto", "grid_points": N, "time_samples": 121},
    }


def test_graded_lanes_are_denser_at_the_peak_and_absent_in_the_tails():
    ctx = build_context(parse_mission(_peaked_mission()))
    lays = list(graded_layouts(ctx, accel=None))
    assert lays and all(lay.kind == "graded_track" for lay in lays)
    lay = lays[0]  # along north: lanes at constant x
    xs = np.array([track[0, 0] for track in lay.tracks])
    assert np.allclose([track[0, 0] for track in lay.tracks], [track[1, 0] for track in lay.tracks])
    # every lane lies within the prior's likely part, none over the empty west and east edges
    assert xs.min() > 100.0 and xs.max() < 560.0
    # lanes near the peak (x 380) are closer together than the average spacing of the whole layout
    order = np.sort(xs)
    gaps = np.diff(order)
    near = np.abs(0.5 * (order[1:] + order[:-1]) - 380.0) < 60.0
    assert near.any() and gaps[near].mean() <= gaps.mean() + 1e-9


def test_a_graded_pattern_is_certified_and_beats_uniform_spacing_on_a_peaked_prior():
    mission = parse_mission(_peaked_mission())
    ctx = build_context(mission)
    graded_plans = [compile_layout(ctx, lay) for lay in graded_layouts(ctx, accel=None)]
    certified = [p for p in graded_plans if p.feasible]
    assert certified, [p.candidate.violations for p in graded_plans]
    best_graded = min(p.objective for p in certified)
    # the uniform-spacing lawnmower a crew would fly: parallel tracks one sweep width apart over the likeliest
    # box (the region of the cells holding 70 % of the mass), both directions
    v = 0.975 * mission.limits.v_max_m_s
    x0, x1, y0, y1 = likely_box(ctx, 0.7)
    uniform = []
    for track in (0, 90):
        data = _peaked_mission()
        data["planner"]["pattern"] = {"kind": "parallel_track", "spacing_m": sweep_width_m(ctx.sensor, v),
                                      "track_deg": track,
                                      "box_m": {"x_min_m": x0, "x_max_m": x1, "y_min_m": y0, "y_max_m": y1}}
        spec = parse_mission(data).planner.pattern
        assert spec is not None
        plan = best_pattern(ctx, spec)
        assert plan.feasible
        uniform.append(plan.objective)
    assert best_graded < min(uniform), (best_graded, uniform)


def test_lateral_exposure_is_the_camera_swath_and_symmetric():
    ctx = build_context(parse_mission(_peaked_mission()))
    offsets = np.arange(-40.0, 41.0, 2.0)
    e = graded.lateral_exposure(ctx.sensor, 10.0, offsets)
    assert np.allclose(e, e[::-1]) and e.argmax() == len(offsets) // 2
    assert e[0] == 0.0 and e[-1] == 0.0  # nothing beyond the range
    # integral (1 - e^-E) is the sweep width the lawnmower's spacing comes from
    assert abs((1 - np.exp(-e)).sum() * 2.0 - sweep_width_m(ctx.sensor, 10.0)) < 2.0


@pytest.mark.slow
def test_on_the_two_area_grid_prior_the_best_pattern_is_graded_and_beats_the_box_lawnmower():
    mission = parse_mission(json.loads((WIDE / "wide-1.5km-grid-15min.json").read_text()))
    ctx = build_context(mission)
    pp = best_pattern(ctx)
    mower = likely_box_lawnmower(mission, ctx=ctx)
    assert pp.feasible and pp.layout.kind == "graded_track", pp.layout.label
    # measured 0.821 x the lawnmower over the likeliest box (the classic patterns' best: 0.896)
    assert pp.objective <= 0.85 * mower.objective, (pp.objective, mower.objective)
