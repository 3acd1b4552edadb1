"""The fake against what was measured on PX4 v1.15.2 SIH and ArduCopter 4.7.0-dev SITL.

Each test names the measurement it holds the fake to (sitl_fixtures/README.md has them all).
"""

from __future__ import annotations

import math
import time

import numpy as np
from sitl_support import POSITION_ONLY, mavlink

PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK
NAN = math.nan


def _ids(gcs, duration_s):
    seen: dict[str, int] = {}
    end = time.monotonic() + duration_s
    while time.monotonic() < end:
        gcs.heartbeat()
        msg = gcs.conn.recv_match(blocking=True, timeout=0.1)
        if msg is not None:
            seen[msg.get_type()] = seen.get(msg.get_type(), 0) + 1
    return seen


def test_px4_refuses_to_arm_until_its_estimator_settles(make_fake, make_gcs):
    # Measured: TEMPORARILY_REJECTED and "Arming denied: Resolve system health failures first"
    # (two STATUSTEXT chunks) for ~35 s; SYS_STATUS health gets PREARM_CHECK when ready,
    # present never has it.
    fake = make_fake(flavor="px4", time_scale=4.0, ready_after_s=6.0)
    gcs = make_gcs(fake)
    gcs.hello()
    status = gcs.recv("SYS_STATUS")
    assert not status.onboard_control_sensors_present & PREARM
    assert not status.onboard_control_sensors_health & PREARM
    gcs.drain()
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, NAN, NAN, NAN, NAN, NAN, NAN) == \
        mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    first = gcs.recv("STATUSTEXT", where=lambda m: m.text.startswith("Arming denied"))
    assert first.text == "Arming denied: Resolve system health failures firs" and first.id != 0
    rest = gcs.recv("STATUSTEXT", where=lambda m: m.id == first.id and m.chunk_seq == 1)
    assert rest.text == "t"
    assert fake.wait_for(lambda s: s.ready, 3.0)
    healthy = gcs.recv("SYS_STATUS", timeout_s=3.0,
                       where=lambda m: m.onboard_control_sensors_health & PREARM)
    assert healthy is not None and not healthy.onboard_control_sensors_present & PREARM
    assert fake.state.time_s >= 6.0
    # MAVSDK's arm: param1 1, NaN everywhere else; PX4 accepts it.
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, NAN, NAN, NAN, NAN, NAN, NAN) == \
        mavlink.MAV_RESULT_ACCEPTED


def test_ardupilot_refuses_guided_until_the_ekf_has_a_position(make_fake, make_gcs):
    # Measured (speedup 1): GPS at 9.8 s, pre-arm health bit at 23.7 s, EKF flags 0xA7
    # (CONST_POS_MODE) then 0x33F, GUIDED accepted at 44.6 s; PREARM in present and enabled.
    fake = make_fake(flavor="ardupilot", time_scale=4.0, ready_after_s=10.0)
    gcs = make_gcs(fake)
    gcs.hello()
    for msg_id in (mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT, mavlink.MAVLINK_MSG_ID_SYS_STATUS,
                   mavlink.MAVLINK_MSG_ID_GPS_RAW_INT):
        assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 100_000) == \
            mavlink.MAV_RESULT_ACCEPTED
    assert gcs.set_mode("ardupilot", "GUIDED") == mavlink.MAV_RESULT_FAILED
    ekf = gcs.recv("EKF_STATUS_REPORT", where=lambda m: m.flags & mavlink.EKF_CONST_POS_MODE)
    assert ekf.flags == 0xA7
    status = gcs.recv("SYS_STATUS")
    assert status.onboard_control_sensors_present & PREARM
    assert status.onboard_control_sensors_enabled & PREARM
    assert fake.wait_for(lambda s: s.prearm_ok, 3.0) and not fake.state.ready
    gcs.drain()
    assert gcs.recv("GPS_RAW_INT").fix_type == mavlink.GPS_FIX_TYPE_RTK_FIXED
    assert gcs.set_mode("ardupilot", "GUIDED") == mavlink.MAV_RESULT_FAILED
    assert fake.wait_for(lambda s: s.ready, 3.0)
    assert gcs.recv("EKF_STATUS_REPORT", where=lambda m: m.flags == 0x33F) is not None
    assert gcs.set_mode("ardupilot", "GUIDED") == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED


def _until_params(fake, values: dict[str, float], timeout_s: float = 3.0) -> None:
    deadline = time.monotonic() + timeout_s
    while any(fake.params.get(name) != value for name, value in values.items()):
        assert time.monotonic() < deadline, {name: fake.params.get(name) for name in values}
        time.sleep(0.01)


