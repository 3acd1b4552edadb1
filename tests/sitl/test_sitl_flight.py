"""OFFBOARD / GUIDED rules, takeoff, setpoint tracking, RTL and LAND on the wire."""

from __future__ import annotations

import math
import time

import numpy as np
from sitl_support import POSITION_ONLY, mavlink


def _offboard_airborne(fake, gcs, alt_m=5.0):
    gcs.hello()
    assert gcs.enter_offboard((0.0, 0.0, -alt_m)) == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and -fake.state.position_ned_m[2] < alt_m - 0.2:
        gcs.send_setpoint(0.0, 0.0, -alt_m, type_mask=POSITION_ONLY)
        time.sleep(0.02)
    assert -fake.state.position_ned_m[2] >= alt_m - 0.2


def test_px4_offboard_needs_only_a_fresh_setpoint(make_fake, make_gcs):
    # PX4 1.15 checks that the last setpoint is younger than COM_OF_LOSS_T (measured: one
    # setpoint, then the switch, is accepted, as MAVSDK's offboard example does).
    fake = make_fake(flavor="px4", time_scale=2.0)
    gcs = make_gcs(fake)
    gcs.hello()
    assert gcs.set_mode("px4", "OFFBOARD") == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert gcs.recv("STATUSTEXT", where=lambda m: "OFFBOARD" in m.text) is not None
    gcs.send_setpoint(0, 0, -5, type_mask=POSITION_ONLY)
    assert fake.wait_for(lambda s: s.last_setpoint_time_s is not None, 1.0)
    assert gcs.set_mode("px4", "OFFBOARD") == mavlink.MAV_RESULT_ACCEPTED
    assert fake.state.mode == "OFFBOARD"
    assert gcs.set_mode("px4", "HOLD") == mavlink.MAV_RESULT_ACCEPTED
    # COM_OF_LOSS_T = 1 s of simulated time = 0.5 s of wall time here: now the setpoint is stale.
    time.sleep(0.7)
    assert gcs.set_mode("px4", "OFFBOARD") == mavlink.MAV_RESULT_TEMPORARILY_REJECTED


def test_px4_offboard_loss_follows_com_obl_rc_act_position_descends_without_rc(make_fake, make_gcs):
    # Default COM_OBL_RC_ACT 0 (Position): measured on PX4 SIH, the heartbeat shows POSCTL and,
    # with no RC to fly it, the vehicle descends at about MPC_LAND_SPEED.
    fake = make_fake(flavor="px4", time_scale=4.0)
    gcs = make_gcs(fake)
    _offboard_airborne(fake, gcs)
    assert fake.wait_for(lambda s: s.mode == "POSCTL", 2.0)
    state = fake.state
    assert 1.0 < state.mode_since_s - state.last_setpoint_time_s <= 1.0 + 0.02 + 1e-9
    assert gcs.recv("STATUSTEXT", where=lambda m: m.text == "Failsafe activated") is not None
    assert fake.wait_for(lambda s: s.velocity_ned_m_s[2] > 0.6, 2.0)
    assert fake.state.velocity_ned_m_s[2] <= 0.7 + 1e-6


def test_px4_offboard_takeoff_and_loss_of_stream_falls_back_to_hold(make_fake, make_gcs):
    fake = make_fake(flavor="px4", params={"COM_OBL_RC_ACT": 5})
    gcs = make_gcs(fake)
    _offboard_airborne(fake, gcs)
    gcs.drain()
    assert fake.wait_for(lambda s: s.mode == "HOLD", 2.0)
    state = fake.state
    # COM_OF_LOSS_T = 1 s of simulated time; the check runs every 0.02 s of sim time.
    assert 1.0 < state.mode_since_s - state.last_setpoint_time_s <= 1.0 + 0.02 + 1e-9
    text = gcs.recv("STATUSTEXT", where=lambda m: "offboard" in m.text.lower())
    assert text is not None and text.severity <= mavlink.MAV_SEVERITY_WARNING
    hold = (4 << 16) | (3 << 24)
    assert gcs.recv("HEARTBEAT", where=lambda m: m.custom_mode == hold) is not None
    # HOLD keeps the vehicle where it was (it brakes, it does not fall).
    time.sleep(0.25)
    assert abs(fake.state.position_ned_m[2] + 5.0) < 0.3


