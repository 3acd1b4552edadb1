"""Receding-horizon replanning: joins, certificates, records, triggers (real planner, scenario 2)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from estimator.map import Scan
from planner.curves import Trajectory, bernstein
from planner.formats import load_mission
from planner.planning import plan_mission
from planner.program import build_context
from planner.replanning import (
    AdaptiveSearch,
    JoinLayout,
    ReplanError,
    ReplanSettings,
    fit_fixed,
    replan,
)

SCENARIOS = Path(__file__).resolve().parents[2] / "gcs" / "scenarios"


@pytest.fixture(scope="module")
def scenario2():
    mission = load_mission(SCENARIOS / "detection-2-beta.json")
    result = plan_mission(mission)
    assert result.success, result.message
    return mission, build_context(mission), result.plan.trajectory()


def dense_check(mission, traj: Trajectory) -> None:
    """Direct evaluation on 4001 times: the limits the certificate claims hold everywhere."""
    t = np.linspace(0.0, traj.duration_s, 4001)
    lim = mission.limits
    assert traj.speed(t).max() <= lim.v_max_m_s * (1 + 1e-9)
    assert np.abs(traj.turn_rate(t)).max() <= math.radians(lim.turn_rate_max_deg_s) * (1 + 1e-6)
    xy = traj.position(t)
    a = mission.area
    assert (xy[:, 0] >= a.x_min_m - 1e-9).all() and (xy[:, 0] <= a.x_max_m + 1e-9).all()
    assert (xy[:, 1] >= a.y_min_m - 1e-9).all() and (xy[:, 1] <= a.y_max_m + 1e-9).all()
    for cx, cy, r in mission.circles():
        assert np.hypot(xy[:, 0] - cx, xy[:, 1] - cy).min() - r >= mission.safety_distance_m - 1e-6


@pytest.mark.parametrize("switch_s", [2.5, 8.0, 16.0, 24.0])
def test_join_is_continuous_and_the_new_plan_certified(scenario2, switch_s: float) -> None:
    mission, ctx, old = scenario2
    out = replan(ctx, ctx.prior.ravel(), old, plan_start_s=0.0, switch_s=switch_s, reason="period",
                 settings=ReplanSettings(time_budget_s=0.0))
    new = out.trajectory
    at = np.array([switch_s])
    assert_allclose(new.position(np.zeros(1)), old.position(at), atol=1e-9)
    assert_allclose(new.velocity(np.zeros(1)), old.velocity(at), atol=1e-9)
    assert out.record.join_position_error_m < 1e-9 and out.record.join_velocity_error_m_s < 1e-9
    assert new.duration_s == pytest.approx(mission.nominal_duration_s - switch_s)
    # the horizon reaches t_f: the mission's goal is kept
    assert_allclose(new.position(np.array([new.duration_s]))[0], mission.goal.position_m, atol=1e-9)
    assert out.record.certified and out.record.certificate["violations"] == []
    dense_check(mission, new)
    rec = out.record
    assert out.accepted and rec.j_after < rec.j_before <= 1.0
    assert rec.reason == "period" and rec.time_s == switch_s and rec.elapsed_s > 0.0
    assert rec.degree == 6 and rec.evaluations >= 1
    assert set(rec.to_dict()) >= {"reason", "j_before", "j_after", "elapsed_s", "accepted", "message"}


def test_fixed_horizon_has_a_free_end(scenario2) -> None:
    _, ctx, old = scenario2
    out = replan(ctx, ctx.prior.ravel(), old, plan_start_s=0.0, switch_s=4.0, reason="period",
                 settings=ReplanSettings(horizon_s=8.0, time_budget_s=0.0))
    assert out.trajectory.duration_s == pytest.approx(8.0)
    assert_allclose(out.trajectory.velocity(np.zeros(1)), old.velocity(np.array([4.0])), atol=1e-9)


def test_warm_start_is_the_old_curve_when_the_degrees_agree() -> None:
    rng = np.random.default_rng(4)
    cpts = rng.uniform(0.0, 64.0, size=(7, 2))
    old = Trajectory(cpts, 16.0)
    tail = old.tail(4.0)
    layout = JoinLayout(degree=6, start_m=tail.cpts[0], psi0_rad=None, goal_m=None, free_duration=False,
                        second_m=tail.cpts[1])
    samples = tail.position(np.linspace(0.0, tail.duration_s, 13))
    assert_allclose(fit_fixed(samples, layout), tail.cpts, atol=1e-9)
    # any iterate keeps P0 and P1 (the join) exactly
    z = rng.normal(size=layout.size)
    assert_allclose(layout.control_points(z)[:2], tail.cpts[:2], atol=0)
    d1 = bernstein.derivative(layout.control_points(z), duration_s=tail.duration_s)
    assert_allclose(d1[0], old.velocity(np.array([4.0]))[0], atol=1e-9)


def test_bad_settings_and_inputs_are_named(scenario2) -> None:
    _, ctx, old = scenario2
    with pytest.raises(ReplanError, match="degree must be an integer from 3 to 30, got 2"):
        ReplanSettings(degree=2)
    with pytest.raises(ReplanError, match=r"unknown replan setting\(s\) \['perod_s'\]"):
        ReplanSettings.from_dict({"perod_s": 2.0})
    with pytest.raises(ReplanError, match="period_s must be > 0 s"):
        ReplanSettings(period_s=0.0)
    with pytest.raises(ReplanError, match="map must have 1681 cells"):
        replan(ctx, np.ones(10) / 10, old, plan_start_s=0.0, switch_s=4.0, reason="x", settings=ReplanSettings())
    with pytest.raises(ReplanError, match="switch time must be in"):
        replan(ctx, ctx.prior.ravel(), old, plan_start_s=0.0, switch_s=30.0, reason="x", settings=ReplanSettings())


def test_adaptive_search_replans_on_period_and_on_a_detection(scenario2) -> None:
    mission, ctx, old = scenario2
    settings = ReplanSettings(period_s=12.0, time_budget_s=0.0, plan_on="posterior")  # it flies back to confirm
    search = AdaptiveSearch(mission, old, settings=settings, context=ctx)
    assert search.step(1.0) is None and search.records == []
    first = search.step(12.0)
    assert first is not None and first.record.reason == "period" and search.plan_start_s == 12.0
    assert search.plan is first.trajectory
    # a detection 10 m ahead, inside the prior's mass, lifts the peak: a replan before the period is up
    xy = search.position(np.array([16.0]))[0]
    v = search.velocity(np.array([16.0]))[0]
    psi = math.atan2(v[1], v[0])
    seen = xy + 10.0 * np.array([math.cos(psi), math.sin(psi)])
    peak_before = search.map.peak().probability
    scan = Scan(time_s=16.0, vehicle_xy_m=xy, psi_rad=psi, detections_xy_m=seen[None, :])
    second = search.step(16.0, [scan])
    assert search.map.peak().probability - peak_before >= 0.05
    assert [r.reason for r in search.records] == ["period", "peak"]
    assert second is not None
    assert_allclose(second.trajectory.position(np.zeros(1))[0], first.trajectory.position(np.array([4.0]))[0],
                    atol=1e-9)
    assert_allclose(second.trajectory.velocity(np.zeros(1))[0], first.trajectory.velocity(np.array([4.0]))[0],
                    atol=1e-9)
    assert search.step(16.5) is None  # within min_interval_s of the last replan


def test_searching_for_a_first_detection_does_not_chase_one(scenario2) -> None:
    """The default plans on the map given no detection yet: a report lifts the live map, not the plan's map."""
    mission, ctx, old = scenario2
    search = AdaptiveSearch(mission, old, settings=ReplanSettings(period_s=12.0, time_budget_s=0.0), context=ctx)
    assert search.step(12.0) is not None
    xy = search.position(np.array([16.0]))[0]
    v = search.velocity(np.array([16.0]))[0]
    psi = math.atan2(v[1], v[0])
    seen = xy + 10.0 * np.array([math.cos(psi), math.sin(psi)])
    scan = Scan(time_s=16.0, vehicle_xy_m=xy, psi_rad=psi, detections_xy_m=seen[None, :])
    assert search.step(16.0, [scan]) is None
    assert [r.reason for r in search.records] == ["period"]
    cell = int(ctx.grid.cell_index(seen))
    assert search.map.peak().cell_index == cell  # the operator's estimate moves to the report
    assert search.planning_map[cell] == 0.0 and search.undetected.time_s == 16.0
    with pytest.raises(ReplanError, match="plan_on must be one of"):
        ReplanSettings(plan_on="peak")
    with pytest.raises(ReplanError, match="objective must be one of"):
        ReplanSettings(objective="J")


