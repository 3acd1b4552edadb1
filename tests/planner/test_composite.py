"""Composite plans: C2 joins, per-segment certificates, plan file v2 (and v1 still read), J across segments."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from planner import PlannerError, WarmStartError
from planner.curves import CompositeTrajectory, Trajectory, bernstein, certify
from planner.formats import (
    MissionError,
    PlanFile,
    load_plan,
    parse_mission,
    plan_to_dict,
    save_plan,
)
from planner.planning import (
    CompositeLayout,
    composite_program,
    make_layout,
    plan_mission,
    split_curve,
)
from planner.program import build_context, objective_for

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "gcs" / "scenarios"


def mission_with(name: str, **planner: object):
    data = json.loads((SCENARIOS / f"{name}.json").read_text())
    data["planner"].update(planner)
    return parse_mission(data)


def random_layout_curve(seed: int, *, segments: int = 4, degree: int = 6, psi: float | None = 0.3):
    rng = np.random.default_rng(seed)
    fractions = tuple(rng.uniform(0.5, 1.5, segments) / 1.0)
    fractions = tuple(f / sum(fractions) for f in fractions)
    layout = CompositeLayout(degree=degree, fractions=fractions, start_m=np.array([5.0, 100.0]), psi0_rad=psi,
                             goal_m=np.array([195.0, 100.0]))
    z = rng.uniform(0.0, 200.0, layout.n_points_vars)
    if psi is not None:
        z[0] = 12.0
    tf = 30.0
    cpts = layout.control_points(z)
    traj = CompositeTrajectory.from_pieces(list(zip(layout.split_segments(cpts), layout.durations(tf), strict=True)))
    return layout, z, traj


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_every_iterate_of_the_layout_is_c2_at_the_joins(seed: int) -> None:
    layout, _, traj = random_layout_curve(seed)
    for k in range(len(traj.segments) - 1):
        left, right = traj.segments[k], traj.segments[k + 1]
        end, begin = np.array([left.duration_s]), np.array([0.0])
        scale = 1.0 + float(np.abs(left.cpts).max())
        for what in ("position", "velocity", "acceleration"):
            a, b = getattr(left, what)(end), getattr(right, what)(begin)
            assert np.abs(a - b).max() <= 1e-9 * scale, (k, what, a, b)
    # the start, its heading and the goal are built in exactly
    assert np.allclose(traj.position(np.array([0.0])), [[5.0, 100.0]], atol=1e-12)
    v0 = traj.velocity(np.array([0.0]))[0]
    assert abs(math.atan2(v0[1], v0[0]) - 0.3) < 1e-12
    assert np.allclose(traj.position(np.array([traj.duration_s])), [[195.0, 100.0]], atol=1e-9)


def test_split_of_a_single_curve_packs_exactly_into_the_layout() -> None:
    rng = np.random.default_rng(3)
    cpts = np.vstack([[5.0, 100.0], rng.uniform(0, 200, (5, 2)), [195.0, 100.0]])
    cpts[1] = cpts[0] + 8.0 * np.array([math.cos(0.2), math.sin(0.2)])
    fractions = (0.25, 0.25, 0.5)
    layout = CompositeLayout(degree=6, fractions=fractions, start_m=cpts[0], psi0_rad=0.2, goal_m=cpts[-1])
    pieces = split_curve(cpts, fractions)
    z = layout.pack(np.concatenate(pieces))
    assert np.abs(layout.control_points(z) - np.concatenate(pieces)).max() < 1e-9
    t = np.linspace(0.0, 30.0, 97)
    whole = Trajectory(cpts, 30.0)
    comp = CompositeTrajectory.from_pieces(list(zip(pieces, layout.durations(30.0), strict=True)))
    assert np.abs(whole.position(t) - comp.position(t)).max() < 1e-9
    assert np.abs(whole.acceleration(t) - comp.acceleration(t)).max() < 1e-9


def test_j_across_segments_equals_the_sampled_expected_miss() -> None:
    mission = mission_with("detection-2-beta", segments=3, degree=6)
    ctx = build_context(mission)
    layout = make_layout(ctx, 3, 6)
    program = composite_program(ctx, layout)
    rng = np.random.default_rng(7)
    z = layout.pack(np.zeros((3 * 7, 2)) + 100.0) + rng.normal(0.0, 20.0, layout.n_points_vars)
    cpts = layout.control_points(z)
    tf = mission.nominal_duration_s
    report = objective_for(ctx, 6, stage="report", sample_bases=layout.sample_matrices(
        np.linspace(0, tf, mission.planner.time_samples), tf))
    traj = CompositeTrajectory.from_pieces(list(zip(layout.split_segments(cpts), layout.durations(tf), strict=True)))
    t = np.linspace(0.0, tf, mission.planner.time_samples)
    sampled = report.value_of_poses(traj.position(t), traj.heading_psi(t), tf)
    assert report.value(cpts, tf) == pytest.approx(sampled, rel=1e-9, abs=1e-12)
    # and the solver's gradient agrees with central differences of its J
    f0, g = program.fun(z)
    for i in rng.choice(layout.n_points_vars, 4, replace=False):
        e = np.zeros_like(z)
        e[i] = 1e-4
        fd = (program.fun(z + e)[0] - program.fun(z - e)[0]) / 2e-4
        assert fd == pytest.approx(g[i], rel=2e-3, abs=1e-7)


@pytest.fixture(scope="module")
def composite_plan():
    mission = mission_with("detection-2-beta", segments=3, degree=6)  # converges in ~5 s of its 20 s budget
    return mission, plan_mission(mission)


def test_a_composite_plan_is_v2_and_every_segment_is_certified_on_its_own(composite_plan, tmp_path) -> None:
    mission, result = composite_plan
    plan = result.plan
    assert result.success, result.message
    assert plan.version == 2 and len(plan.segments) == 3 and plan.degree is None
    lim = mission.limits
    worst_speed = 0.0
    for seg in plan.segments:
        b = certify(np.asarray(seg.control_points_m), seg.duration_s, hull_degree=40, circles=mission.circles(),
                    polygons=mission.polygons(), area=(0, 200, 0, 200))
        assert b.speed_max_m_s <= lim.v_max_m_s * (1 + 1e-9)
        assert math.degrees(b.turn_rate_max_rad_s) <= lim.turn_rate_max_deg_s * (1 + 1e-9)
        assert b.clearance_min_m >= mission.safety_distance_m - 1e-9
        worst_speed = max(worst_speed, b.speed_max_m_s)
    assert plan.certificate.speed_max_m_s == pytest.approx(worst_speed, rel=1e-12)
    # the certificate bounds what the curve does between the samples too
    traj = plan.trajectory()
    t = np.linspace(0.0, plan.duration_s, 4001)
    assert traj.speed(t).max() <= plan.certificate.speed_max_m_s * (1 + 1e-9)
    # J of the plan is the sampled expected miss of the flown trajectory
    ctx = build_context(mission)
    ts = np.linspace(0.0, plan.duration_s, mission.planner.time_samples)
    report = objective_for(ctx, 1, stage="report")
    assert plan.objective == pytest.approx(report.value_of_poses(traj.position(ts), traj.heading_psi(ts), plan.duration_s), rel=1e-9)
    # round trip through a file, and the rest of the plan from mid-flight stays v2 and continuous
    path = tmp_path / "plan.json"
    save_plan(plan, path)
    back = load_plan(path)
    assert plan_to_dict(back) == plan_to_dict(plan)
    rest = back.remainder(0.5 * plan.duration_s)
    assert rest.version == 2 and rest.duration_s == pytest.approx(0.5 * plan.duration_s)
    u = np.linspace(0.0, rest.duration_s, 301)
    assert np.abs(rest.trajectory().position(u) - traj.position(u + 0.5 * plan.duration_s)).max() < 1e-8


def test_warm_start_from_a_remaining_plan_is_tried_first(composite_plan) -> None:
    mission, result = composite_plan
    again = plan_mission(mission.model_copy(update={"planner": mission.planner.model_copy(update={"time_budget_s": 5.0})}),
                         warm_start=result.plan.pieces())
    assert again.tried[0]["guess"].startswith("warm start")
    assert again.success and again.objective <= result.objective + 1e-6
    far = [(np.asarray(c) + 50.0, t) for c, t in result.plan.pieces()]
    with pytest.raises(WarmStartError, match="m from the mission's start"):
        plan_mission(mission, warm_start=far)


def test_a_replan_cut_short_by_its_budget_is_never_worse_than_its_certified_warm_start(composite_plan) -> None:
    """With too little budget to get back to where it started (the warm start is refitted to the
    planner's segments), the warm start itself is returned, as it was given."""
    mission, result = composite_plan
    short = mission.model_copy(update={"planner": mission.planner.model_copy(update={"time_budget_s": 0.05})})
    again = plan_mission(short, warm_start=result.plan.pieces())
    assert again.success and again.objective <= result.objective + 1e-9
    if "warm start is returned" in again.message:
        assert again.objective == pytest.approx(result.objective, abs=1e-9)
        for (c, t), (c0, t0) in zip(again.plan.pieces(), result.plan.pieces(), strict=True):
            np.testing.assert_allclose(c, c0, atol=1e-12)
            assert t == pytest.approx(t0)
        assert again.plan.feasible and again.plan.certificate.violations == []


def test_v1_plan_files_are_still_read() -> None:
    plan = load_plan(ROOT / "tests" / "data" / "detection-2-beta.plan.json")
    assert plan.version == 1 and plan.segments is None
    traj = plan.trajectory()
    assert isinstance(traj, Trajectory) and traj.degree == plan.degree
    assert plan.pieces()[0][1] == plan.duration_s


def test_bad_v2_files_and_segment_counts_are_rejected_with_the_field_named() -> None:
    plan = load_plan(ROOT / "tests" / "data" / "detection-2-beta.plan.json")
    data = plan_to_dict(plan)
    cpts, degree = data.pop("control_points_m"), data.pop("degree")
    data.update(version=2, segments=[{"degree": degree, "duration_s": plan.duration_s / 2, "control_points_m": cpts}])
    with pytest.raises(ValidationError, match="segment durations sum to"):
        PlanFile.model_validate(data)
    data["segments"][0]["control_points_m"] = cpts[:-1]
    with pytest.raises(ValidationError, match="needs 5 control points"):
        PlanFile.model_validate(data)
    with pytest.raises(MissionError, match="planner.segments"):
        mission_with("detection-1-known", segments=0)
    assert issubclass(MissionError, PlannerError) and issubclass(WarmStartError, PlannerError)


def test_elevated_split_pieces_keep_the_curve() -> None:
    cpts = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 15.0], [30.0, 0.0]])
    pieces = [bernstein.elevate(p, 6) for p in split_curve(cpts, (0.5, 0.5))]
    comp = CompositeTrajectory.from_pieces([(p, 5.0) for p in pieces])
    t = np.linspace(0, 10, 41)
    assert np.abs(comp.position(t) - Trajectory(cpts, 10.0).position(t)).max() < 1e-9


