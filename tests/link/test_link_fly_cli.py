"""``gcs fly`` end to end on the fake autopilot: exit codes, progress, .tlog and JSON summary."""

from __future__ import annotations

import json
import socket

import pytest
from click.testing import CliRunner
from link_support import TRACKING_RATE_HZ as RATE_HZ
from link_support import TRACKING_TIME_SCALE as TIME_SCALE
from link_support import hop_files, plan_speed_max_m_s, test_plan

from gcs.cli import main
from gcs.link import read_tlog
from planner import save_plan
from sitl_fixtures.stalls import StallMeter, tracking_gap_s

MISSION = {
    "name": "detection-2",
    "area": {"x_min_m": 0, "x_max_m": 200, "y_min_m": 0, "y_max_m": 200},
    "flight_altitude_m": 15,
    "obstacles": [{"kind": "circle", "center_m": [100, 110], "radius_m": 30}],
    "vehicle": {"preset": "dji-matrice-100"},
    "sensor": {"fov_deg": 120, "range_min_m": 0, "range_max_m": 20, "shape_alpha": 3, "false_alarm_ratio": 0.1},
    "target": {"kind": "beta", "center_m": [165, 165], "extent_m": [70, 70], "alpha": 3},
    "start": {"position_m": [5, 100], "heading_deg": 90},
    "goal": {"position_m": [195, 100]},
    "duration_s": 30,
}


def _files(tmp_path, *, mission=None, feasible=True):
    plan = test_plan()
    if not feasible:
        plan = plan.model_copy(update={"feasible": False})
    plan_path = tmp_path / "plan.json"
    save_plan(plan, plan_path)
    mission_path = tmp_path / "mission.json"
    mission_path.write_text(json.dumps(mission or {**MISSION, "name": plan.mission}))
    return plan_path, mission_path


def _allow_speed(fake, speed_m_s: float) -> None:
    """Configure the fake's own speed limit for the plan (as an operator would set the vehicle up)."""
    name, scale = ("MPC_XY_VEL_MAX", 1.0) if fake.params.flavor == "px4" else ("WPNAV_SPEED", 100.0)
    assert fake.params.set(fake.params.index_of(name), speed_m_s * scale)


@pytest.mark.flaky(reruns=2, only_rerun=["MachineStalled"])
def test_gcs_fly_completes_and_writes_tlog_and_summary(make_fake, tmp_path):
    fake = make_fake("ardupilot", time_scale=TIME_SCALE)
    _allow_speed(fake, 17.0)
    plan_path, mission_path = _files(tmp_path)
    log_dir = tmp_path / "logs"
    with StallMeter() as meter:
        result = CliRunner().invoke(main, [
            "fly", str(plan_path), "--mission", str(mission_path), "--connect", f"udpout:127.0.0.1:{fake.address[1]}",
            "--rate", str(RATE_HZ), "--time-scale", str(TIME_SCALE), "--log-dir", str(log_dir),
        ])
    assert result.exit_code == 0, result.output
    assert "outcome: completed (ardupilot)" in result.output
    assert "tracking error over" in result.output
    (summary,) = log_dir.glob("*.summary.json")
    (tlog,) = log_dir.glob("*.tlog")
    data = json.loads(summary.read_text())
    assert data["outcome"] == "completed" and data["options"]["altitude_m"] == 15
    # the timing-bound part (a stall the meter measured in one piece may explain a miss, once)
    speed = plan_speed_max_m_s(test_plan().trajectory())
    meter.check_timing("tracking p95 (m)", data["tracking"]["p95_m"], below=2.0, detail=data["tracking"],
                       explain_s=tracking_gap_s(2.0, speed_m_s=speed, time_scale=TIME_SCALE))
    assert any(m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" for _, m in read_tlog(tlog))
    assert abs(-fake.state.position_ned_m[2] - 15.0) < 0.5  # flown at the mission's altitude


def test_gcs_fly_without_a_vehicle_exits_1_with_a_message(tmp_path):
    plan_path, mission_path = _files(tmp_path)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    try:
        result = CliRunner().invoke(main, [
            "fly", str(plan_path), "--mission", str(mission_path), "--connect", f"udpout:127.0.0.1:{sock.getsockname()[1]}",
            "--log-dir", str(tmp_path / "logs"), "--connect-timeout", "0.5",
        ])
    finally:
        sock.close()
    assert result.exit_code == 1
    assert "outcome: link_failed" in result.output and "no PX4/ArduPilot heartbeat" in result.output


def test_gcs_fly_bad_inputs_exit_2_naming_the_problem(tmp_path):
    plan_path, mission_path = _files(tmp_path)
    runner = CliRunner()
    missing = runner.invoke(main, ["fly", str(tmp_path / "nope.json"), "--mission", str(mission_path), "--connect", "udpout:127.0.0.1:1"])
    assert missing.exit_code == 2 and "cannot load plan" in missing.output
    bad_url = runner.invoke(main, ["fly", str(plan_path), "--mission", str(mission_path), "--connect", "carrier-pigeon:1"])
    assert bad_url.exit_code == 2 and "unknown scheme 'carrier-pigeon'" in bad_url.output
    bad_mission = tmp_path / "bad.json"
    bad_mission.write_text(json.dumps({**MISSION, "flight_altitude_m": -5}))
    res = runner.invoke(main, ["fly", str(plan_path), "--mission", str(bad_mission), "--connect", "udpout:127.0.0.1:1"])
    assert res.exit_code == 2 and "flight_altitude_m" in res.output
    other = tmp_path / "infeasible"
    other.mkdir()
    infeasible_plan, _ = _files(other, feasible=False)
    res = runner.invoke(main, ["fly", str(infeasible_plan), "--mission", str(mission_path), "--connect", "udpout:127.0.0.1:1"])
    assert res.exit_code == 2 and "not certified feasible" in res.output


def test_gcs_fly_on_px4_holds_on_offboard_loss_for_the_flight(make_fake, tmp_path):
    """PX4's offboard-loss action is Hold while the plan streams, the operator's value after."""
    fake = make_fake("px4", time_scale=TIME_SCALE)
    _allow_speed(fake, 17.0)
    assert fake.params.get("COM_OBL_RC_ACT") == 0
    plan_path, mission_path = hop_files(tmp_path)  # the parameter around a flight, not its tracking
    result = CliRunner().invoke(main, [
        "fly", str(plan_path), "--mission", str(mission_path), "--connect", f"udpout:127.0.0.1:{fake.address[1]}",
        "--rate", str(RATE_HZ), "--time-scale", str(TIME_SCALE), "--log-dir", str(tmp_path / "logs"),
    ])
    assert result.exit_code == 0, result.output
    assert "offboard-loss failsafe set to hold for this flight: COM_OBL_RC_ACT 0 -> 5 (Hold)" in result.output
    assert "offboard-loss failsafe restored (COM_OBL_RC_ACT 0)" in result.output
    assert fake.params.get("COM_OBL_RC_ACT") == 0
    (tlog,) = (tmp_path / "logs").glob("*.tlog")
    sets = [m.param_value for _, m in read_tlog(tlog) if m.get_type() == "PARAM_SET"
            and m.param_id.rstrip("\x00") == "COM_OBL_RC_ACT"]
    assert len(sets) == 2  # set for the flight, then restored (int32 values, sent bytewise)
