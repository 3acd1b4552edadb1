"""HEARTBEAT encodings, arming and mode changes of the fake autopilot, on real UDP/TCP sockets."""

from __future__ import annotations

import time

import pytest
from sitl_support import mavlink

from sitl_fixtures import ConfigError, FakeAutopilot, NotRunningError, modes

PX4_OFFBOARD = 6 << 16
PX4_HOLD = (4 << 16) | (3 << 24)


def test_no_heartbeat_before_a_peer_is_heard(make_fake, make_gcs):
    fake = make_fake(flavor="px4")
    gcs = make_gcs(fake)
    assert gcs.recv("HEARTBEAT", timeout_s=1.1) is None
    assert gcs.hello() is not None


@pytest.mark.parametrize(
    ("flavor", "autopilot", "custom_mode"),
    [("px4", mavlink.MAV_AUTOPILOT_PX4, PX4_HOLD),
     ("ardupilot", mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0)],
)
def test_heartbeat_identifies_flavour_and_mode(make_fake, make_gcs, flavor, autopilot, custom_mode):
    fake = make_fake(flavor=flavor)
    hb = make_gcs(fake).hello()
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR
    assert hb.autopilot == autopilot
    assert hb.custom_mode == custom_mode
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mavlink.MAV_STATE_STANDBY
    assert hb.get_srcSystem() == 1


def test_heartbeat_rate_is_one_hz_of_wall_time(make_fake, make_gcs):
    fake = make_fake(flavor="px4", time_scale=10.0)
    gcs = make_gcs(fake)
    gcs.hello()
    start = time.monotonic()
    count = 0
    while time.monotonic() - start < 2.05:
        if gcs.recv("HEARTBEAT", timeout_s=0.1) is not None:
            count += 1
    assert 2 <= count <= 3  # 1 Hz wall even at time_scale 10


def test_px4_custom_mode_encoding_round_trips():
    for name, (main, sub) in modes.PX4_MODES.items():
        encoded = modes.encode_custom_mode("px4", name)
        assert encoded == (main << 16) | (sub << 24)
        assert modes.decode_custom_mode("px4", encoded) == name
    assert modes.encode_custom_mode("px4", "OFFBOARD") == PX4_OFFBOARD
    assert modes.encode_custom_mode("ardupilot", "GUIDED") == 4
    assert modes.decode_custom_mode("ardupilot", 17) == "BRAKE"
    assert modes.decode_custom_mode("ardupilot", 99) is None
    assert modes.decode_custom_mode("px4", 4 << 16) is None  # AUTO needs a sub mode


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_arm_shows_in_heartbeat_and_disarm_on_ground(make_fake, make_gcs, flavor):
    fake = make_fake(flavor=flavor)
    gcs = make_gcs(fake)
    gcs.hello()
    if flavor == "ardupilot":
        assert gcs.set_mode(flavor, "GUIDED") == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    hb = gcs.recv("HEARTBEAT", where=lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb is not None
    assert fake.state.armed
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mavlink.MAV_RESULT_ACCEPTED
    assert not fake.state.armed


@pytest.mark.parametrize(("flavor", "refusal"), [("px4", mavlink.MAV_RESULT_TEMPORARILY_REJECTED),
                                                 ("ardupilot", mavlink.MAV_RESULT_FAILED)])
def test_reject_arm_fault_refuses_with_statustext(make_fake, make_gcs, flavor, refusal):
    fake = make_fake(flavor=flavor)
    fake.faults.reject_arm = "battery low"
    gcs = make_gcs(fake)
    gcs.hello()
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == refusal
    text = gcs.recv("STATUSTEXT", where=lambda m: "battery low" in m.text)
    assert text is not None and text.severity == mavlink.MAV_SEVERITY_CRITICAL
    assert not fake.state.armed
    fake.faults.reject_arm = False
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED


def test_ardupilot_refuses_to_arm_in_auto_and_rtl(make_fake, make_gcs):
    fake = make_fake(flavor="ardupilot")
    gcs = make_gcs(fake)
    gcs.hello()
    assert gcs.set_mode("ardupilot", "RTL") == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_FAILED
    assert gcs.recv("STATUSTEXT", where=lambda m: "not armable" in m.text) is not None
    # Forced arming bypasses the mode check, as ArduPilot's 2989 magic would.
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196) == mavlink.MAV_RESULT_ACCEPTED


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_mode_change_accepted_and_reported(make_fake, make_gcs, flavor):
    fake = make_fake(flavor=flavor)
    gcs = make_gcs(fake)
    gcs.hello()
    target = "POSCTL" if flavor == "px4" else "LOITER"
    assert gcs.set_mode(flavor, target) == mavlink.MAV_RESULT_ACCEPTED
    encoded = modes.encode_custom_mode(flavor, target)
    assert gcs.recv("STATUSTEXT", where=lambda m: target in m.text) is not None
    assert gcs.recv("HEARTBEAT", where=lambda m: m.custom_mode == encoded) is not None
    assert fake.state.mode == target


@pytest.mark.parametrize(("flavor", "refusal"), [("px4", mavlink.MAV_RESULT_TEMPORARILY_REJECTED),
                                                 ("ardupilot", mavlink.MAV_RESULT_FAILED)])
