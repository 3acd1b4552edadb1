"""``gcs fly`` against the vehicle's own limits, ``gcs vehicle-limits`` and ``gcs vehicle``, end to end on the fake."""

from __future__ import annotations

import gc
import json
import math

import pytest
from click.testing import CliRunner
from link_support import (
    HOP_ALTITUDE_M,
    RATE_HZ,
    TIME_SCALE,
    TRACKING_RATE_HZ,
    TRACKING_TIME_SCALE,
    hop_files,
    test_plan,
)
from test_link_fly_cli import _files

from gcs.cli import main
from gcs.link import ParamClient, VehicleLink, open_transport
from planner import parse_mission

SPEED = {"px4": ("MPC_XY_VEL_MAX", 1.0), "ardupilot": ("WPNAV_SPEED", 100.0)}  # name, raw per m/s


def _url(fake) -> str:
    return f"udpout:127.0.0.1:{fake.address[1]}"


def _fly(fake, plan_path, mission_path, tmp_path, *extra: str, time_scale: float = TIME_SCALE,
         rate_hz: float = RATE_HZ):
    return CliRunner().invoke(main, [
        "fly", str(plan_path), "--mission", str(mission_path), "--connect", _url(fake),
        "--rate", str(rate_hz), "--time-scale", str(time_scale), "--log-dir", str(tmp_path / "logs"), *extra,
    ])


def _read_back(fake, name: str) -> float:
    """The parameter as the vehicle reports it over a fresh link (not the fake's internals)."""
    with VehicleLink(open_transport(_url(fake))) as link:
        link.wait_heartbeat(timeout_s=5.0)
        return ParamClient(link).read(name).value


# the stock speed limits (the fixture configures the fakes for the 14.8 m/s test plan)
STOCK = {"px4": {"MPC_XY_VEL_MAX": 12.0}, "ardupilot": {"WPNAV_SPEED": 1000.0}}


def test_a_plan_beyond_the_vehicles_speed_limit_is_refused_before_takeoff_with_exit_2(make_fake, tmp_path):
    fake = make_fake("px4", params=STOCK["px4"])  # MPC_XY_VEL_MAX 12 m/s; the plan needs 14.8
    plan_path, mission_path = _files(tmp_path)
    result = _fly(fake, plan_path, mission_path, tmp_path)
    assert result.exit_code == 2, result.output
    need = test_plan().certificate.speed_max_m_s
    assert "MPC_XY_VEL_MAX" in result.output
    assert f"{need:.2f} m/s" in result.output and "12.00 m/s" in result.output
    assert f"gcs vehicle-limits --connect {_url(fake)}" in result.output and "--set-vehicle-limits" in result.output
    assert not fake.state.armed and -fake.state.position_ned_m[2] < 0.1  # never took off


@pytest.mark.parametrize("flavor", ["ardupilot"])
def test_set_vehicle_limits_flies_the_plan_and_restores_the_params(flavor, make_fake, tmp_path):
    fake = make_fake(flavor, params=STOCK[flavor])
    name, per_m_s = SPEED[flavor]
    original = _read_back(fake, name)
    plan_path, mission_path = _files(tmp_path)
    # the parameters are what this test is about: at time scale 12 on a busy CI machine a stall
    # left the fake (held to the plan's top speed) 25-115 m behind for a wall second, which the
    # tracking watch rightly ends (tests/link/test_link_transit.py tests that watch)
    result = _fly(fake, plan_path, mission_path, tmp_path, "--set-vehicle-limits", "--tracking-window", "10")
    assert result.exit_code == 0, result.output
    assert "outcome: completed" in result.output
    assert f"vehicle limit {name} raised from {original:g} to" in result.output
    assert f"vehicle limit {name} restored to {original:g}" in result.output
    assert _read_back(fake, name) == pytest.approx(original)  # the vehicle is left as it was


