"""The replanner of the service's adaptive flights (no vehicle: its steps called directly).

Scenario 2 planned for real; a map made sharper around a point ahead of the plan makes
the replans pay. Checked: the join on the plan is continuous (the stream has no step),
a measured state beyond the tolerance rebases the join on it, a replan finished after
its switch time is refused, map snapshots are kept newest first, and the worker process
replans exactly as this process does.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from gcs.adaptive import (
    JoinTolerance,
    LiveReplanner,
    MeasuredState,
    ReplanWorker,
    SplicedPlan,
    measured_state,
)
from gcs.adaptive.live import RebasedPlan
from gcs.flight import FlightProgress
from gcs.link import VehicleState
from planner import ReplanError, ReplanSettings, build_context, load_mission, plan_mission, replan

SCENARIOS = Path(__file__).resolve().parents[2] / "gcs" / "scenarios"
# No wall-clock budget (the outcome must not depend on the machine's load); 200 evaluations let
# the frame-by-frame J's solves toward these sharp maps end inside the limits (60 did not)
SETTINGS = ReplanSettings(period_s=4.0, lead_s=1.0, time_budget_s=0.0, max_evaluations=200)


@pytest.fixture(scope="module")
def scenario2():
    mission = load_mission(SCENARIOS / "detection-2-beta.json")
    result = plan_mission(mission)
    assert result.success, result.message
    return build_context(mission), result.plan.trajectory()


def _sharp_map(ctx, point_m, spread_m=15.0) -> np.ndarray:
    """A map concentrated (Gaussian, ``spread_m``) on ``point_m``: the search should go there."""
    d2 = np.sum((ctx.grid.cells_xy - np.asarray(point_m)) ** 2, axis=1)
    flat = np.exp(-0.5 * d2 / spread_m**2) + 1e-9
    return flat / flat.sum()


def _replanner(ctx, first, state, **kw) -> tuple[LiveReplanner, SplicedPlan, list]:
    plan = SplicedPlan(first)
    records: list = []
    live = LiveReplanner(ctx, plan, settings=kw.pop("settings", SETTINGS), tolerance=JoinTolerance(),
                         map_values=np.full(ctx.grid.size, 1.0 / ctx.grid.size), state=state,
                         on_record=records.append, **kw)
    return live, plan, records


def _on_plan(first, t_s: float, dp=(0.0, 0.0), dv=(0.0, 0.0)) -> MeasuredState:
    t = np.array([t_s])
    v = first.velocity(t)[0] + np.asarray(dv)
    return MeasuredState(first.position(t)[0] + np.asarray(dp), v, math.atan2(v[1], v[0]))


def test_a_replan_on_the_plan_joins_the_stream_without_a_step(scenario2) -> None:
    ctx, first = scenario2
    live, plan, records = _replanner(ctx, first, lambda: _on_plan(first, 6.0, dp=(1.0, -1.0)))
    live.on_progress(FlightProgress("plan", 6.0, first.duration_s))
    assert live.feed(1, _sharp_map(ctx, first.position(np.array([12.0]))[0] + [25.0, 0.0]))
    assert live.step(0.5) is None  # not due: within min_interval_s (1 s) of the start
    record = live.step(6.0)
    assert record is records[0] and record["reason"] == "period" and record["map_version"] == 1
    assert record["join_mode"] == "plan" and record["state_gap_m"] == pytest.approx(math.sqrt(2.0))
    assert record["accepted"] and record["certified"] and record["certificate"]["violations"] == []
    assert record["j_after"] < record["j_before"] and record["elapsed_s"] > 0.0
    assert record["join_time_s"] == 7.0 and [s for s, _ in plan.pieces] == [0.0, 7.0]
    assert record["stream_step_m"] < 1e-9 and record["stream_step_m_s"] < 1e-9
    t = np.array([7.0 - 1e-7, 7.0 + 1e-7])  # across the join: C1
    assert_allclose(plan.position(t)[0], plan.position(t)[1], atol=1e-5)
    assert_allclose(plan.velocity(t)[0], plan.velocity(t)[1], atol=1e-4)
    assert live.step(6.5) is None  # just replanned
    assert live.summary()["replans_accepted"] == 1 and live.summary()["pieces"][1]["start_s"] == 7.0


def test_a_vehicle_off_the_plan_is_joined_from_its_measured_state(scenario2) -> None:
    ctx, first = scenario2
    dp, dv = np.array([-6.0, 8.0]), np.array([-1.5, 2.0])  # 10 m (away from the obstacle) and 2.5 m/s off
    live, plan, _ = _replanner(ctx, first, lambda: _on_plan(first, 10.0, dp=dp, dv=dv))
    live.feed(1, _sharp_map(ctx, first.position(np.array([16.0]))[0]))
    record = live.step(10.0)
    assert record["join_mode"] == "measured" and record["state_gap_m"] == pytest.approx(10.0)
    assert record["accepted"], record["message"]
    new = plan.pieces[-1][1]
    at = np.array([11.0])
    # the new curve starts at the plan's state at the switch plus the gap measured now
    assert_allclose(new.position(np.zeros(1))[0], first.position(at)[0] + dp, atol=1e-6)
    assert_allclose(new.velocity(np.zeros(1))[0], first.velocity(at)[0] + dv, atol=1e-6)
    assert record["join_position_error_m"] < 1e-6 and record["join_velocity_error_m_s"] < 1e-6
    assert record["stream_step_m"] == pytest.approx(10.0, abs=1e-6)  # the stream re-anchors on the vehicle


def test_a_replan_that_ends_after_its_switch_time_is_refused(scenario2) -> None:
    ctx, first = scenario2
    live, plan, _ = _replanner(ctx, first, lambda: None)
    live.feed(1, _sharp_map(ctx, first.position(np.array([16.0]))[0]))
    live.on_progress(FlightProgress("plan", 11.5, first.duration_s))  # the clock ran past now + lead
    record = live.step(10.0)
    assert not record["accepted"] and record["message"].startswith("too late: plan time 11.50 s")
    assert record["join_mode"] == "plan" and record["state_gap_m"] is None
    assert len(plan.pieces) == 1


def test_map_snapshots_newest_first_and_bad_ones_refused(scenario2) -> None:
    ctx, first = scenario2
    live, _, _ = _replanner(ctx, first, lambda: None)
    sharp = _sharp_map(ctx, (150.0, 150.0))
    assert live.feed(5, sharp) and not live.feed(4, np.full(ctx.grid.size, 1.0 / ctx.grid.size))
    assert live.map_version == 5 and live.summary()["map_peak"]["position_m"] == [150.0, 150.0]
    with pytest.raises(ReplanError, match=f"map must have {ctx.grid.size} cells"):
        live.feed(6, sharp[:-1])
    with pytest.raises(ReplanError, match="sum to 1"):
        live.feed(6, 2.0 * sharp)
    with pytest.raises(ReplanError, match="horizon_s must be None"):
        _replanner(ctx, first, lambda: None, settings=ReplanSettings(horizon_s=5.0))


def test_rebased_plan_meets_the_gap_and_fades_it_out(scenario2) -> None:
    _, first = scenario2
    dp, dv = np.array([4.0, -2.0]), np.array([0.5, 1.0])
    rebased = RebasedPlan(first, join_s=8.0, gap_m=dp, gap_m_s=dv, blend_s=4.0)
    t = np.array([2.0, 8.0, 12.0, 20.0])
    assert_allclose(rebased.position(t) - first.position(t), [[0, 0], dp, [0, 0], [0, 0]], atol=1e-12)
    assert_allclose(rebased.velocity(t) - first.velocity(t), [[0, 0], dv, [0, 0], [0, 0]], atol=1e-12)
    ts = np.linspace(8.5, 11.5, 7)  # velocity is the derivative of position (central differences)
    h = 1e-5
    fd = (rebased.position(ts + h) - rebased.position(ts - h)) / (2 * h)
    assert_allclose(rebased.velocity(ts), fd, atol=1e-6)


def test_measured_state_from_local_telemetry_and_stale_reports() -> None:
    state = VehicleState(position_ned_m=np.array([30.0, 10.0, -20.0]), velocity_ned_m_s=np.array([1.0, 2.0, 0.0]),
                         yaw_rad=0.0, position_time_s=100.0)
    m = measured_state(state, None, now_s=100.5)
    assert_allclose(m.position_m, [10.0, 30.0])
    assert_allclose(m.velocity_m_s, [2.0, 1.0])
    assert m.psi_rad == pytest.approx(math.pi / 2)  # north
    assert measured_state(state, None, now_s=101.5) is None  # older than a second: not a measurement


def test_the_worker_process_replans_as_this_process_does(scenario2) -> None:
    ctx, first = scenario2
    mission = json.loads((SCENARIOS / "detection-2-beta.json").read_text())
    flat = _sharp_map(ctx, first.position(np.array([16.0]))[0])
    args = {"map_flat": flat, "current": SplicedPlan(first), "plan_start_s": 0.0, "switch_s": 8.0,
            "reason": "period", "settings": ReplanSettings(time_budget_s=0.0, max_evaluations=40)}
    worker = ReplanWorker(mission)
    try:
        there = worker.replan(**args)
        with pytest.raises(ReplanError, match="switch time must be in"):
            worker.replan(**{**args, "switch_s": 40.0})  # the worker answers an error and goes on
        again = worker.replan(**args)
    finally:
        worker.close()
    here = replan(ctx, **args)
    t = np.linspace(0.0, here.trajectory.duration_s, 201)  # a window replan is a composite: compare the curves
    assert_allclose(there.trajectory.position(t), here.trajectory.position(t), atol=1e-12)  # same inputs, same solver
    assert_allclose(again.trajectory.position(t), here.trajectory.position(t), atol=1e-12)
    assert there.record.accepted == here.record.accepted and there.record.j_after == here.record.j_after
    with pytest.raises(ReplanError, match="the replan worker is gone"):
        worker.replan(**args)