def test_acceleration_cap_holds_on_the_new_plan(scenario2) -> None:
    mission, ctx, old = scenario2
    cap = 2.5
    out = replan(ctx, ctx.prior.ravel(), old, plan_start_s=0.0, switch_s=6.0, reason="period",
                 settings=ReplanSettings(time_budget_s=0.0, accel_max_m_s2=cap))
    assert out.record.certified, out.record.message
    assert out.record.certificate["accel_max_m_s2"] <= cap
    t = np.linspace(0.0, out.trajectory.duration_s, 4001)
    assert np.linalg.norm(out.trajectory.acceleration(t), axis=1).max() <= cap * (1 + 1e-9)
    with pytest.raises(ReplanError, match="accel_max_m_s2 must be > 0"):
        ReplanSettings(accel_max_m_s2=-1.0)


def test_a_rejoining_piece_keeps_the_tail_and_its_j_is_over_the_remaining_time(scenario2) -> None:
    """The old plan's own piece, rejoining it at 10 s, has the old plan's J over the rest: the tail is counted."""
    from planner.curves import CompositeTrajectory
    from planner.replanning import frame_objective_on_map as _frame_objective
    from planner.replanning import rejoin_piece as _rejoin_piece

    mission, ctx, old = scenario2
    halves = CompositeTrajectory((Trajectory(bernstein.split(old.cpts, 0.5)[0], 15.0), old.tail(15.0)))
    settings = ReplanSettings(time_budget_s=0.0, rejoin_s=4.0)
    flat = ctx.prior.ravel()
    p0, v0 = halves.position(np.array([6.0]))[0], halves.velocity(np.array([6.0]))[0]
    piece = _rejoin_piece(ctx, flat, halves, plan_start_s=0.0, switch_s=6.0, settings=settings, p0=p0, v0=v0)
    layout, objective, horizon, tail, rejoin_at = piece.layout, piece.objective, piece.horizon_s, piece.tail, piece.rejoin_at_s
    assert horizon == pytest.approx(3.75) and rejoin_at == pytest.approx(9.75)  # whole frames of 0.75 s
    assert sum(s.duration_s for s in tail) == pytest.approx(30.0 - rejoin_at)
    own = fit_fixed(halves.position(6.0 + np.linspace(0.0, horizon, objective.time_samples)), layout)
    assert_allclose(Trajectory(own, horizon).position(np.linspace(0.0, horizon, 9)),
                    halves.position(6.0 + np.linspace(0.0, horizon, 9)), atol=1e-9)  # degree 4 inside degree 6
    t = np.linspace(0.0, 24.0, 33)
    full = _frame_objective(ctx, flat, degree=6, frame_times_s=6.0 + t)
    want = full.value_of_poses(halves.position(6.0 + t), halves.heading_psi(6.0 + t), 24.0)
    assert objective.value(own, horizon) == pytest.approx(want, rel=1e-12)
    out = replan(ctx, flat, halves, plan_start_s=0.0, switch_s=6.0, reason="period", settings=settings)
    assert out.record.certified and out.record.accepted, out.record.message
    new = out.trajectory
    assert new.duration_s == pytest.approx(24.0)
    assert_allclose(new.position(np.zeros(1))[0], p0, atol=1e-9)
    assert_allclose(new.velocity(np.zeros(1))[0], v0, atol=1e-9)
    if "rejoins the plan" in out.record.message:  # continuous where it rejoins, and the old tail after
        at = np.array([rejoin_at - 6.0 - 1e-9, rejoin_at - 6.0 + 1e-9])
        assert_allclose(new.position(at)[0], new.position(at)[1], atol=1e-6)
        assert_allclose(new.velocity(at)[0], new.velocity(at)[1], atol=1e-5)
        assert_allclose(new.position(np.array([20.0])), halves.position(np.array([26.0])), atol=1e-9)
    with pytest.raises(ReplanError, match="rejoin_s must be"):
        ReplanSettings(rejoin_s=0.0)
