"""Operator commands on both flavours of the fake, over the real wire: each ends in a stated state
from which the next command works."""

from __future__ import annotations

import pytest
from link_support import TIME_SCALE

from gcs.link import CommandDenied, Operator, PreflightError

HOLD = {"px4": "AUTO.LOITER", "ardupilot": "BRAKE"}
AFTER_TAKEOFF = {"px4": "AUTO.LOITER", "ardupilot": "GUIDED"}
RTL = {"px4": "AUTO.RTL", "ardupilot": "RTL"}
# a return altitude below the take-off's: RTL lands from where it is, without the stock climb to
# 30 m (PX4) / 15 m (ArduCopter) and the descent from there at the landing speed
RTL_LOW = {"px4": {"RTL_RETURN_ALT": 5.0}, "ardupilot": {"RTL_ALT": 500.0}}


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_takeoff_hold_land_arm_disarm_in_sequence(flavor, make_fake, make_link):
    fake = make_fake(flavor)
    op = Operator(make_link(fake), time_scale=TIME_SCALE)
    up = op.takeoff(altitude_m=12.0)
    # reached within 0.5 m by one altitude message; the status reads another, up to one sample
    # of the climb older on a busy machine (seen: 11.49 m)
    assert up.armed and up.mode == AFTER_TAKEOFF[flavor] and abs(up.altitude_m - 12.0) <= 0.6
    assert abs(-fake.state.position_ned_m[2] - 12.0) <= 0.6  # the vehicle's own truth, not only telemetry
    with pytest.raises(PreflightError, match="already flying"):
        op.takeoff(altitude_m=15.0)
    held = op.hold()
    assert held.mode == HOLD[flavor] and held.armed
    with pytest.raises(CommandDenied):  # disarming in the air is the vehicle's to refuse
        op.disarm()
    down = op.land()
    assert not down.armed and down.altitude_m < 0.5
    armed = op.arm()  # the next command works from the landed state
    assert armed.armed
    assert not op.disarm().armed
    again = op.takeoff(altitude_m=6.0)  # and a second take-off after landing
    assert again.armed and abs(again.altitude_m - 6.0) <= 0.5


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_rtl_returns_home_and_lands(flavor, make_fake, make_link):
    fake = make_fake(flavor, params=RTL_LOW[flavor])
    link = make_link(fake)
    op = Operator(link, time_scale=TIME_SCALE)
    op.takeoff(altitude_m=10.0)
    returning = op.rtl()
    assert returning.mode == RTL[flavor]
    home = op.rtl(wait_landed=True)
    assert not home.armed
    assert abs(fake.state.position_ned_m[0]) < 1.5 and abs(fake.state.position_ned_m[1]) < 1.5


def test_bad_arguments_name_the_problem(make_fake, make_link):
    op = Operator(make_link(make_fake("px4")), time_scale=TIME_SCALE)
    with pytest.raises(ValueError, match="altitude_m must be between 1 and 500 m, got -3"):
        op.takeoff(altitude_m=-3)
    with pytest.raises(ValueError, match="action must be one of"):
        op.run("loop-the-loop")
    with pytest.raises(ValueError, match="altitude_m is only for takeoff"):
        op.run("land", altitude_m=5.0)