def test_px4_tracks_a_moving_setpoint_with_feed_forward(make_fake, make_gcs):
    fake = make_fake(flavor="px4", time_scale=4.0)
    gcs = make_gcs(fake)
    _offboard_airborne(fake, gcs)
    # A 20 m circle at 0.25 rad/s (5 m/s) in simulated time, sent at ~50 Hz wall.
    radius, omega, alt = 20.0, 0.25, 5.0
    errors = []
    t_start = fake.state.time_s
    end = time.monotonic() + 2.0
    while time.monotonic() < end:
        t = fake.state.time_s - t_start
        pos = (radius * math.cos(omega * t) - radius, radius * math.sin(omega * t), -alt)
        vel = (-radius * omega * math.sin(omega * t), radius * omega * math.cos(omega * t), 0.0)
        acc = (-radius * omega**2 * math.cos(omega * t), -radius * omega**2 * math.sin(omega * t), 0.0)
        gcs.send_setpoint(*pos, vel=vel, acc=acc, yaw=math.atan2(vel[1], vel[0]))
        if t > 4.0:  # after the entry transient
            errors.append(float(np.linalg.norm(fake.state.position_ned_m - np.array(pos))))
        time.sleep(0.02)
    assert fake.state.mode == "OFFBOARD"
    assert len(errors) > 20
    # Stated bound: with position, velocity and acceleration feed-forward the RMS
    # error stays below 0.5 m and the worst sample below 1.5 m (measured on an idle
    # 2-core machine: RMS 0.15 m, max 0.17 m; the margin absorbs scheduler hiccups of
    # the test thread, each 0.1 s wall = 0.4 s sim = 2 m of stale setpoint).
    errors = np.asarray(errors)
    assert float(np.sqrt(np.mean(errors**2))) < 0.5
    assert float(errors.max()) < 1.5
    speed = float(np.linalg.norm(fake.state.velocity_ned_m_s[:2]))
    assert abs(speed - radius * omega) < 1.0


def test_speed_and_acceleration_limits_are_respected(make_fake, make_gcs):
    fake = make_fake(flavor="px4", time_scale=10.0, max_speed_m_s=8.0, max_accel_m_s2=3.0)
    gcs = make_gcs(fake)
    _offboard_airborne(fake, gcs, alt_m=3.0)
    speeds = []
    end = time.monotonic() + 0.8
    while time.monotonic() < end:
        gcs.send_setpoint(500.0, 0.0, -3.0, type_mask=POSITION_ONLY)
        speeds.append(float(np.linalg.norm(fake.state.velocity_ned_m_s[:2])))
        time.sleep(0.02)
    assert max(speeds) <= 8.0 + 1e-9
    assert max(speeds) > 7.9  # it did reach the cap (3 m/s^2 -> 8 m/s in 2.7 s sim)


def test_global_int_setpoint_is_flown_in_the_flat_earth_frame(make_fake, make_gcs):
    fake = make_fake(flavor="px4", time_scale=10.0, home_alt_m=100.0)
    gcs = make_gcs(fake)
    _offboard_airborne(fake, gcs)
    # 10 m north, 20 m east, 8 m above home (relative-alt frame).
    lat = 45.0 + math.degrees(10.0 / 6367381.8)
    lon = 7.0 + math.degrees(20.0 / (6388838.3 * math.cos(math.radians(45.0))))
    end = time.monotonic() + 0.8
    while time.monotonic() < end:
        gcs.mav.set_position_target_global_int_send(
            0, 1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POSITION_ONLY,
            round(lat * 1e7), round(lon * 1e7), 8.0, 0, 0, 0, 0, 0, 0, 0, 0)
        time.sleep(0.02)
    np.testing.assert_allclose(fake.state.position_ned_m, [10.0, 20.0, -8.0], atol=0.3)
    gcs.drain()
    pos = gcs.recv("GLOBAL_POSITION_INT")
    assert abs(pos.alt - 108_000) < 500  # mm AMSL
    assert abs(pos.lat - round(lat * 1e7)) < 30  # 30 degE7 ~ 0.3 m


def test_unsupported_frame_setpoints_are_ignored(make_fake, make_gcs):
    fake = make_fake(flavor="px4", time_scale=10.0)
    gcs = make_gcs(fake)
    _offboard_airborne(fake, gcs, alt_m=3.0)
    end = time.monotonic() + 0.6
    while time.monotonic() < end:
        gcs.send_setpoint(0, 0, -3, type_mask=POSITION_ONLY)
        gcs.mav.set_position_target_local_ned_send(
            0, 1, 1, mavlink.MAV_FRAME_BODY_FRD, POSITION_ONLY, 50, 0, -3, 0, 0, 0, 0, 0, 0, 0, 0)
        time.sleep(0.05)
    assert np.linalg.norm(fake.state.position_ned_m[:2]) < 0.2


def test_px4_takeoff_command_then_land_disarms(make_fake, make_gcs):
    fake = make_fake(flavor="px4", time_scale=20.0)
    gcs = make_gcs(fake)
    gcs.hello()
    nan = float("nan")
    assert gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan, 4.0) == \
        mavlink.MAV_RESULT_ACCEPTED
    assert fake.state.mode == "TAKEOFF"
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    assert fake.wait_for(lambda s: s.mode == "HOLD", 4.0)
    assert abs(fake.state.position_ned_m[2] + 4.0) < 0.35
    state = gcs.recv("EXTENDED_SYS_STATE",
                     where=lambda m: m.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR)
    assert state is not None
    assert gcs.command(mavlink.MAV_CMD_NAV_LAND) == mavlink.MAV_RESULT_ACCEPTED
    assert fake.wait_for(lambda s: s.landed, 10.0)
    assert fake.wait_for(lambda s: not s.armed, 2.0)


