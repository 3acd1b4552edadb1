"""The same flights on the fake autopilot and on real PX4 and ArduCopter SITL.

Per backend the tests run in this order on one vehicle: take-off and a planned plan,
replan-and-fly in the air, an AUTO mission, a pilot's mode change, a setpoint-stream
loss, a link loss, a landing and a second flight from the ground, the operator commands, and RTL.
A test that starts in the air takes off first where the test before it did not run: ``make
test-slow`` flies the rest of the matrix without the default run's two ``sitl_default`` tests
(the plan refused for the limits, and the take-off and planned plan: one real flight per autopilot).
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

from gcs.flight import FailurePolicy, Flight, FlightOptions
from gcs.link import Operator, ParamClient, check_vehicle_for_plan, commands
from gcs.link.operator import height_above_home_m
from planner import load_plan, parse_mission, plan_mission
from sitl_fixtures.stalls import StallMeter, tracking_gap_s

ALTITUDE_M = 10.0
SCENARIO_PLAN = Path(__file__).resolve().parents[1] / "data" / "detection-2-beta.plan.json"
MISSION = {
    "name": "flight-backends",
    "area": {"x_min_m": -20, "x_max_m": 80, "y_min_m": -20, "y_max_m": 80},
    "flight_altitude_m": ALTITUDE_M,
    "obstacles": [{"kind": "circle", "center_m": [30, 30], "radius_m": 6}],
    "safety_distance_m": 2.0,
    "vehicle": {"v_min_m_s": 0, "v_max_m_s": 6.0, "turn_rate_max_deg_s": 40},
    "start": {"position_m": [5, 10]},
    "goal": {"position_m": [55, 50]},
    "duration_s": 16,
    "planner": {"objective": "length", "degree": 6, "initial_guess": "graph"},
}


def _plan(start: list[float], goal: list[float]):
    data = dict(MISSION, start={"position_m": start}, goal={"position_m": goal})
    result = plan_mission(parse_mission(data))
    assert result.success, result.message
    return result.plan


@pytest.fixture(scope="module")
def plans():
    return {"out": _plan([5, 10], [55, 50]), "back": _plan([55, 50], [5, 10])}


def _options(vehicle, **fields) -> FlightOptions:
    fields.setdefault("policy", FailurePolicy(heartbeat_timeout_s=3.0))
    return FlightOptions(
        altitude_m=ALTITUDE_M, time_scale=vehicle.time_scale, rate_hz=20.0 if vehicle.is_sitl else 40.0,
        drag_per_s=1.0 if vehicle.name == "sitl-px4" else 0.0, ready_timeout_s=150.0, phase_timeout_s=150.0,
        **fields,
    )


def _start(flight: Flight):
    reports: list = []
    worker = threading.Thread(target=lambda: reports.append(flight.run()), daemon=True)
    worker.start()
    return worker, reports


def _fly_into_the_plan(vehicle, link, plan):
    """Start an airborne flight of ``plan`` in a thread and return once 1 s of it has streamed."""
    flight = Flight(link, plan.trajectory(), _options(vehicle, airborne_handover=True))
    worker, reports = _start(flight)
    _wait_phase(flight, "plan", worker, reports)
    time.sleep(1.0)
    return worker, reports


def _wait_phase(flight: Flight, phase: str, worker, reports, *, timeout_s: float = 150.0) -> None:
    deadline = time.monotonic() + timeout_s
    while flight.phase != phase and worker.is_alive() and time.monotonic() < deadline:
        time.sleep(0.02)
    if flight.phase != phase:
        worker.join(5.0)
        pytest.fail(f"flight never reached {phase}: {reports[0].message if reports else 'still running'}")


def _holding_in_air(vehicle, link) -> None:
    """Start holding at ``ALTITUDE_M``, as the test before leaves the vehicle; take off if it did not run."""
    op = Operator(link, time_scale=vehicle.time_scale)
    st = op.status()  # asks for the streams (ArduCopter sends none unasked)
    if not (st.armed and st.altitude_m is not None and abs(st.altitude_m - ALTITUDE_M) < 1.5):
        if st.armed:
            op.land()
        op.takeoff(altitude_m=ALTITUDE_M)
    if link.state.mode != vehicle.flavor.hold_mode:
        op.hold()


def _assert_holding_in_air(vehicle, link) -> None:
    st = link.state
    assert st.armed and st.mode == vehicle.flavor.hold_mode, (st.mode, st.armed)
    assert abs((st.altitude_m or 0.0) - ALTITUDE_M) < 1.5


@pytest.mark.sitl_default
def test_a_plan_beyond_the_vehicle_limits_is_refused(vehicle, tmp_path):
    """Scenario 2's 14.8 m/s plan against PX4's MPC_XY_VEL_MAX 12 / ArduCopter's WPNAV_SPEED 10 m/s."""
    fast = load_plan(SCENARIO_PLAN)
    link = vehicle.link(tmp_path)
    link.wait_heartbeat(timeout_s=10.0)
    check = check_vehicle_for_plan(link, fast.certificate, timeout_s=10.0)
    assert not check.ok
    text = check.refusal(connect="URL")
    param = "MPC_XY_VEL_MAX" if vehicle.flavor_name == "px4" else "WPNAV_SPEED"
    assert param in text and "14.80 m/s" in text and "--set-vehicle-limits" in text and "gcs vehicle-limits" in text