def test_a_composite_length_plan_goes_round_the_obstacle_certified() -> None:
    mission = mission_with("obstacle-1-n8", segments=3, degree=5, time_budget_s=3.0)
    result = plan_mission(mission)
    assert result.success, result.message
    assert result.plan.version == 2 and len(result.plan.segments) == 3
    single = plan_mission(load_mission_named("obstacle-1-n8"))
    # the same shortest route: a composite is at least nearly as short as one degree-8 curve
    assert result.objective <= single.objective * 1.02
    traj = result.plan.trajectory()
    t = np.linspace(0.0, result.plan.duration_s, 3001)
    c = mission.circles()
    clearance = (np.linalg.norm(traj.position(t)[:, None, :] - c[None, :, :2], axis=2) - c[None, :, 2]).min()
    assert clearance >= result.plan.certificate.clearance_min_m - 1e-9 >= mission.safety_distance_m - 1e-9


def test_composite_missions_with_a_free_duration_or_a_low_degree_are_rejected() -> None:
    with pytest.raises(MissionError, match="planner.segments: a composite plan"):
        mission_with("detection-1-free-duration", segments=3)
    with pytest.raises(MissionError, match="planner.degree: segments joined C2 need degree >= 4"):
        mission_with("detection-1-known", segments=3, degree=3)