def test_set_vehicle_limits_restores_the_params_when_the_flight_fails(make_fake, tmp_path):
    fake = make_fake("px4", params=STOCK["px4"])
    # the flight fails at its first command after the limits are raised (OFFBOARD refused: at
    # once, where a refused arm is asked again for the flight's 10 s arm_retry_s)
    fake.faults.reject_mode = {"OFFBOARD"}
    original = _read_back(fake, "MPC_XY_VEL_MAX")
    plan_path, mission_path = _files(tmp_path)
    result = _fly(fake, plan_path, mission_path, tmp_path, "--set-vehicle-limits")
    assert result.exit_code == 1, result.output
    assert "outcome: command_failed" in result.output and "ModeChangeRejected" in result.output, result.output
    assert "raised from 12 to" in result.output and "restored to 12" in result.output
    assert _read_back(fake, "MPC_XY_VEL_MAX") == pytest.approx(original)


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_vehicle_limits_prints_a_vehicle_block_the_mission_schema_accepts(flavor, make_fake):
    fake = make_fake(flavor)
    name, per_m_s = SPEED[flavor]
    result = CliRunner().invoke(main, ["vehicle-limits", "--connect", _url(fake), "--timeout", "5"])
    assert result.exit_code == 0, result.stderr
    block = json.loads(result.stdout)
    assert block["vehicle"]["v_max_m_s"] == pytest.approx(fake.params.get(name) / per_m_s)
    assert name in result.stderr
    mission = {**_MISSION, **block}
    assert parse_mission(mission).limits.v_max_m_s == pytest.approx(fake.params.get(name) / per_m_s)


_MISSION = {
    "name": "limits", "area": {"x_min_m": 0, "x_max_m": 100, "y_min_m": 0, "y_max_m": 100},
    "start": {"position_m": [5, 5]}, "duration_s": 10, "planner": {"objective": "length"},
}


def test_vehicle_limits_bounds_v_max_by_the_speed_px4_sihs_own_drag_lets_the_tilt_hold(make_fake):
    # SIH's airframe: SIH_KDV / SIH_MASS = 1 1/s, MPC_TILTMAX_AIR 45 deg: g tan 45 / 1 = 9.81 m/s,
    # below MPC_XY_VEL_MAX (15 m/s for the link tests, 12 stock)
    fake = make_fake("px4", drag_per_s=1.0, params={"MPC_TILTMAX_AIR": 45.0})
    result = CliRunner().invoke(main, ["vehicle-limits", "--connect", _url(fake), "--timeout", "5"])
    assert result.exit_code == 0, result.stderr
    block = json.loads(result.stdout)["vehicle"]
    assert block["v_max_m_s"] == pytest.approx(9.80665 * math.tan(math.radians(45.0)) / 1.0, abs=1e-3)
    assert "SIH_KDV 1 / SIH_MASS 1 kg" in result.stderr and "below the speed parameter's 15.00 m/s" in result.stderr
    assert parse_mission({**_MISSION, "vehicle": block}).limits.v_max_m_s == pytest.approx(block["v_max_m_s"])
    # an operator's figure comes first: a drag of 0.5 holds 19.6 m/s, and the parameter binds
    result = CliRunner().invoke(main, ["vehicle-limits", "--connect", _url(fake), "--timeout", "5", "--drag", "0.5"])
    assert result.exit_code == 0, result.stderr
    assert json.loads(result.stdout)["vehicle"]["v_max_m_s"] == pytest.approx(15.0)
    assert "given with --drag" in result.stderr and "which binds" in result.stderr


def _summary(path, estimate):
    path.write_text(json.dumps({"outcome": "completed", "options": {"drag_ff": {"mode": "estimated",
                                                                                 "estimate": estimate}}}))
    return path