@pytest.mark.sitl_default
@pytest.mark.flaky(reruns=2, only_rerun=["MachineStalled"])
def test_takeoff_and_planned_plan(vehicle, plans, tmp_path):
    link = vehicle.link(tmp_path)
    trajectory = plans["out"].trajectory()
    with StallMeter() as meter:
        report = Flight(link, trajectory, _options(vehicle)).run()
    assert report.outcome == "completed", report.message
    kinds = [e.kind for e in report.events]
    assert "armed" in kinds and "altitude_reached" in kinds and "at_start" in kinds
    tr = report.tracking
    assert tr is not None and tr.samples > 20
    # at a simulator speed-up every wall-clock hiccup is that many vehicle seconds late, so
    # the on-time bound is looser here; benchmarks/bench_sitl.py measures it at real time. A
    # miss that a measured gap explains is flown again (sitl_fixtures/stalls.py).
    speed = float(trajectory.speed(np.linspace(0.0, trajectory.duration_s, 1001)).max())
    # a miss names the plan clock's account of the flight too (whether it fell back to wall time, and where)
    detail = {"tracking": tr, "plan_clock": report.options.get("plan_clock"), "wall_s": report.duration_wall_s,
              "overruns": report.stream_overruns, "events": [(round(e.time_s, 2), e.kind) for e in report.events]}
    for what, value, bound_m in (("path p95", tr.path_p95_m, 1.5), ("p95", tr.p95_m, 2.0 * vehicle.time_scale ** 0.5)):
        meter.check_timing(f"tracking {what} (m)", value, below=bound_m, detail=detail,
                           explain_s=tracking_gap_s(bound_m, speed_m_s=speed, time_scale=vehicle.time_scale))
    end = plans["out"].trajectory().position(np.array([plans["out"].duration_s]))[0]
    pos = link.state.position_ned_m
    assert np.hypot(pos[1] - end[0], pos[0] - end[1]) < 2.0
    _assert_holding_in_air(vehicle, link)


def test_replan_and_fly_in_the_air(vehicle, plans, tmp_path):
    link = vehicle.link(tmp_path)
    _holding_in_air(vehicle, link)
    report = Flight(link, plans["back"].trajectory(), _options(vehicle, airborne_handover=True)).run()
    assert report.outcome == "completed", report.message
    kinds = [e.kind for e in report.events]
    assert "handover" in kinds and "armed" not in kinds
    _assert_holding_in_air(vehicle, link)


def test_mission_upload_in_auto(vehicle, plans, tmp_path):
    link = vehicle.link(tmp_path)
    _holding_in_air(vehicle, link)
    report = Flight(
        link, plans["out"].trajectory(), _options(vehicle, airborne_handover=True, mission_upload=True)
    ).run()
    assert report.outcome == "completed", report.message
    assert "mission_finished" in [e.kind for e in report.events]
    st = link.state
    assert st.armed and st.mode == vehicle.flavor.hold_mode


def test_pilot_mode_change_stops_the_stream(vehicle, plans, tmp_path):
    link = vehicle.link(tmp_path)
    _holding_in_air(vehicle, link)
    worker, reports = _fly_into_the_plan(vehicle, link, plans["back"])
    vehicle.pilot_set_mode(vehicle.flavor.hold_mode)
    worker.join(30.0)
    report = reports[0]
    assert report.outcome == "mode_changed", report.message
    assert "commanded" not in [e.kind for e in report.events]  # the pilot has it: do not fight
    assert link.state.mode == vehicle.flavor.hold_mode