def load_mission_named(name: str):
    return mission_with(name)


def test_the_link_flies_a_composite_plan_continuously_and_uploads_it_within_tolerance(composite_plan) -> None:
    from gcs.link import plan_setpoints, sample_waypoints

    _, result = composite_plan
    traj = result.plan.trajectory()
    joins = np.cumsum([seg.duration_s for seg in result.plan.segments])[:-1]
    before = plan_setpoints(traj, joins - 1e-7, altitude_m=20.0)
    after = plan_setpoints(traj, joins + 1e-7, altitude_m=20.0)
    # the setpoints stream across a join without a jump in position, velocity or acceleration (C2)
    for field in ("position_ned_m", "velocity_ned_m_s", "accel_ned_m_s2"):
        gap = np.abs(np.asarray(getattr(after, field)) - np.asarray(getattr(before, field))).max()
        assert gap < 1e-4, (field, gap)
    t = np.linspace(0.0, result.plan.duration_s, 6001)
    times, points = sample_waypoints(traj, tolerance_m=0.5)
    assert times[0] == 0.0 and times[-1] == pytest.approx(result.plan.duration_s)
    dense = traj.position(t)
    # every point of the curve is within the tolerance of the uploaded polyline
    a, b = points[:-1], points[1:]
    ab = b - a
    rel = np.einsum("mkd,kd->mk", dense[:, None, :] - a[None], ab) / np.maximum((ab * ab).sum(axis=1), 1e-12)
    closest = a[None] + np.clip(rel, 0, 1)[..., None] * ab[None]
    assert np.linalg.norm(dense[:, None, :] - closest, axis=2).min(axis=1).max() <= 0.5 + 1e-9


def test_a_composite_warm_start_seeds_a_single_curve_plan(composite_plan) -> None:
    mission, result = composite_plan
    single = mission.model_copy(update={"planner": mission.planner.model_copy(update={"segments": 1, "degree": 10})})
    out = plan_mission(single, warm_start=result.plan.pieces())
    assert out.success and out.plan.version == 1
    assert out.tried[0]["guess"] == "elevated"  # the warm start, fitted to degree 10, is the first start
