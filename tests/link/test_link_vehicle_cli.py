"""``gcs fly`` against the vehicle's own limits, ``gcs vehicle-limits`` and ``gcs vehicle``, end to end on the fake."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner
from link_support import RATE_HZ, TIME_SCALE, test_plan
from test_link_fly_cli import _files

from gcs.cli import main
from gcs.link import ParamClient, VehicleLink, open_transport
from planner import parse_mission

SPEED = {"px4": ("MPC_XY_VEL_MAX", 1.0), "ardupilot": ("WPNAV_SPEED", 100.0)}  # name, raw per m/s


def _url(fake) -> str:
    return f"udpout:127.0.0.1:{fake.address[1]}"


def _fly(fake, plan_path, mission_path, tmp_path, *extra: str):
    return CliRunner().invoke(main, [
        "fly", str(plan_path), "--mission", str(mission_path), "--connect", _url(fake),
        "--rate", str(RATE_HZ), "--time-scale", str(TIME_SCALE), "--log-dir", str(tmp_path / "logs"), *extra,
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
    fake.faults.reject_arm = "test: arming refused"
    original = _read_back(fake, "MPC_XY_VEL_MAX")
    plan_path, mission_path = _files(tmp_path)
    result = _fly(fake, plan_path, mission_path, tmp_path, "--set-vehicle-limits")
    assert result.exit_code == 1, result.output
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


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_vehicle_commands_print_the_resulting_state_and_a_plan_flies_from_the_air(flavor, make_fake, tmp_path):
    fake = make_fake(flavor)
    name, per_m_s = SPEED[flavor]
    fake.params.set(fake.params.index_of(name), 17.0 * per_m_s)
    runner = CliRunner()
    common = ["--connect", _url(fake), "--time-scale", str(TIME_SCALE)]
    up = runner.invoke(main, ["vehicle", "takeoff", "--altitude", "15", *common])
    assert up.exit_code == 0, up.stderr
    state = json.loads(up.stdout.splitlines()[-1])
    # within the take-off's 0.5 m tolerance, read back one telemetry sample later
    assert state["armed"] and abs(state["altitude_m"] - 15) <= 0.6
    plan_path, mission_path = _files(tmp_path)
    refused = _fly(fake, plan_path, mission_path, tmp_path)  # airborne vehicle without --airborne
    assert refused.exit_code == 1 and "already armed" in refused.output
    flown = _fly(fake, plan_path, mission_path, tmp_path, "--airborne")
    assert flown.exit_code == 0, flown.output
    assert "outcome: completed" in flown.output
    land = runner.invoke(main, ["vehicle", "land", *common])
    assert land.exit_code == 0, land.stderr
    assert json.loads(land.stdout.splitlines()[-1])["armed"] is False
    bad = runner.invoke(main, ["vehicle", "takeoff", *common])
    assert bad.exit_code == 2 and "takeoff needs --altitude" in bad.stderr