def test_setpoint_stream_loss(vehicle, plans, tmp_path):
    """The uplink is cut for 3 s mid-plan: PX4 leaves OFFBOARD after COM_OF_LOSS_T and the
    flight stops; ArduCopter's GUIDED holds the last position target and the flight resumes."""
    link = vehicle.link(tmp_path)
    _holding_in_air(vehicle, link)
    worker, reports = _fly_into_the_plan(vehicle, link, plans["out"])
    vehicle.relay.cut(up=True, down=False)
    time.sleep(3.0)
    vehicle.relay.restore()
    worker.join(60.0)
    report = reports[0]
    if vehicle.flavor_name == "px4":
        assert report.outcome == "mode_changed", report.message
        assert link.state.mode != "OFFBOARD"
        commands.set_mode(link, vehicle.flavor.hold_mode, flavor=vehicle.flavor)
    else:
        assert report.outcome == "completed", report.message
        assert "mode_changed" not in [e.kind for e in report.events]
    assert link.state.armed


def test_link_loss_then_hold(vehicle, plans, tmp_path):
    link = vehicle.link(tmp_path)
    _holding_in_air(vehicle, link)
    if vehicle.flavor_name == "px4":
        # offboard loss -> Hold, as an operator sets it for offboard flight: PX4's default
        # (0, Position) descends when there is no RC, and the fake's 4x clock would land it
        link.wait_heartbeat(timeout_s=5.0)
        _set_param(link, "COM_OBL_RC_ACT", 5)
    worker, reports = _fly_into_the_plan(vehicle, link, plans["back"])
    vehicle.relay.cut()
    time.sleep(4.5)
    vehicle.relay.restore()
    worker.join(60.0)
    report = reports[0]
    assert report.outcome == "heartbeat_lost", report.message
    kinds = [e.kind for e in report.events]
    assert "link_regained" in kinds and "commanded" in kinds
    assert link.telemetry.wait_for(lambda s: s.mode == vehicle.flavor.hold_mode, timeout_s=5.0)
    assert link.state.armed


def _set_param(link, name: str, value: float) -> None:
    """PARAM_SET with read-back, in the vehicle's own encoding (PX4 INT32 params byte-wise)."""
    ParamClient(link).set(name, value)


def test_land_and_fly_again_from_the_ground(vehicle, plans, tmp_path):
    link = vehicle.link(tmp_path)
    landed = Operator(link, time_scale=vehicle.time_scale).land()
    assert not landed.armed and landed.altitude_m < 1.0, landed
    report = Flight(link, plans["out"].trajectory(), _options(vehicle)).run()
    assert report.outcome == "completed", report.message
    assert "armed" in [e.kind for e in report.events]
    _assert_holding_in_air(vehicle, link)


def test_operator_hold_land_takeoff_arm_disarm(vehicle, tmp_path):
    link = vehicle.link(tmp_path)
    _holding_in_air(vehicle, link)
    op = Operator(link, time_scale=vehicle.time_scale)
    held = op.hold()
    assert held.mode == vehicle.flavor.hold_mode and held.armed
    assert not op.land().armed
    up = op.takeoff(altitude_m=ALTITUDE_M)
    assert up.armed and abs(height_above_home_m(link.state) - ALTITUDE_M) < 1.0, up
    assert not op.land().armed
    assert op.arm().armed
    assert not op.disarm().armed
    assert op.takeoff(altitude_m=ALTITUDE_M).armed  # the next command works: RTL from the air


def test_return_to_launch(vehicle, tmp_path):
    link = vehicle.link(tmp_path)
    link.wait_heartbeat(timeout_s=5.0)
    _holding_in_air(vehicle, link)
    if vehicle.flavor_name == "px4":
        _set_param(link, "RTL_RETURN_ALT", ALTITUDE_M)
    else:
        _set_param(link, "RTL_ALT", ALTITUDE_M * 100.0)
    # home is where the vehicle last armed (the previous test's take-off), as HOME_POSITION says
    st = link.telemetry.wait_for(lambda s: s.home_position_ned_m is not None, timeout_s=5.0)
    assert st is not None, "no HOME_POSITION"
    home = np.asarray(st.home_position_ned_m)
    status = Operator(link, time_scale=vehicle.time_scale).rtl(wait_landed=True)
    assert not status.armed
    pos = link.state.position_ned_m
    assert np.hypot(pos[0] - home[0], pos[1] - home[1]) < 3.0, (pos, home)