def test_ardupilot_guided_takeoff_rules(make_fake, make_gcs):
    fake = make_fake(flavor="ardupilot", time_scale=20.0)
    gcs = make_gcs(fake)
    gcs.hello()
    takeoff = mavlink.MAV_CMD_NAV_TAKEOFF
    assert gcs.command(takeoff, 0, 0, 0, 0, 0, 0, 6.0) == mavlink.MAV_RESULT_FAILED  # not GUIDED
    assert gcs.set_mode("ardupilot", "GUIDED") == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.command(takeoff, 0, 0, 0, 0, 0, 0, 6.0) == mavlink.MAV_RESULT_FAILED  # disarmed
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    # Setpoints while landed in GUIDED do not lift the vehicle.
    for _ in range(5):
        gcs.send_setpoint(0, 0, -10, type_mask=POSITION_ONLY)
        time.sleep(0.05)
    assert fake.state.landed
    assert gcs.command(takeoff, 0, 0, 0, 0, 0, 0, 6.0) == mavlink.MAV_RESULT_ACCEPTED
    assert fake.wait_for(lambda s: -s.position_ned_m[2] > 5.7, 5.0)
    assert fake.state.mode == "GUIDED"
    hb = gcs.recv("HEARTBEAT", where=lambda m: m.system_status == mavlink.MAV_STATE_ACTIVE)
    assert hb.custom_mode == 4
    # A single setpoint is held: ArduPilot does not leave GUIDED when they stop.
    gcs.send_setpoint(10, -5, -6, type_mask=POSITION_ONLY)
    assert fake.wait_for(lambda s: np.linalg.norm(s.position_ned_m - [10, -5, -6]) < 0.2, 5.0)
    time.sleep(0.5)
    assert fake.state.mode == "GUIDED"


def test_ardupilot_ignores_setpoints_unless_armed_in_guided(make_fake, make_gcs):
    fake = make_fake(flavor="ardupilot", time_scale=10.0)
    gcs = make_gcs(fake)
    gcs.hello()
    gcs.set_mode("ardupilot", "LOITER")
    gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    for _ in range(10):
        gcs.send_setpoint(0, 0, -5, type_mask=POSITION_ONLY)
        time.sleep(0.02)
    time.sleep(0.3)
    assert fake.state.landed and fake.state.mode == "LOITER"


def test_leave_offboard_fault(make_fake, make_gcs):
    fake = make_fake(flavor="px4")
    gcs = make_gcs(fake)
    _offboard_airborne(fake, gcs, alt_m=3.0)
    assert fake.state.mode == "OFFBOARD"
    fake.leave_offboard()
    assert fake.state.mode == "HOLD"
    text = gcs.recv("STATUSTEXT", where=lambda m: "left offboard" in m.text)
    assert text is not None and "HOLD" in text.text
    hold = (4 << 16) | (3 << 24)
    assert gcs.recv("HEARTBEAT", where=lambda m: m.custom_mode == hold) is not None


def test_ardupilot_leave_guided_fault(make_fake, make_gcs):
    fake = make_fake(flavor="ardupilot", time_scale=20.0)
    gcs = make_gcs(fake)
    assert gcs.guided_takeoff(fake, alt_m=3.0)
    fake.leave_offboard()
    assert gcs.recv("HEARTBEAT", where=lambda m: m.custom_mode == 5) is not None
    assert fake.state.mode == "LOITER"


def test_rtl_climbs_returns_and_lands(make_fake, make_gcs):
    fake = make_fake(flavor="ardupilot", time_scale=20.0)
    gcs = make_gcs(fake)
    gcs.hello()
    gcs.mav.param_set_send(1, 1, b"RTL_ALT", 800.0, mavlink.MAV_PARAM_TYPE_REAL32)
    assert gcs.recv("PARAM_VALUE", where=lambda m: m.param_id == "RTL_ALT").param_value == 800.0
    gcs.set_mode("ardupilot", "GUIDED")
    gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 4.0)
    gcs.send_setpoint(0, 0, -4, type_mask=POSITION_ONLY)
    assert fake.wait_for(lambda s: -s.position_ned_m[2] > 3.7, 4.0)
    gcs.send_setpoint(20, 10, -4, type_mask=POSITION_ONLY)
    assert fake.wait_for(lambda s: np.linalg.norm(s.position_ned_m[:2] - [20, 10]) < 0.5, 4.0)
    assert gcs.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH) == mavlink.MAV_RESULT_ACCEPTED
    max_alt = 0.0
    deadline = time.monotonic() + 8.0
    while time.monotonic() < deadline and not fake.state.landed:
        max_alt = max(max_alt, -fake.state.position_ned_m[2])
        time.sleep(0.02)
    state = fake.state
    assert state.landed
    assert np.linalg.norm(state.position_ned_m[:2]) < 1.0
    assert 7.5 < max_alt < 8.5