def test_ardupilot_streams_only_what_it_is_asked_for(make_fake, make_gcs):
    fake = make_fake(flavor="ardupilot")
    gcs = make_gcs(fake)
    gcs.hello()
    unasked = _ids(gcs, 1.2)
    # HOME_POSITION only once, when home is set (if this GCS was already there then).
    assert set(unasked) <= {"HEARTBEAT", "TIMESYNC", "STATUSTEXT", "HOME_POSITION"}
    assert unasked.get("HOME_POSITION", 0) <= 1
    # REQUEST_DATA_STREAM POSITION at 8 Hz: both positions, nothing else; it sets MAV1_POSITION.
    gcs.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_POSITION, 8, 1)
    seen = _ids(gcs, 1.0)
    assert {"GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"} <= set(seen)
    assert "ATTITUDE" not in seen and 5 <= seen["GLOBAL_POSITION_INT"] <= 11
    assert fake.params.get("MAV1_POSITION") == 8
    gcs.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_EXTRA1, 4, 1)
    gcs.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_POSITION, 0, 0)
    # REQUEST_DATA_STREAM has no ACK: wait until the fake has taken both, and for a position
    # report it sent just before to arrive, then drain it
    _until_params(fake, {"MAV1_EXTRA1": 4, "MAV1_POSITION": 0})
    time.sleep(0.05)
    gcs.drain()
    seen = _ids(gcs, 1.0)
    assert "ATTITUDE" in seen and "GLOBAL_POSITION_INT" not in seen
    # SET_MESSAGE_INTERVAL per message: -1 stops one, 0 gives back the group's rate.
    assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, -1) \
        == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_VFR_HUD,
                       200_000) == mavlink.MAV_RESULT_ACCEPTED
    gcs.drain()
    seen = _ids(gcs, 1.0)
    assert "ATTITUDE" not in seen and seen.get("VFR_HUD", 0) >= 3
    assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 0) \
        == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.recv("ATTITUDE", timeout_s=1.0) is not None
    # HOME_POSITION is not streamed; REQUEST_MESSAGE gets it.
    assert gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION) == \
        mavlink.MAV_RESULT_ACCEPTED
    assert gcs.recv("HOME_POSITION").latitude == 450000000


def test_ardupilot_stream_rate_params_act_at_boot_not_on_param_set(make_fake, make_gcs):
    # Measured: PARAM_SET MAV2_POSITION 5 at run time starts nothing; set at boot it streams.
    fake = make_fake(flavor="ardupilot")
    gcs = make_gcs(fake)
    gcs.hello()
    gcs.mav.param_set_send(1, 1, b"MAV1_POSITION", 5.0, mavlink.MAV_PARAM_TYPE_INT16)
    assert gcs.recv("PARAM_VALUE").param_value == 5.0
    assert "GLOBAL_POSITION_INT" not in _ids(gcs, 1.0)
    booted = make_fake(flavor="ardupilot", params={"MAV1_POSITION": 5})
    g = make_gcs(booted)
    g.hello()
    assert 3 <= _ids(g, 1.0).get("GLOBAL_POSITION_INT", 0) <= 7


def test_px4_streams_its_gcs_link_set_and_both_answer_timesync_and_ping(make_fake, make_gcs):
    fake = make_fake(flavor="px4")
    gcs = make_gcs(fake)
    gcs.hello()
    seen = _ids(gcs, 2.2)
    assert {"GPS_RAW_INT", "VFR_HUD", "BATTERY_STATUS", "SYS_STATUS", "EXTENDED_SYS_STATE",
            "HOME_POSITION", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ATTITUDE"} <= set(seen)
    assert 8 <= seen["GPS_RAW_INT"] <= 13  # 5 Hz
    for flavor in ("px4", "ardupilot"):
        other = make_fake(flavor=flavor)
        g = make_gcs(other)
        g.hello()
        assert other.wait_for(lambda s: s.time_s > 0.1, 1.0)
        g.mav.timesync_send(0, 12345)
        reply = g.recv("TIMESYNC", where=lambda m: m.ts1 == 12345)
        assert reply is not None and reply.tc1 > 0, (flavor, reply)
        g.mav.ping_send(777, 7, 0, 0)
        pong = g.recv("PING", where=lambda m: m.seq == 7)
        assert pong.time_usec == 777 and pong.target_system == 255


def test_nan_in_unused_or_optional_params_is_accepted_where_the_firmware_accepts_it(make_fake, make_gcs):
    px4 = make_fake(flavor="px4")
    gcs = make_gcs(px4)
    gcs.hello()
    main, sub = 4, 3  # AUTO.LOITER (Hold); MAVSDK sets params 1-3, NaN in 4-7
    assert gcs.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6,
                       NAN, NAN, NAN, NAN, NAN) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED  # no setpoint
    assert gcs.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main,
                       sub, NAN, NAN, NAN, NAN) == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_VFR_HUD,
                       100_000, NAN, NAN, NAN, NAN, NAN) == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION,
                       NAN, NAN, NAN, NAN, NAN, NAN) == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, NAN, NAN, NAN, NAN, NAN, NAN) == \
        mavlink.MAV_RESULT_ACCEPTED
    # ArduCopter SITL aborts (floating-point exception) on NaN in arm param2: the fake denies it
    # and says why; NaN in params ArduCopter does not read (DO_SET_MODE 3-7) is fine.
    ap = make_fake(flavor="ardupilot")
    g = make_gcs(ap)
    g.hello()
    g.drain()
    assert g.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, NAN) == mavlink.MAV_RESULT_DENIED
    assert g.recv("STATUSTEXT", where=lambda m: "aborts" in m.text) is not None
    assert g.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 5,
                     NAN, NAN, NAN, NAN, NAN) == mavlink.MAV_RESULT_ACCEPTED
    assert ap.state.mode == "LOITER"


