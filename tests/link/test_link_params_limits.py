"""The parameter protocol and the vehicle's own limits, over the real wire to the fake autopilot."""

from __future__ import annotations

import math

import pytest
from link_support import test_plan

from gcs.link import (
    ParamClient,
    ParameterNotFound,
    ParameterSetFailed,
    PlanExceedsLimits,
    VehicleLimits,
    check_plan,
    check_vehicle_for_plan,
    raised_limits,
    read_vehicle_limits,
)
from gcs.link.limits import ARDUCOPTER_SPECS, PX4_SPECS, Limit
from gcs.link.params import decode_param, encode_param
from planner import Certificate, parse_mission

SPEED_PARAM = {"px4": "MPC_XY_VEL_MAX", "ardupilot": "WPNAV_SPEED"}
SPEED_SCALE = {"px4": 1.0, "ardupilot": 0.01}  # raw -> m/s


def _connected(make_fake, make_link, flavor):
    fake = make_fake(flavor)
    link = make_link(fake)
    link.wait_heartbeat(timeout_s=5.0)
    return fake, link


def test_bytewise_and_c_cast_encodings_round_trip_and_differ_for_integers():
    # PX4 copies the int32's bytes into the float: 5 becomes a denormal, not 5.0
    wire = encode_param(5, 6, "bytewise")
    assert wire != 5.0 and 0 < wire < 1e-40
    assert decode_param(wire, 6, "bytewise") == 5.0
    assert encode_param(5, 6, "c_cast") == 5.0 and decode_param(5.0, 6, "c_cast") == 5.0
    assert decode_param(encode_param(-3, 2, "bytewise"), 2, "bytewise") == -3.0  # int8
    assert encode_param(12.5, 9, "bytewise") == 12.5  # floats are floats either way
    with pytest.raises(ValueError, match="integer value"):
        encode_param(2.5, 6, "bytewise")


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_reads_float_and_integer_params_in_the_vehicles_encoding(flavor, make_fake, make_link):
    fake, link = _connected(make_fake, make_link, flavor)
    client = ParamClient(link)
    assert client.encoding() == ("bytewise" if flavor == "px4" else "c_cast")  # from AUTOPILOT_VERSION
    speed = client.read(SPEED_PARAM[flavor])
    assert speed.value == pytest.approx(fake.params.get(SPEED_PARAM[flavor]))
    integer = "NAV_DLL_ACT" if flavor == "px4" else "DISARM_DELAY"
    value = client.read(integer)
    assert value.is_integer and value.value == fake.params.get(integer)


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_missing_param_is_an_error_naming_it(flavor, make_fake, make_link):
    _, link = _connected(make_fake, make_link, flavor)
    client = ParamClient(link, timeout_s=0.2, retries=2)
    with pytest.raises(ParameterNotFound, match="parameter NO_SUCH_PARAM not found") as info:
        client.read_many([SPEED_PARAM[flavor], "NO_SUCH_PARAM"])
    assert info.value.name == "NO_SUCH_PARAM"
    found = client.read_many([SPEED_PARAM[flavor], "NO_SUCH_PARAM"], missing_ok=True)
    assert set(found) == {SPEED_PARAM[flavor]}


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_set_reads_back_floats_and_integers(flavor, make_fake, make_link):
    fake, link = _connected(make_fake, make_link, flavor)
    client = ParamClient(link)
    name = SPEED_PARAM[flavor]
    new = 15.5 if flavor == "px4" else 1550.0
    echoed = client.set(name, new)
    assert echoed.value == pytest.approx(new) and fake.params.get(name) == pytest.approx(new)
    integer = "NAV_DLL_ACT" if flavor == "px4" else "DISARM_DELAY"
    client.set(integer, 2)  # byte-wise on PX4: a wrong encoding would store garbage
    assert fake.params.get(integer) == 2.0
    assert client.read(integer).value == 2.0
    with pytest.raises(ValueError, match="integer parameter"):
        client.set(integer, 2.5)


