"""Unit tests of the fake's point-mass dynamics, flat-earth frame and setpoint decoding."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from pyproj import Geod

from sitl_fixtures.dynamics import Body, Limits, Setpoint, attitude_rad, step, wrap_pi
from sitl_fixtures.geo import FlatEarth
from sitl_fixtures.setpoints import from_global_int, from_local_ned

LIMITS = Limits(max_speed_m_s=10.0, max_climb_m_s=3.0, max_descent_m_s=1.5, max_accel_m_s2=4.0)


def _fly(body, sp, seconds, dt=0.02, limits=LIMITS):
    trace = []
    for _ in range(round(seconds / dt)):
        body = step(body, sp, limits, dt_s=dt, airborne=True)
        trace.append(body)
    return body, trace


def test_position_hold_converges_without_overshoot_beyond_limits():
    start = Body(position_ned_m=np.array([0.0, 0.0, -5.0]))
    sp = Setpoint(position_ned_m=np.array([100.0, -50.0, -5.0]))
    end, trace = _fly(start, sp, 40.0)
    np.testing.assert_allclose(end.position_ned_m, [100.0, -50.0, -5.0], atol=0.05)
    speeds = np.array([np.linalg.norm(b.velocity_ned_m_s[:2]) for b in trace])
    accels = np.array([np.linalg.norm(b.accel_ned_m_s2) for b in trace])
    assert speeds.max() <= 10.0 + 1e-9
    assert accels.max() <= 4.0 + 1e-9
    assert speeds.max() > 9.9


def test_vertical_limits_and_ground_floor():
    body = Body()
    up, trace = _fly(body, Setpoint(position_ned_m=np.array([0.0, 0.0, -30.0])), 5.0)
    assert min(b.velocity_ned_m_s[2] for b in trace) >= -3.0 - 1e-12
    down, trace = _fly(up, Setpoint(position_ned_m=np.array([0.0, 0.0, 50.0])), 40.0)
    assert max(b.velocity_ned_m_s[2] for b in trace) <= 1.5 + 1e-12
    assert down.position_ned_m[2] == 0.0  # the ground stops it


def test_input_body_is_not_mutated_and_unpowered_body_falls():
    body = Body(position_ned_m=np.array([0.0, 0.0, -10.0]))
    before = body.position_ned_m.copy()
    step(body, Setpoint(position_ned_m=np.zeros(3)), LIMITS, dt_s=0.02, airborne=True)
    np.testing.assert_array_equal(body.position_ned_m, before)
    fallen = body
    for _ in range(200):
        fallen = step(fallen, Setpoint(), LIMITS, dt_s=0.02, airborne=False)
    assert fallen.position_ned_m[2] == 0.0
    np.testing.assert_array_equal(fallen.velocity_ned_m_s, np.zeros(3))


def test_masked_axes_drop_out_of_the_law():
    body = Body(position_ned_m=np.array([0.0, 0.0, -5.0]))
    sp = Setpoint(position_ned_m=np.array([math.nan, math.nan, -5.0]),
                  velocity_ned_m_s=np.array([2.0, 0.0, math.nan]))
    end, _ = _fly(body, sp, 5.0)
    assert end.velocity_ned_m_s[0] == pytest.approx(2.0, abs=1e-3)
    assert end.position_ned_m[2] == pytest.approx(-5.0, abs=1e-6)


def test_yaw_tracks_and_wraps():
    assert wrap_pi(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_pi(-math.pi) == math.pi
    body = Body(position_ned_m=np.array([0.0, 0.0, -5.0]), yaw_rad=3.0)
    end, _ = _fly(body, Setpoint(yaw_rad=-3.0), 3.0)
    assert end.yaw_rad == pytest.approx(-3.0, abs=1e-3)  # the short way, through pi


def test_yaw_rate_setpoint_is_integrated_and_limited():
    body = Body(position_ned_m=np.array([0.0, 0.0, -5.0]))
    end, _ = _fly(body, Setpoint(yaw_rate_rad_s=0.5), 2.0)
    assert end.yaw_rad == pytest.approx(1.0, abs=1e-9)
    fast, _ = _fly(body, Setpoint(yaw_rate_rad_s=10.0), 0.5)
    assert fast.yaw_rad == pytest.approx(LIMITS.max_yaw_rate_rad_s * 0.5, abs=1e-9)


def test_attitude_tilts_along_acceleration():
    body = Body(accel_ned_m_s2=np.array([9.80665, 0.0, 0.0]), yaw_rad=0.0)
    roll, pitch = attitude_rad(body)
    assert pitch == pytest.approx(-math.pi / 4)
    assert roll == pytest.approx(0.0)


def test_flat_earth_matches_the_ellipsoid_within_millimetres():
    origin = FlatEarth(45.0, 7.0, 100.0)
    geod = Geod(ellps="WGS84")
    for az, dist in [(0.0, 300.0), (90.0, 300.0), (37.0, 250.0)]:
        lon, lat, _ = geod.fwd(7.0, 45.0, az, dist)
        ned = origin.to_ned(lat, lon, 110.0)
        want = [dist * math.cos(math.radians(az)), dist * math.sin(math.radians(az)), -10.0]
        np.testing.assert_allclose(ned, want, atol=0.01)
        lat2, lon2, alt2 = origin.to_geodetic(ned)
        assert (float(lat2), float(lon2), float(alt2)) == pytest.approx((lat, lon, 110.0), abs=1e-10)


def test_setpoint_type_mask_and_frames():
    msg = mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b110111111000, 1.0, 2.0, -3.0,
        9, 9, 9, 9, 9, 9, 0.5, 0.1)
    sp = from_local_ned(msg)
    np.testing.assert_array_equal(sp.position_ned_m, [1.0, 2.0, -3.0])
    assert sp.velocity_ned_m_s is None and sp.accel_ned_m_s2 is None
    assert sp.yaw_rad is None and sp.yaw_rate_rad_s is None
    msg.type_mask = 0b0000_0000_0100  # z ignored only, yaw used
    sp = from_local_ned(msg)
    assert math.isnan(sp.position_ned_m[2]) and sp.yaw_rad == 0.5
    msg.coordinate_frame = mavlink.MAV_FRAME_BODY_NED
    assert from_local_ned(msg) is None
    origin = FlatEarth(45.0, 7.0, 50.0)
    glob = mavlink.MAVLink_set_position_target_global_int_message(
        0, 1, 1, mavlink.MAV_FRAME_GLOBAL_INT, 0b110111111000, 450000000, 70000000, 60.0,
        0, 0, 0, 0, 0, 0, 0, 0)
    np.testing.assert_allclose(from_global_int(glob, origin).position_ned_m, [0, 0, -10.0])
    glob.coordinate_frame = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    np.testing.assert_allclose(from_global_int(glob, origin).position_ned_m, [0, 0, -60.0])
    glob.coordinate_frame = mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT
    assert from_global_int(glob, origin) is None


finite = st.floats(min_value=-500.0, max_value=500.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(target=st.tuples(finite, finite, st.floats(-100.0, 0.0)),
       vel=st.tuples(finite, finite, finite), acc=st.tuples(finite, finite, finite),
       speed=st.floats(1.0, 25.0), accel=st.floats(0.5, 12.0))
def test_limits_hold_for_any_setpoint(target, vel, acc, speed, accel):
    limits = Limits(max_speed_m_s=speed, max_accel_m_s2=accel)
    body = Body(position_ned_m=np.array([0.0, 0.0, -10.0]))
    sp = Setpoint(position_ned_m=np.array(target), velocity_ned_m_s=np.array(vel),
                  accel_ned_m_s2=np.array(acc))
    for _ in range(100):
        body = step(body, sp, limits, dt_s=0.02, airborne=True)
        assert np.linalg.norm(body.velocity_ned_m_s[:2]) <= speed + 1e-9
        assert -limits.max_climb_m_s - 1e-9 <= body.velocity_ned_m_s[2] <= limits.max_descent_m_s + 1e-9
        assert np.linalg.norm(body.accel_ned_m_s2) <= accel + 1e-9
        assert body.position_ned_m[2] <= 0.0
        assert -math.pi < body.yaw_rad <= math.pi