def test_reject_mode_fault_and_unknown_mode(make_fake, make_gcs, flavor, refusal):
    fake = make_fake(flavor=flavor)
    fake.faults.reject_mode = {"LAND"}
    gcs = make_gcs(fake)
    gcs.hello()
    before = fake.state.mode
    assert gcs.set_mode(flavor, "LAND") == refusal
    assert gcs.command(mavlink.MAV_CMD_NAV_LAND) == refusal
    assert fake.state.mode == before
    unknown = mavlink.MAV_RESULT_UNSUPPORTED if flavor == "px4" else mavlink.MAV_RESULT_FAILED
    assert gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 99, 0) == unknown
    # No CUSTOM_MODE_ENABLED flag: neither firmware maps base modes for copters.
    assert gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 0, 4, 0) == mavlink.MAV_RESULT_UNSUPPORTED


@pytest.mark.parametrize(("flavor", "ack_command"), [("px4", mavlink.MAV_CMD_DO_SET_MODE),
                                                     ("ardupilot", mavlink.MAVLINK_MSG_ID_SET_MODE)])
def test_set_mode_message_is_acked_like_the_firmware(make_fake, make_gcs, flavor, ack_command):
    fake = make_fake(flavor=flavor)
    gcs = make_gcs(fake)
    gcs.hello()
    name = "RTL"
    gcs.mav.set_mode_send(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                          modes.encode_custom_mode(flavor, name))
    ack = gcs.recv("COMMAND_ACK", where=lambda m: m.command == ack_command)
    assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert ack.target_system == 255
    assert fake.state.mode == name


def test_unknown_command_is_unsupported_and_other_targets_are_ignored(make_fake, make_gcs):
    fake = make_fake(flavor="px4")
    gcs = make_gcs(fake)
    gcs.hello()
    assert gcs.command(mavlink.MAV_CMD_DO_SET_SERVO, 5, 1500) == mavlink.MAV_RESULT_UNSUPPORTED
    gcs.mav.command_long_send(7, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert gcs.recv("COMMAND_ACK", timeout_s=0.5) is None
    assert not fake.state.armed


def test_disarm_in_flight_needs_force(make_fake, make_gcs):
    fake = make_fake(flavor="px4", time_scale=10.0)
    gcs = make_gcs(fake)
    gcs.hello()
    assert gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), float("nan"),
                       float("nan"), 5.0) == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    assert fake.wait_for(lambda s: s.mode == "HOLD" and -s.position_ned_m[2] > 4.5, 5.0)
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == \
        mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == mavlink.MAV_RESULT_ACCEPTED
    assert fake.wait_for(lambda s: s.landed, 5.0)  # it falls


def test_tcp_serves_one_client_then_the_next(make_fake, make_gcs):
    fake = make_fake(flavor="ardupilot", listen="tcpin:127.0.0.1:0")
    first = make_gcs(fake, tcp=True)
    assert first.hello().autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    first.close()
    second = make_gcs(fake, tcp=True)
    assert second.hello() is not None
    assert second.command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                          mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == mavlink.MAV_RESULT_ACCEPTED
    version = second.recv("AUTOPILOT_VERSION")
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert fake.state.gcs_connections == 2


def test_request_message_and_message_interval(make_fake, make_gcs):
    fake = make_fake(flavor="px4")
    gcs = make_gcs(fake)
    gcs.hello()
    assert gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                       mavlink.MAVLINK_MSG_ID_HOME_POSITION) == mavlink.MAV_RESULT_ACCEPTED
    home = gcs.recv("HOME_POSITION")
    assert (home.latitude, home.longitude) == (450000000, 70000000)
    assert gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 9999) == mavlink.MAV_RESULT_UNSUPPORTED
    assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                       mavlink.MAVLINK_MSG_ID_ATTITUDE, -1) == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                       mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50_000) == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                       mavlink.MAVLINK_MSG_ID_HEARTBEAT, 100_000) == mavlink.MAV_RESULT_DENIED
    gcs.drain()
    start = time.monotonic()
    counts = {"ATTITUDE": 0, "LOCAL_POSITION_NED": 0}
    while time.monotonic() - start < 1.0:
        msg = gcs.recv(["ATTITUDE", "LOCAL_POSITION_NED"], timeout_s=0.1)
        if msg is not None:
            counts[msg.get_type()] += 1
    assert counts["ATTITUDE"] == 0
    assert 14 <= counts["LOCAL_POSITION_NED"] <= 24  # 20 Hz
    assert gcs.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL,
                       mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED) == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.recv("MESSAGE_INTERVAL").interval_us == 50_000


def test_bad_construction_is_a_clear_error():
    with pytest.raises(ConfigError, match="flavor"):
        FakeAutopilot(flavor="inav")
    with pytest.raises(ConfigError, match="loopback"):
        FakeAutopilot(listen="udpin:0.0.0.0:14550")
    with pytest.raises(ConfigError, match="udpin"):
        FakeAutopilot(listen="serial:/dev/ttyUSB0")
    with pytest.raises(ConfigError, match="time_scale"):
        FakeAutopilot(time_scale=0)
    with pytest.raises(ConfigError, match="seed"):
        FakeAutopilot(seed=-1)
    with pytest.raises(ConfigError, match="32 bytes"):
        FakeAutopilot(signing_key=b"short")
    with pytest.raises(NotRunningError):
        _ = FakeAutopilot().address


def test_stop_is_idempotent_and_context_manager_closes():
    with FakeAutopilot(listen="udpin:127.0.0.1:0") as fake:
        host, port = fake.address
        assert host == "127.0.0.1" and port > 0
    fake.stop()
    with pytest.raises(NotRunningError):
        _ = fake.address