def test_set_of_an_unknown_param_names_it(make_fake, make_link):
    _, link = _connected(make_fake, make_link, "px4")
    with pytest.raises(ParameterNotFound, match="NO_SUCH_PARAM"):
        ParamClient(link, timeout_s=0.2, retries=2).set("NO_SUCH_PARAM", 1.0)


def test_set_failure_names_both_values():
    exc = ParameterSetFailed("MPC_XY_VEL_MAX", requested=15.5, actual=12.0)
    assert "MPC_XY_VEL_MAX" in str(exc) and "15.5" in str(exc) and "12" in str(exc)


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_reads_the_limits_in_si_with_the_raw_param_behind_each(flavor, make_fake, make_link):
    fake, link = _connected(make_fake, make_link, flavor)
    limits = read_vehicle_limits(link, client=ParamClient(link, timeout_s=0.3, retries=2))
    speed = limits.limit("speed_xy")
    assert speed.param == SPEED_PARAM[flavor]
    assert speed.value == pytest.approx(fake.params.get(SPEED_PARAM[flavor]) * SPEED_SCALE[flavor])
    specs = PX4_SPECS if flavor == "px4" else ARDUCOPTER_SPECS
    # every parameter is either read or listed as missing on this firmware
    assert {p.param for p in limits.params} | set(limits.missing) == {s.name for s in specs}
    block = limits.vehicle_block()
    assert block["v_max_m_s"] == pytest.approx(speed.value)
    mission = parse_mission({
        "name": "m", "area": {"x_min_m": 0, "x_max_m": 100, "y_min_m": 0, "y_max_m": 100},
        "vehicle": block, "start": {"position_m": [5, 5]}, "duration_s": 10,
        "planner": {"objective": "length"},
    })
    assert mission.limits.v_max_m_s == pytest.approx(speed.value)


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_a_plan_faster_than_the_vehicle_is_refused_naming_the_param_and_both_values(flavor, make_fake, make_link):
    fake, link = _connected(make_fake, make_link, flavor)
    name = SPEED_PARAM[flavor]
    plan = test_plan()
    limit_m_s = plan.certificate.speed_max_m_s - 2.0
    ParamClient(link).set(name, limit_m_s / SPEED_SCALE[flavor])
    check = check_vehicle_for_plan(link, plan.certificate, client=ParamClient(link, timeout_s=0.3, retries=2))
    assert not check.ok
    speed = [v for v in check.violations if v.quantity == "speed_xy"]
    assert len(speed) == 1 and speed[0].limit.param == name
    message = check.refusal(connect="udpout:127.0.0.1:1")
    assert name in message
    assert f"{plan.certificate.speed_max_m_s:.2f} m/s" in message and f"{limit_m_s:.2f} m/s" in message
    assert "gcs vehicle-limits --connect udpout:127.0.0.1:1" in message and "--set-vehicle-limits" in message
    with pytest.raises(PlanExceedsLimits, match=name):
        check.raise_if_refused()


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_raised_limits_sets_reads_back_and_restores_even_when_the_block_fails(flavor, make_fake, make_link):
    fake, link = _connected(make_fake, make_link, flavor)
    name = SPEED_PARAM[flavor]
    original = fake.params.get(name)
    need_m_s = original * SPEED_SCALE[flavor] + 3.0
    cert = test_plan().certificate.model_copy(update={"speed_max_m_s": need_m_s})
    check = check_vehicle_for_plan(link, cert, client=ParamClient(link, timeout_s=0.3, retries=2))
    with raised_limits(link, check) as changed:
        assert changed[name][0] == original
        assert fake.params.get(name) * SPEED_SCALE[flavor] >= need_m_s * 1.05 - 1e-6
        assert fake.params.get(name) * SPEED_SCALE[flavor] <= need_m_s * 1.06
    assert fake.params.get(name) == pytest.approx(original)
    with pytest.raises(RuntimeError, match="flight crashed"), raised_limits(link, check):
        assert fake.params.get(name) > original
        raise RuntimeError("flight crashed")
    assert fake.params.get(name) == pytest.approx(original)  # restored, read back from the fake itself
    assert ParamClient(link).read(name).value == pytest.approx(original)


