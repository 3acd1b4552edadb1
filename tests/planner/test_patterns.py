"""Search patterns as certified plans: geometry, C2 fillets, certificates against dense sampling, the guard."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import MultiPoint, Polygon

from planner import CompositeTrajectory, MissionError, build_context, parse_mission, plan_mission
from planner.patterns import (
    DEGREE,
    best_pattern,
    certify_pattern,
    compile_path,
    iamsar,
    join_gaps,
    likely_box,
    paths,
    pattern_plan,
    pieces_value,
    sweep_width_m,
)
from planner.planning import guard_pattern

WIDE = Path(__file__).resolve().parents[2] / "gcs" / "scenarios" / "wide"
DENSE = 10_000


def _wide(name: str = "wide-1km-beta-10min", **planner: object) -> dict:
    data = json.loads((WIDE / f"{name}.json").read_text())
    data["planner"].update(planner)
    return data


def _dense_motion(traj: CompositeTrajectory) -> tuple[np.ndarray, ...]:
    """Positions, speeds, turn rates and accelerations at DENSE times (derivatives of every segment)."""
    t = np.linspace(0.0, traj.duration_s, DENSE)
    pos, vel, acc = traj.position(t), traj.velocity(t), traj.acceleration(t)
    speed = np.hypot(vel[:, 0], vel[:, 1])
    turn = np.abs(vel[:, 0] * acc[:, 1] - vel[:, 1] * acc[:, 0]) / np.maximum(speed**2, 1e-12)
    return pos, speed, turn, np.hypot(acc[:, 0], acc[:, 1])


PATTERNS = [
    {"kind": "parallel_track", "spacing_m": 60, "track_deg": 0},
    {"kind": "parallel_track", "spacing_m": 30, "track_deg": 30, "box_m": {"x_min_m": 300, "x_max_m": 900,
                                                                            "y_min_m": 300, "y_max_m": 950}},
    {"kind": "creeping_line", "spacing_m": 50, "creep_deg": 90},
    {"kind": "parallel_track", "spacing_m": 40, "track_deg": 0, "polygon_m": [[300, 300], [900, 350], [950, 800],
                                                                             [600, 950], [350, 700]]},
    {"kind": "expanding_square", "datum_m": [600, 650], "spacing_m": 40},
    {"kind": "sector", "datum_m": [600, 650], "radius_m": 250, "first_leg_deg": 45},
    {"kind": "auto"},
]


@pytest.mark.parametrize("pattern", PATTERNS, ids=lambda p: p["kind"] + (" polygon" if "polygon_m" in p else ""))
def test_each_pattern_is_certified_inside_the_area_and_dense_samples_agree(pattern):
    mission = parse_mission(_wide(pattern=pattern))
    result = plan_mission(mission)
    plan = result.plan
    assert result.success and plan.feasible, result.message
    assert plan.version == 2 and len(plan.segments) > 3
    assert plan.solver.status == "pattern"
    cert, lim = plan.certificate, mission.limits
    assert cert.in_area is True
    pos, speed, turn, accel = _dense_motion(plan.trajectory())
    a = mission.area
    assert (pos[:, 0] >= a.x_min_m).all() and (pos[:, 0] <= a.x_max_m).all()
    assert (pos[:, 1] >= a.y_min_m).all() and (pos[:, 1] <= a.y_max_m).all()
    # the certificate bounds every instant: the dense samples never exceed it
    assert speed.max() <= cert.speed_max_m_s * (1 + 1e-9) + 1e-9
    assert speed.min() >= cert.speed_min_m_s * (1 - 1e-9) - 1e-9
    assert math.degrees(turn.max()) <= cert.turn_rate_max_deg_s * (1 + 1e-6)
    assert accel.max() <= cert.accel_max_m_s2 * (1 + 1e-6)
    # and the certificate meets the vehicle's limits
    assert cert.speed_max_m_s <= lim.v_max_m_s and cert.turn_rate_max_deg_s <= lim.turn_rate_max_deg_s
    # and it is tight: the samples come within a few per cent of the bounds
    assert speed.max() >= 0.97 * cert.speed_max_m_s
    assert math.degrees(turn.max()) >= 0.9 * cert.turn_rate_max_deg_s
    # J is the plan's own J on the mission's grid and time samples
    assert 0.0 < result.objective < 1.0
    assert result.objective == pytest.approx(plan.objective)


def test_parallel_tracks_over_a_polygon_are_cut_to_it():
    triangle = [[200, 200], [900, 300], [500, 900]]
    mission = parse_mission(_wide(pattern={"kind": "parallel_track", "spacing_m": 40, "track_deg": 90,
                                           "polygon_m": triangle}))
    pp = pattern_plan(build_context(mission), mission.planner.pattern)
    assert pp.feasible
    ends = np.concatenate(pp.layout.tracks)
    assert iamsar.inside(Polygon(triangle), ends)  # every track starts and ends inside the triangle
    # east-west tracks across a triangle: their ends follow its slanted sides, so their lengths differ by hundreds of m
    lengths = np.array([float(np.hypot(*(t[-1] - t[0]))) for t in pp.layout.tracks])
    assert lengths.max() - lengths.min() > 300.0
    # and the flight searches the triangle, not its bounding box: the box's corner outside the triangle gets nothing
    pos = CompositeTrajectory.from_pieces(pp.pieces).position(np.linspace(0.0, mission.nominal_duration_s, DENSE))
    corner = np.hypot(pos[:, 0] - 850.0, pos[:, 1] - 850.0)
    assert corner.min() > 150.0


NOTCH = [[0.0, 0.0], [800.0, 0.0], [800.0, 800.0], [400.0, 360.0], [0.0, 800.0]]  # a V cut from the north side


@pytest.mark.parametrize("pattern", [{"kind": "parallel_track", "spacing_m": 60, "track_deg": 0},
                                     {"kind": "parallel_track", "spacing_m": 60, "track_deg": 90},
                                     {"kind": "auto"}], ids=["north", "east", "auto"])
def test_patterns_over_a_concave_area_stay_in_its_polygon(pattern):
    # the tracks are cut to the polygon, not its bounding box, and their ends drawn back where the notch's edges slant
    # across them, so every turn fits (before, north-south tracks left the area at the notch and were refused)
    data = {"version": 2, "name": "notch", "area": {"kind": "polygon", "vertices_m": NOTCH},
            "start": {"position_m": [20, 20]}, "duration_s": 300, "flight_altitude_m": 50,
            "vehicle": {"v_min_m_s": 0.0, "v_max_m_s": 10.0, "turn_rate_max_deg_s": 45.0},
            "sensor": {"fov_deg": 90, "range_min_m": 0, "range_max_m": 40, "shape_alpha": 3, "false_alarm_ratio": 0.1},
            "target": {"kind": "beta", "center_m": [400, 200], "extent_m": [600, 300], "alpha": 2},
            "planner": {"grid_points": 41, "pattern": pattern}}
    result = plan_mission(parse_mission(data))
    assert result.success and result.plan.feasible, result.message
    assert result.plan.certificate.in_area is True
    pos, *_ = _dense_motion(result.plan.trajectory())
    assert Polygon(NOTCH).buffer(1e-6).contains(MultiPoint(pos))
    if pattern.get("track_deg") == 0:  # the tracks west of the notch reach up into the area's north-west horn
        assert pos[:, 1].max() > 600.0


def test_fillets_are_c2_and_respect_speed_turn_rate_and_acceleration():
    v, omega, a_max = 10.0, math.radians(45.0), 3.0
    radius = 1.4 * max(v / omega, v * v / a_max)
    corners = np.array([[0.0, 0.0], [400.0, 0.0], [400.0, 150.0], [100.0, 150.0], [250.0, 400.0]])
    path = paths.fillet(corners, radius)
    kinds = [type(p).__name__ for p in path]
    assert kinds == ["Leg", "Turn", "Leg", "Turn", "Leg", "Turn", "Leg"]
    pieces = compile_path(path, v)
    assert all(len(c) == DEGREE + 1 for c, _ in pieces)
    np.testing.assert_allclose(join_gaps(pieces), 0.0, atol=1e-9)  # position, velocity, acceleration
    bounds = certify_pattern(pieces, hull_degree=40, circles=np.zeros((0, 3)), polygons=(), area=None).worst
    assert bounds.turn_rate_max_rad_s <= omega
    assert bounds.accel_max_m_s2 <= a_max
    assert bounds.speed_max_m_s <= 1.025 * v  # the C2 turn overshoots the cruise speed by about 2 %
    _, speed, turn, accel = _dense_motion(CompositeTrajectory.from_pieces(pieces))
    assert turn.max() <= bounds.turn_rate_max_rad_s * (1 + 1e-6)
    assert accel.max() <= bounds.accel_max_m_s2 * (1 + 1e-6)
    # a straight leg is flown exactly at the cruise speed, a turn's ends with zero acceleration
    leg, t_leg = pieces[0]
    np.testing.assert_allclose(np.diff(leg, axis=0) * DEGREE / t_leg, np.tile([v, 0.0], (DEGREE, 1)), atol=1e-9)


def test_a_pattern_with_an_acceleration_limit_keeps_it():
    pattern = {"kind": "parallel_track", "spacing_m": 80, "track_deg": 90, "accel_max_m_s2": 2.0}
    result = plan_mission(parse_mission(_wide(pattern=pattern)))
    assert result.success
    assert result.plan.certificate.accel_max_m_s2 <= 2.0
    _, _, _, accel = _dense_motion(result.plan.trajectory())
    assert accel.max() <= 2.0


def test_dubins_ways_end_at_the_pose_they_aim_for():
    rng = np.random.default_rng(7)
    for _ in range(20):
        p0, p1 = rng.uniform(0, 300, 2), rng.uniform(0, 300, 2)
        psi0, psi1 = rng.uniform(-math.pi, math.pi, 2)
        way = paths.dubins(p0, psi0, p1, psi1, 20.0)
        end, psi_end = paths.end_pose(way)
        start, psi_start = way[0].at(np.array([0.0]))
        np.testing.assert_allclose(start[0], p0, atol=1e-6)
        np.testing.assert_allclose(end, p1, atol=1e-6)
        assert abs(math.remainder(psi_end - psi1, 2 * math.pi)) < 1e-6
        assert abs(math.remainder(psi_start[0] - psi0, 2 * math.pi)) < 1e-6
        # tangent continuity between the primitives
        for a, b in zip(way[:-1], way[1:], strict=True):
            pa, ha = a.at(np.array([a.length_m]))
            pb, hb = b.at(np.array([0.0]))
            np.testing.assert_allclose(pa, pb, atol=1e-6)
            assert abs(math.remainder(ha[0] - hb[0], 2 * math.pi)) < 1e-6


def test_sampling_a_path_matches_each_primitive():
    path = paths.fillet(np.array([[0.0, 0.0], [300.0, 0.0], [300.0, 40.0], [0.0, 40.0]]), 15.0)
    d = np.linspace(0.0, paths.length(path), 501)
    pts, psi = paths.sample(path, d)
    ends = np.cumsum([p.length_m for p in path])
    for i, di in enumerate(d):  # the loop oracle
        k = min(int(np.searchsorted(ends, di)), len(path) - 1)
        q, h = path[k].at(np.array([di - (ends[k] - path[k].length_m)]))
        np.testing.assert_allclose(pts[i], q[0], atol=1e-9)
        assert abs(math.remainder(psi[i] - h[0], 2 * math.pi)) < 1e-9


def test_tracks_closer_than_two_turn_radii_are_interleaved_with_wide_turns():
    region = iamsar.box_region(0, 1000, 0, 500)
    tracks = iamsar.parallel_track(region, spacing_m=20.0, track_deg=90.0, start=np.array([0.0, 0.0]),
                                   end_inset_m=20.0, min_gap_m=40.0)
    offsets = tracks[:, 0, 1]
    assert len(set(np.round(offsets, 6))) == len(tracks)  # every track flown once
    assert np.diff(np.sort(offsets)).max() <= 20.0 + 1e-9
    assert np.abs(np.diff(offsets)).min() >= 40.0 - 1e-9
    # boustrophedon: each track is flown the other way from the one before
    dirs = np.sign(tracks[:, 1, 0] - tracks[:, 0, 0])
    assert (dirs[1:] == -dirs[:-1]).all()


def test_sweep_width_from_the_camera_and_the_likeliest_box():
    ctx = build_context(parse_mission(_wide()))
    w = sweep_width_m(ctx.sensor, 10.0)
    # a 40 m, 90 degree forward camera: narrower than its footprint's width (2 * 40 sin 45 deg)
    assert 10.0 < w < 2 * 40 * math.sin(math.radians(45))
    assert sweep_width_m(ctx.sensor, 5.0) > w  # slower: more exposure across the track
    boxes = [likely_box(ctx, f) for f in (0.25, 0.5, 0.85, 1.0)]
    areas = [(b[1] - b[0]) * (b[3] - b[2]) for b in boxes]
    assert areas == sorted(areas)
    assert boxes[-1] == pytest.approx(ctx.area, abs=ctx.grid.dx_m)
    x0, x1, y0, y1 = boxes[0]
    assert x0 <= 600 <= x1 and y0 <= 650 <= y1  # the mode is inside the likeliest quarter


def test_the_planner_never_returns_a_plan_worse_than_the_best_pattern():
    mission = parse_mission(_wide(time_budget_s=4.0))
    result = plan_mission(mission)
    assert result.success
    rows = [row for row in result.tried if row["status"] == "pattern"]
    assert len(rows) == 1 and rows[0]["feasible"]
    assert result.objective <= rows[0]["objective"] + 1e-12
    assert result.plan.solver.time_s <= 4.0 * 1.5  # time_budget_s respected (plus the last solve's tail)
    if result.plan.solver.status == "pattern":
        assert "best search pattern" in result.message


def test_pattern_j_is_the_planner_evaluator():
    ctx = build_context(parse_mission(_wide(pattern={"kind": "expanding_square", "spacing_m": 40})))
    pp = pattern_plan(ctx, ctx.mission.planner.pattern)
    assert pp.objective == pytest.approx(pieces_value(ctx, pp.pieces))
    # the same J from the sampled detection exposure of the flown trajectory
    from planner import exposure_by_time

    times = np.linspace(0.0, ctx.mission.nominal_duration_s, ctx.mission.planner.time_samples)
    traj = CompositeTrajectory.from_pieces(pp.pieces)
    exposure = exposure_by_time(traj, times, sensor=ctx.sensor, obstacles=ctx.obstacles,
                                cells_xy=ctx.grid.cells_xy)
    assert float(np.exp(-exposure[-1]) @ ctx.prior.ravel()) == pytest.approx(pp.objective, rel=1e-9)


def test_best_pattern_beats_a_single_sweep_of_the_whole_area():
    ctx = build_context(parse_mission(_wide()))
    best = best_pattern(ctx)
    whole = pattern_plan(ctx, parse_mission(_wide(pattern={"kind": "parallel_track"})).planner.pattern)
    assert best.feasible and whole.feasible
    assert best.objective < whole.objective


@pytest.mark.parametrize(("pattern", "field", "words"), [
    ({"kind": "zigzag"}, "planner.pattern", "does not match"),
    ({"kind": "parallel_track", "spacing_m": -5}, "planner.pattern.spacing_m", "greater than 0"),
    ({"kind": "parallel_track", "spacing_m": True}, "planner.pattern.spacing_m", "boolean"),
    ({"kind": "parallel_track", "lanes": 3}, "planner.pattern.lanes", "unknown key"),
    ({"kind": "sector", "datum_m": [500, 500]}, "planner.pattern.radius_m", "required"),
    ({"kind": "expanding_square", "datum_m": [5000, 5]}, "planner.pattern.datum_m", "outside the area"),
    ({"kind": "creeping_line", "box_m": {"x_min_m": 0, "x_max_m": 2000, "y_min_m": 0, "y_max_m": 10}},
     "planner.pattern.box_m", "not inside the area"),
    ({"kind": "parallel_track", "box_m": {"x_min_m": 50, "x_max_m": 10, "y_min_m": 0, "y_max_m": 10}},
     "planner.pattern.box_m", "x_max_m must exceed"),
    ({"kind": "parallel_track", "polygon_m": [[100, 100], [900, 900], [900, 100], [100, 900]]},
     "planner.pattern.polygon_m", "self-intersection at [500 500]"),
    ({"kind": "parallel_track", "polygon_m": [[100, 100], [100, 100], [500, 800]]}, "planner.pattern.polygon_m",
     "too few points"),
    ({"kind": "creeping_line", "polygon_m": [[100, 100], [900, 100]]}, "planner.pattern.polygon_m", "at least 3"),
    ({"kind": "parallel_track", "polygon_m": [[100, 100], [1500, 100], [500, 800]]},
     "planner.pattern.polygon_m[1]", "[1500.0, 100.0] is outside the area"),
    ({"kind": "parallel_track", "polygon_m": [[100, 100], [900, 100], [500, 800]],
      "box_m": {"x_min_m": 0, "x_max_m": 200, "y_min_m": 0, "y_max_m": 200}}, "planner.pattern", "not both"),
    ({"kind": "sector", "radius_m": 100, "first_leg_deg": 400}, "planner.pattern.first_leg_deg", "less than"),
    ({"kind": "auto", "accel_max_m_s2": float("nan")}, "planner.pattern.accel_max_m_s2", "finite"),
])
def test_bad_pattern_blocks_are_refused_naming_the_field(pattern, field, words):
    with pytest.raises(MissionError) as err:
        parse_mission(_wide(pattern=pattern))
    fields = dict(err.value.errors)
    assert field in fields, err.value.errors
    assert words in fields[field]


def test_a_pattern_needs_a_fixed_duration():
    data = _wide(pattern={"kind": "auto"})
    data["duration_s"] = {"free": True, "min_s": 100, "max_s": 600}
    with pytest.raises(MissionError, match="planner.pattern: a pattern plan needs a fixed duration_s"):
        parse_mission(data)


def test_a_pattern_that_cannot_be_flown_is_refused_naming_it():
    # a sector far larger than the area: its legs leave it
    mission = parse_mission(_wide(pattern={"kind": "sector", "radius_m": 5000}))
    with pytest.raises(MissionError, match="planner.pattern: no pattern can be flown"):
        plan_mission(mission)


def test_the_closed_loop_baseline_is_the_best_certified_pattern():
    from planner import CompareSetup, ReplanSettings, expected_shares, load_mission, with_survey

    mission = load_mission(Path(__file__).resolve().parents[2] / "gcs" / "scenarios" / "detection-2-beta.json")
    ctx = build_context(mission)
    best = guard_pattern(mission, ctx)  # the guard's pattern (its grid resolves the camera: the best pattern)
    straight = (np.array([[5.0, 100.0], [195.0, 100.0]]), 30.0)  # a degree-1 plan along y = 100
    setup = with_survey(CompareSetup(mission=mission, plan_pieces=(straight,), settings=ReplanSettings(),
                                     target_xy_m=None, seed=1))
    assert setup.survey_label == f"pattern: {best.layout.label}"
    assert len(setup.survey_pieces) == len(best.pieces)
    shares = expected_shares(setup)
    # the survey detects far more than a straight line across the area, and at least 1 - J: per frame a
    # cell is missed with 1 - r <= exp(-r dt) (dt = 0.75 s here), the miss of J
    assert shares["pattern"] > shares["open_loop"] + 0.2
    assert shares["pattern"] >= 1.0 - best.objective


def test_tracks_stop_at_an_obstacle_and_the_pattern_flies_around_it():
    data = json.loads((Path(__file__).resolve().parents[2] / "gcs" / "scenarios" / "detection-3-unknown-tf30-ks41.json")
                      .read_text())
    data["planner"]["pattern"] = {"kind": "parallel_track", "spacing_m": 40, "track_deg": 90}
    mission = parse_mission(data)
    result = plan_mission(mission)
    assert result.success, result.message
    cert = result.plan.certificate
    assert cert.clearance_min_m >= mission.safety_distance_m and cert.in_area
    pos, *_ = _dense_motion(result.plan.trajectory())
    (cx, cy, r), = mission.circles()
    assert (np.hypot(pos[:, 0] - cx, pos[:, 1] - cy) - r).min() >= cert.clearance_min_m - 1e-6
    # the tracks on both sides of the obstacle are flown
    assert (pos[:, 0] < cx - r).any() and (pos[:, 0] > cx + r).any()
    np.testing.assert_allclose(pos[-1], mission.goal.position_m, atol=1e-6)  # and it ends at the goal


def test_tracks_a_turn_too_close_for_fly_in_phases_when_padding_blocks_would_add_tracks():
    # ten tracks 20 m apart over a 200 m strip, turns 35 m across: blocks of six would pad them to twelve
    # (two more 560 m tracks); two phases fly the ten asked for, crossing back over the strip once
    region = iamsar.box_region(300, 880, 300, 500)
    tracks = iamsar.parallel_track(region, spacing_m=21.0, track_deg=90.0, start=np.array([20.0, 20.0]),
                                   end_inset_m=20.0, min_gap_m=35.0)
    offsets = tracks[:, 0, 1]
    assert len(tracks) == 10 and len(set(np.round(offsets, 6))) == 10
    assert np.abs(np.diff(offsets)).min() >= 35.0 - 1e-9
    dirs = np.sign(tracks[:, 1, 0] - tracks[:, 0, 0])
    assert (dirs[1:] == -dirs[:-1]).all()
    assert iamsar.phased(10, 2) == [0, 2, 4, 6, 8, 1, 3, 5, 7, 9]


def test_a_region_too_narrow_to_interleave_flies_its_tracks_in_order():
    # 25 m across, tracks 6 m apart, turns 18 m across: no order keeps every turn that wide, so the tracks are
    # flown side by side (each turn a loop) rather than searched for ever (the old padding never stopped growing)
    tracks = iamsar.parallel_track(iamsar.box_region(0, 200, 0, 25), spacing_m=6.25, track_deg=90.0,
                                   start=np.array([0.0, 0.0]), end_inset_m=10.0, min_gap_m=17.7)
    offsets = tracks[:, 0, 1]
    assert len(tracks) == 4
    assert np.allclose(np.abs(np.diff(offsets)), 6.25)
