"""Telemetry content, COMMAND_INT, reposition, mission current and auto-disarm."""

from __future__ import annotations

import math
import time

import numpy as np
from sitl_support import POSITION_ONLY, mavlink


def _airborne_px4(fake, gcs, alt_m=5.0, home_alt_m=0.0):
    gcs.hello()
    nan = float("nan")
    # PX4's NAV_TAKEOFF altitude is AMSL.
    assert gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan, home_alt_m + alt_m) == \
        mavlink.MAV_RESULT_ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    assert fake.wait_for(lambda s: s.mode == "HOLD" and not s.landed, 4.0)


def test_streams_are_consistent_with_the_truth(make_fake, make_gcs):
    fake = make_fake(flavor="px4", time_scale=20.0, home_alt_m=250.0)
    gcs = make_gcs(fake)
    _airborne_px4(fake, gcs, home_alt_m=250.0)
    gcs.drain()
    local = gcs.recv("LOCAL_POSITION_NED")
    glob = gcs.recv("GLOBAL_POSITION_INT")
    status = gcs.recv("SYS_STATUS")
    ext = gcs.recv("EXTENDED_SYS_STATE")
    att = gcs.recv("ATTITUDE")
    assert abs(local.z + 5.0) < 0.35
    assert abs(glob.relative_alt - 5000) < 350 and abs(glob.alt - 255_000) < 350
    assert abs(glob.lat - 450000000) < 10 and abs(glob.lon - 70000000) < 10
    assert status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_GPS
    assert 0 < status.battery_remaining <= 100
    assert ext.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
    assert abs(att.roll) < 0.05 and abs(att.pitch) < 0.05
    # time_boot_ms is simulated: it advances time_scale times faster than the wall.
    t0, w0 = gcs.recv("LOCAL_POSITION_NED").time_boot_ms, time.monotonic()
    time.sleep(0.3)
    gcs.drain()
    t1, w1 = gcs.recv("LOCAL_POSITION_NED").time_boot_ms, time.monotonic()
    assert 14.0 < (t1 - t0) / 1000.0 / (w1 - w0) < 26.0


def test_yaw_follows_the_setpoint_in_attitude_and_heading(make_fake, make_gcs):
    fake = make_fake(flavor="px4", time_scale=10.0)
    gcs = make_gcs(fake)
    gcs.hello()
    assert gcs.enter_offboard((0.0, 0.0, -3.0)) == mavlink.MAV_RESULT_ACCEPTED
    gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    yaw_mask = POSITION_ONLY & ~1024  # position and yaw
    end = time.monotonic() + 0.7
    while time.monotonic() < end:
        gcs.send_setpoint(0, 0, -3, yaw=-math.pi / 2, type_mask=yaw_mask)
        time.sleep(0.02)
    assert abs(fake.state.yaw_rad + math.pi / 2) < 0.01
    gcs.drain()
    assert abs(gcs.recv("ATTITUDE").yaw + math.pi / 2) < 0.02
    assert abs(gcs.recv("GLOBAL_POSITION_INT").hdg - 27000) <= 100  # 270 deg, cdeg


def test_command_int_takeoff_and_reposition(make_fake, make_gcs):
    fake = make_fake(flavor="ardupilot", time_scale=20.0)
    gcs = make_gcs(fake)
    gcs.hello()
    gcs.set_mode("ardupilot", "GUIDED")
    gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    gcs.mav.command_int_send(1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                             mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 0, 4.0)
    ack = gcs.recv("COMMAND_ACK", where=lambda m: m.command == mavlink.MAV_CMD_NAV_TAKEOFF)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert fake.wait_for(lambda s: -s.position_ned_m[2] > 3.7, 3.0)
    north = 450000000 + round(math.degrees(12.0 / 6367381.8) * 1e7)
    gcs.mav.command_int_send(1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                             mavlink.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, float("nan"),
                             north, 70000000, 6.0)
    ack = gcs.recv("COMMAND_ACK", where=lambda m: m.command == mavlink.MAV_CMD_DO_REPOSITION)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert fake.wait_for(lambda s: np.linalg.norm(s.position_ned_m - [12, 0, -6]) < 0.2, 4.0)
    assert fake.state.mode == "GUIDED"


def test_px4_reposition_holds_there_and_refuses_on_ground(make_fake, make_gcs):
    fake = make_fake(flavor="px4", time_scale=20.0)
    gcs = make_gcs(fake)
    gcs.hello()
    east = 70000000 + round(math.degrees(8.0 / (6388838.3 * math.cos(math.radians(45)))) * 1e7)
    assert gcs.command(mavlink.MAV_CMD_DO_REPOSITION, -1, 1, 0, float("nan"), 45.0,
                       east / 1e7, 7.0) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    _airborne_px4(fake, gcs)
    assert gcs.command(mavlink.MAV_CMD_DO_REPOSITION, -1, 1, 0, float("nan"), 45.0,
                       east / 1e7, 7.0) == mavlink.MAV_RESULT_ACCEPTED
    assert fake.wait_for(lambda s: np.linalg.norm(s.position_ned_m - [0, 8, -7]) < 0.3, 4.0)
    assert fake.state.mode == "HOLD"


def test_mission_set_current_and_current_stream(make_fake, make_gcs):
    fake = make_fake(flavor="px4")
    gcs = make_gcs(fake)
    gcs.hello()
    gcs.mav.mission_count_send(1, 1, 3, 0)
    for seq in range(3):
        assert gcs.recv("MISSION_REQUEST_INT").seq == seq
        gcs.mav.mission_item_int_send(1, 1, seq, mavlink.MAV_FRAME_LOCAL_NED,
                                      mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
                                      seq * 50_000, 0, -5.0, 0)
    assert gcs.recv("MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED
    gcs.mav.mission_set_current_send(1, 1, 2)
    assert gcs.recv("MISSION_CURRENT", where=lambda m: m.seq == 2).total == 3
    assert fake.state.mission_current == 2


def test_auto_disarm_when_armed_but_never_taking_off(make_fake, make_gcs):
    # at 5x, 100 ms of wall time between the disarm and this test's look at it is 0.5 s simulated
    fake = make_fake(flavor="px4", time_scale=5.0)
    gcs = make_gcs(fake)
    gcs.hello()
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    armed_at = fake.state.time_s
    assert fake.wait_for(lambda s: not s.armed, 4.0)
    # COM_DISARM_PRFLT = 10 s (sim); armed_at is read just after the ACK, a step or two late.
    assert 9.9 <= fake.state.time_s - armed_at < 10.5
    assert gcs.recv("STATUSTEXT", where=lambda m: "auto preflight disarming" in m.text)
    # Disabled by the parameter (<= 0), as on PX4.
    gcs.mav.param_set_send(1, 1, b"COM_DISARM_PRFLT", -1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    gcs.recv("PARAM_VALUE")
    gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    time.sleep(2.4)  # 12 s of simulated time
    assert fake.state.armed