def _limits(*params: Limit, flavor: str = "ardupilot") -> VehicleLimits:
    return VehicleLimits(flavor=flavor, params=params)


def _lim(quantity, param, raw, raw_unit, value, kinds=("setpoints", "mission")) -> Limit:
    return Limit(quantity=quantity, param=param, raw=raw, raw_unit=raw_unit, value=value, kinds=frozenset(kinds))


def test_check_holds_each_need_against_every_param_that_bounds_it():
    # ArduCopter defaults: WPNAV_SPEED 1000 cm/s, WPNAV_ACCEL 250 cm/s^2, ANGLE_MAX 3000 cdeg, ATC_SLEW_YAW 6000 cdeg/s
    g_tan30 = 9.80665 * math.tan(math.radians(30))
    limits = _limits(
        _lim("speed_xy", "WPNAV_SPEED", 1000, "cm/s", 10.0),
        _lim("accel_xy", "WPNAV_ACCEL", 250, "cm/s^2", 2.5),
        _lim("accel_xy", "ANGLE_MAX", 3000, "cdeg", g_tan30),
        _lim("yaw_rate", "ATC_SLEW_YAW", 6000, "cdeg/s", 60.0),
        _lim("yaw_rate", "ATC_RATE_Y_MAX", 0, "deg/s", None),  # 0 = no limit
    )
    cert = Certificate(speed_max_m_s=9.0, speed_min_m_s=1.0, turn_rate_max_deg_s=75.0, accel_max_m_s2=6.0)
    check = check_plan(limits, cert)
    got = {(v.quantity, v.limit.param) for v in check.violations}
    assert got == {("yaw_rate", "ATC_SLEW_YAW"), ("accel_xy", "WPNAV_ACCEL"), ("accel_xy", "ANGLE_MAX")}
    by_param = {v.limit.param: v for v in check.violations}
    assert by_param["WPNAV_ACCEL"].raised_raw() == pytest.approx(630.0)  # 6.0 * 1.05 m/s^2 in cm/s^2
    angle = by_param["ANGLE_MAX"].raised_raw()
    assert angle == math.ceil(angle)  # ANGLE_MAX is an integer parameter, rounded up
    assert 9.80665 * math.tan(math.radians(angle / 100)) >= 6.3
    assert by_param["ATC_SLEW_YAW"].raised_raw() == pytest.approx(7875.0)
    message = check.refusal()
    assert "ATC_SLEW_YAW" in message and "75.00 deg/s" in message and "60.00 deg/s" in message
    assert "WPNAV_ACCEL = 250 cm/s^2" in message and "longer duration_s" in message
    # within every limit: nothing to refuse
    assert check_plan(limits, Certificate(speed_max_m_s=9.9, speed_min_m_s=0.0, turn_rate_max_deg_s=59.0,
                                          accel_max_m_s2=2.4)).ok


def test_px4_setpoint_and_mission_flights_are_bounded_by_different_params():
    limits = _limits(
        _lim("speed_xy", "MPC_XY_VEL_MAX", 12, "m/s", 12.0),
        _lim("yaw_rate", "MC_YAWRATE_MAX", 200, "deg/s", 200.0, kinds=("setpoints",)),
        _lim("yaw_rate", "MPC_YAWRAUTO_MAX", 45, "deg/s", 45.0, kinds=("mission",)),
        flavor="px4",
    )
    cert = Certificate(speed_max_m_s=10.0, speed_min_m_s=1.0, turn_rate_max_deg_s=90.0, accel_max_m_s2=1.0)
    assert check_plan(limits, cert, kind="setpoints").ok
    refused = check_plan(limits, cert, kind="mission")
    assert [v.limit.param for v in refused.violations] == ["MPC_YAWRAUTO_MAX"]
    assert refused.unchecked == ("accel_xy",)  # no acceleration parameter in this table
    assert limits.vehicle_block() == {"v_min_m_s": 0.0, "v_max_m_s": 12.0, "turn_rate_max_deg_s": 200.0}