def _peak_speed_on_a_long_leg(fake, gcs, target=(80.0, 0.0, -5.0), seconds=5.0):
    peak = 0.0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        gcs.send_setpoint(*target, type_mask=POSITION_ONLY)
        peak = max(peak, float(np.hypot(*fake.state.velocity_ned_m_s[:2])))
        time.sleep(0.02)
    return peak


def test_px4_offboard_speed_follows_mpc_xy_vel_max_read_live(make_fake, make_gcs):
    # Measured: MPC_XY_VEL_MAX 8 over an 80 m offboard leg peaked at 7.55 m/s.
    fake = make_fake(flavor="px4", time_scale=5.0)
    gcs = make_gcs(fake)
    gcs.hello()
    gcs.mav.param_set_send(1, 1, b"MPC_XY_VEL_MAX", 8.0, mavlink.MAV_PARAM_TYPE_REAL32)
    assert gcs.recv("PARAM_VALUE").param_value == 8.0
    assert gcs.enter_offboard((0.0, 0.0, -5.0)) == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    peak = _peak_speed_on_a_long_leg(fake, gcs)
    assert 7.0 < peak <= 8.0 + 1e-9
    # The acceleration never exceeds MPC_ACC_HOR_MAX (5 m/s^2) in OFFBOARD.
    assert fake.vehicle.limits_now().max_accel_m_s2 == 5.0


def test_ardupilot_guided_speed_follows_wpnav_speed(make_fake, make_gcs):
    fake = make_fake(flavor="ardupilot", time_scale=5.0)
    gcs = make_gcs(fake)
    assert gcs.guided_takeoff(fake, alt_m=5.0)
    peak = _peak_speed_on_a_long_leg(fake, gcs)
    assert 9.0 < peak <= 10.0 + 1e-9  # WPNAV_SPEED 1000 cm/s
    limits = fake.vehicle.limits_now()
    assert limits.max_accel_m_s2 == 2.5 and limits.max_climb_m_s == 2.5  # WPNAV_ACCEL, _SPEED_UP


def test_ardupilot_disarms_after_disarm_delay_without_takeoff(make_fake, make_gcs):
    # Measured: armed in GUIDED at 45.66 s, "Disarming motors" at 55.66 s (DISARM_DELAY 10).
    fake = make_fake(flavor="ardupilot", time_scale=10.0)
    gcs = make_gcs(fake)
    gcs.hello()
    assert gcs.set_mode("ardupilot", "GUIDED") == mavlink.MAV_RESULT_ACCEPTED
    # the arm happens between these two readings of the fake's clock (a busy machine reads the
    # second one late: once 0.04 s of vehicle time after the arm)
    before = fake.state.time_s
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    after = fake.state.time_s
    assert fake.wait_for(lambda s: not s.armed, 2.5)
    disarmed = fake.state.time_s
    assert disarmed - before >= 10.0 - 1e-9  # 10.04 - 0.04 is 9.99999999999987 in floats
    assert disarmed - after <= 10.5  # and read within 50 ms of wall time of the disarm
    assert gcs.recv("STATUSTEXT", where=lambda m: m.text == "Disarming motors") is not None


def test_ardupilot_mission_slot_zero_reads_back_as_home(make_fake, make_gcs):
    from test_sitl_mission_params import _item, upload

    fake = make_fake(flavor="ardupilot", home_lat_deg=45.5, home_lon_deg=7.25, home_alt_m=120.0)
    gcs = make_gcs(fake)
    gcs.hello()
    placeholder = _item(0, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, frame=mavlink.MAV_FRAME_GLOBAL_INT)
    wp = _item(1, mavlink.MAV_CMD_NAV_WAYPOINT, 455000000, 72500000, 10.0,
               frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
    assert upload(gcs, [placeholder, wp]) == mavlink.MAV_MISSION_ACCEPTED
    gcs.mav.mission_request_int_send(1, 1, 0, 0)
    home = gcs.recv("MISSION_ITEM_INT", where=lambda m: m.seq == 0)
    assert (home.x, home.y, home.z) == (455000000, 72500000, 120.0)


def test_mission_item_reached_is_sent_once_per_item(make_fake, make_gcs):
    from test_sitl_mission_params import _local_mission, upload

    fake = make_fake(flavor="px4", time_scale=20.0)
    gcs = make_gcs(fake)
    gcs.hello()
    assert upload(gcs, _local_mission()) == mavlink.MAV_MISSION_ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_MISSION_START, 0, 3) == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    assert fake.wait_for(lambda s: s.mode == "HOLD" and not s.landed, 12.0)
    gcs.drain()
    reached = []
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        msg = gcs.recv("MISSION_ITEM_REACHED", timeout_s=0.2)
        if msg is not None:
            reached.append(msg.seq)
    assert reached == []  # nothing more after the end (it was 50 a second)