def test_vehicle_limits_takes_the_drag_a_previous_flight_estimated(make_fake, tmp_path):
    fake = make_fake("ardupilot")  # ANGLE_MAX 3000 cdeg: g tan 30 = 5.66 m/s^2; no drag parameter
    summary = _summary(tmp_path / "flight.summary.json", {
        "per_s": 0.8, "windows": 40, "seconds": 40.0, "speed_mean_m_s": 6.0, "residual_rms_m_s": 0.1,
        "stderr_per_s": 0.02, "source": "LOCAL_POSITION_NED velocity and ATTITUDE tilt"})
    result = CliRunner().invoke(main, ["vehicle-limits", "--connect", _url(fake), "--timeout", "5",
                                       "--drag-from", str(summary)])
    assert result.exit_code == 0, result.stderr
    holdable = 9.80665 * math.tan(math.radians(30.0)) / 0.8
    assert json.loads(result.stdout)["vehicle"]["v_max_m_s"] == pytest.approx(holdable, abs=1e-3)
    assert "estimated in the flight of flight.summary.json: 0.800 +- 0.020 1/s" in result.stderr
    assert "ANGLE_MAX" in result.stderr
    # without a figure: the parameter's speed, and a note saying where one would come from
    plain = CliRunner().invoke(main, ["vehicle-limits", "--connect", _url(fake), "--timeout", "5"])
    assert plain.exit_code == 0 and json.loads(plain.stdout)["vehicle"]["v_max_m_s"] == pytest.approx(15.0)
    assert "drag: no figure" in plain.stderr


@pytest.mark.parametrize(("content", "says"), [
    ("{not json", "invalid JSON"),
    ('{"options": {}}', "no options.drag_ff"),
    ('{"options": {"drag_ff": {"mode": "fixed", "estimate": null}}}', "no drag estimate"),
    ('{"options": {"drag_ff": {"estimate": {"per_s": 9.0}}}}', "outside [0, 5]"),
])
def test_vehicle_limits_refuses_a_bad_drag_summary_naming_the_file(content, says, tmp_path):
    bad = tmp_path / "bad.summary.json"
    bad.write_text(content)
    result = CliRunner().invoke(main, ["vehicle-limits", "--connect", "udpout:127.0.0.1:9", "--drag-from", str(bad)])
    assert result.exit_code == 2
    assert "bad.summary.json" in result.output and says in result.output


def test_vehicle_limits_takes_one_drag_figure(tmp_path):
    result = CliRunner().invoke(main, ["vehicle-limits", "--connect", "udpout:127.0.0.1:9", "--drag", "1",
                                       "--drag-from", str(_summary(tmp_path / "s.json", None))])
    assert result.exit_code == 2 and "not both" in result.output


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_vehicle_commands_print_the_resulting_state_and_a_plan_flies_from_the_air(flavor, make_fake, tmp_path):
    # the plan is flown to the end against the tracking watch's 1 m margin: at the tracking time
    # scale, where a pause of this (shared) process costs a third of the plan time it does at 12x
    # (seen at 12x on a loaded machine: 370 ms without a setpoint, 4.4 plan seconds, 53 m behind)
    fake = make_fake(flavor, time_scale=TRACKING_TIME_SCALE)
    name, per_m_s = SPEED[flavor]
    fake.params.set(fake.params.index_of(name), 17.0 * per_m_s)
    runner = CliRunner()
    common = ["--connect", _url(fake), "--time-scale", str(TRACKING_TIME_SCALE)]
    up = runner.invoke(main, ["vehicle", "takeoff", "--altitude", f"{HOP_ALTITUDE_M:g}", *common])
    assert up.exit_code == 0, up.stderr
    state = json.loads(up.stdout.splitlines()[-1])
    # within the take-off's 0.5 m tolerance, read back one telemetry sample later
    assert state["armed"] and abs(state["altitude_m"] - HOP_ALTITUDE_M) <= 0.6
    plan_path, mission_path = hop_files(tmp_path)  # a short plan: its start and end are the test
    fly = {"time_scale": TRACKING_TIME_SCALE, "rate_hz": TRACKING_RATE_HZ}
    refused = _fly(fake, plan_path, mission_path, tmp_path, **fly)  # airborne vehicle without --airborne
    assert refused.exit_code == 1 and "already armed" in refused.output
    gc.collect()  # a full collection now, not mid-flight: it would stop the fake and the flight alike
    flown = _fly(fake, plan_path, mission_path, tmp_path, "--airborne", **fly)
    assert flown.exit_code == 0, flown.output
    assert "outcome: completed" in flown.output
    land = runner.invoke(main, ["vehicle", "land", *common])
    assert land.exit_code == 0, land.stderr
    assert json.loads(land.stdout.splitlines()[-1])["armed"] is False
    bad = runner.invoke(main, ["vehicle", "takeoff", *common])
    assert bad.exit_code == 2 and "takeoff needs --altitude" in bad.stderr
