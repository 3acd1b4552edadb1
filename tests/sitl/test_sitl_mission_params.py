"""Mission protocol (upload, download, errors, retries, AUTO flight) and parameters."""

from __future__ import annotations

import struct
import time

import numpy as np
from sitl_support import mavlink

MISSION_ITEMS = 0


def _item(seq, command, x, y, z, *, frame=mavlink.MAV_FRAME_LOCAL_NED, p1=0.0, p2=0.0):
    return (seq, frame, command, 0, 1, p1, p2, 0.0, 0.0, x, y, z)


def _local_mission(alt=5.0):
    """Takeoff, then three local-NED waypoints (x, y in metres * 1e4)."""
    return [
        _item(0, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, -alt),
        _item(1, mavlink.MAV_CMD_NAV_WAYPOINT, 20 * 10_000, 0, -alt, p2=1.0),
        _item(2, mavlink.MAV_CMD_NAV_WAYPOINT, 20 * 10_000, 15 * 10_000, -alt, p2=1.0),
        _item(3, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 0, -alt, p2=1.0),
    ]


def upload(gcs, items, *, skip_first_request=False, timeout_s=3.0):
    """Upload `items` answering MISSION_REQUEST_INT; returns the final MISSION_ACK type."""
    gcs.mav.mission_count_send(1, 1, len(items), MISSION_ITEMS)
    skipped = not skip_first_request
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = gcs.recv(["MISSION_REQUEST_INT", "MISSION_ACK"], timeout_s=1.0)
        if msg is None:
            continue
        if msg.get_type() == "MISSION_ACK":
            return msg.type
        if not skipped:
            skipped = True
            continue
        gcs.mav.mission_item_int_send(1, 1, *items[msg.seq], MISSION_ITEMS)
    return None


def download(gcs):
    gcs.mav.mission_request_list_send(1, 1, MISSION_ITEMS)
    count = gcs.recv("MISSION_COUNT").count
    items = []
    for seq in range(count):
        gcs.mav.mission_request_int_send(1, 1, seq, MISSION_ITEMS)
        items.append(gcs.recv("MISSION_ITEM_INT", where=lambda m, s=seq: m.seq == s))
    gcs.mav.mission_ack_send(1, 1, mavlink.MAV_MISSION_ACCEPTED, MISSION_ITEMS)
    return items


def test_upload_download_round_trip(make_fake, make_gcs):
    fake = make_fake(flavor="px4")
    gcs = make_gcs(fake)
    gcs.hello()
    items = _local_mission()
    assert upload(gcs, items) == mavlink.MAV_MISSION_ACCEPTED
    assert len(fake.state.mission_items) == 4
    got = download(gcs)
    for sent, received in zip(items, got, strict=True):
        seq, frame, command, _, _, p1, p2, _, _, x, y, z = sent
        assert (received.seq, received.frame, received.command) == (seq, frame, command)
        assert (received.x, received.y, received.z, received.param2) == (x, y, z, p2)


def test_upload_retries_a_lost_request(make_fake, make_gcs):
    fake = make_fake(flavor="px4")
    gcs = make_gcs(fake)
    gcs.hello()
    start = time.monotonic()
    assert upload(gcs, _local_mission(), skip_first_request=True) == mavlink.MAV_MISSION_ACCEPTED
    assert time.monotonic() - start >= 0.35  # waited one 0.4 s retry period
    assert len(fake.state.mission_items) == 4


def test_upload_gives_up_after_retries_and_keeps_the_old_mission(make_fake, make_gcs):
    fake = make_fake(flavor="px4")
    gcs = make_gcs(fake)
    gcs.hello()
    assert upload(gcs, _local_mission()) == mavlink.MAV_MISSION_ACCEPTED
    gcs.mav.mission_count_send(1, 1, 3, MISSION_ITEMS)
    requests = 0
    deadline = time.monotonic() + 4.0
    ack = None
    while time.monotonic() < deadline and ack is None:
        msg = gcs.recv(["MISSION_REQUEST_INT", "MISSION_ACK"], timeout_s=0.5)
        if msg is not None and msg.get_type() == "MISSION_ACK":
            ack = msg
        elif msg is not None:
            requests += 1
    assert ack is not None and ack.type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert requests == 6  # the first request and five retries
    assert len(fake.state.mission_items) == 4


def test_upload_errors(make_fake, make_gcs):
    fake = make_fake(flavor="px4")
    gcs = make_gcs(fake)
    gcs.hello()
    gcs.mav.mission_count_send(1, 1, 60_000, MISSION_ITEMS)
    assert gcs.recv("MISSION_ACK").type == mavlink.MAV_MISSION_NO_SPACE
    # An item out of sequence aborts the transfer.
    gcs.mav.mission_count_send(1, 1, 3, MISSION_ITEMS)
    assert gcs.recv("MISSION_REQUEST_INT").seq == 0
    gcs.mav.mission_item_int_send(1, 1, *_local_mission()[2], MISSION_ITEMS)
    assert gcs.recv("MISSION_ACK").type == mavlink.MAV_MISSION_INVALID_SEQUENCE
    # An unsupported command or frame is refused and nothing is stored.
    bad = [_item(0, mavlink.MAV_CMD_DO_SET_SERVO, 0, 0, 0)]
    assert upload(gcs, bad) == mavlink.MAV_MISSION_UNSUPPORTED
    bad_frame = [_item(0, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, frame=mavlink.MAV_FRAME_BODY_FRD)]
    assert upload(gcs, bad_frame) == mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    gcs.mav.mission_count_send(1, 1, 1, mavlink.MAV_MISSION_TYPE_FENCE)
    assert gcs.recv("MISSION_ACK").type == mavlink.MAV_MISSION_UNSUPPORTED
    assert fake.state.mission_items == []
    gcs.mav.mission_request_int_send(1, 1, 5, MISSION_ITEMS)
    assert gcs.recv("MISSION_ACK").type == mavlink.MAV_MISSION_INVALID_SEQUENCE


def test_lost_final_ack_is_resent_and_clear_all(make_fake, make_gcs):
    fake = make_fake(flavor="ardupilot")
    gcs = make_gcs(fake)
    gcs.hello()
    items = _local_mission()
    assert upload(gcs, items) == mavlink.MAV_MISSION_ACCEPTED
    gcs.mav.mission_item_int_send(1, 1, *items[-1], MISSION_ITEMS)  # as if our ACK was lost
    assert gcs.recv("MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED
    gcs.mav.mission_clear_all_send(1, 1, MISSION_ITEMS)
    assert gcs.recv("MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED
    assert fake.state.mission_items == []


def test_px4_flies_the_mission_in_auto(make_fake, make_gcs):
    fake = make_fake(flavor="px4", time_scale=20.0)
    gcs = make_gcs(fake)
    gcs.hello()
    assert upload(gcs, _local_mission()) == mavlink.MAV_MISSION_ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_MISSION_START, 0, 3) == mavlink.MAV_RESULT_ACCEPTED
    assert fake.state.mode == "AUTO"
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    reached = []
    deadline = time.monotonic() + 12.0
    while time.monotonic() < deadline and len(reached) < 4:
        msg = gcs.recv("MISSION_ITEM_REACHED", timeout_s=1.0)
        if msg is not None:
            reached.append(msg.seq)
            if msg.seq == 1:
                np.testing.assert_allclose(fake.state.position_ned_m[:2], [20, 0], atol=1.6)
    assert reached == [0, 1, 2, 3]
    assert fake.wait_for(lambda s: s.mode == "HOLD", 1.0)  # PX4 loiters at the end


def test_px4_refuses_auto_without_a_mission(make_fake, make_gcs):
    fake = make_fake(flavor="px4")
    gcs = make_gcs(fake)
    gcs.hello()
    assert gcs.set_mode("px4", "AUTO") == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert fake.state.mode == "HOLD"


def test_ardupilot_mission_starts_after_home_slot_and_needs_takeoff(make_fake, make_gcs):
    fake = make_fake(flavor="ardupilot", time_scale=20.0)
    gcs = make_gcs(fake)
    gcs.hello()
    home = _item(0, mavlink.MAV_CMD_NAV_WAYPOINT, 450000000, 70000000, 0,
                 frame=mavlink.MAV_FRAME_GLOBAL_INT)
    # A global waypoint 15 m north of home, 6 m up.
    north = 450000000 + round(15.0 / 6367381.8 * 180 / np.pi * 1e7)
    wp = _item(1, mavlink.MAV_CMD_NAV_WAYPOINT, north, 70000000, 6.0,
               frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
    assert upload(gcs, [home, wp]) == mavlink.MAV_MISSION_ACCEPTED
    assert gcs.set_mode("ardupilot", "LOITER") == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.set_mode("ardupilot", "AUTO") == mavlink.MAV_RESULT_FAILED
    assert gcs.recv("STATUSTEXT", where=lambda m: "Missing Takeoff" in m.text) is not None
    takeoff = _item(1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 6.0,
                    frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
    wp2 = (2, *wp[1:])
    assert upload(gcs, [home, takeoff, wp2]) == mavlink.MAV_MISSION_ACCEPTED
    assert gcs.set_mode("ardupilot", "AUTO") == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.recv("MISSION_ITEM_REACHED", timeout_s=4.0).seq == 1
    assert gcs.recv("MISSION_ITEM_REACHED", timeout_s=6.0).seq == 2
    np.testing.assert_allclose(fake.state.position_ned_m, [15, 0, -6], atol=2.1)
    assert fake.state.mode == "AUTO"  # ArduCopter stays in AUTO at mission end


def _params(gcs, timeout_s=2.0):
    got = {}
    deadline = time.monotonic() + timeout_s
    total = None
    while time.monotonic() < deadline and (total is None or len(got) < total):
        msg = gcs.recv("PARAM_VALUE", timeout_s=0.5)
        if msg is not None:
            got[msg.param_id] = msg
            total = msg.param_count
    return got, total


def test_param_list_read_and_set(make_fake, make_gcs):
    fake = make_fake(flavor="ardupilot")
    gcs = make_gcs(fake)
    gcs.hello()
    gcs.mav.param_request_list_send(1, 1)
    got, total = _params(gcs)
    assert len(got) == total >= 8
    assert sorted(m.param_index for m in got.values()) == list(range(total))
    assert got["WPNAV_SPEED"].param_value == 1000.0
    assert got["DISARM_DELAY"].param_type == mavlink.MAV_PARAM_TYPE_INT8
    assert got["DISARM_DELAY"].param_value == 10.0  # ArduPilot: C cast
    gcs.mav.param_request_read_send(1, 1, b"RTL_ALT", -1)
    assert gcs.recv("PARAM_VALUE").param_value == 1500.0
    gcs.mav.param_request_read_send(1, 1, b"", got["LAND_SPEED"].param_index)
    assert gcs.recv("PARAM_VALUE").param_id == "LAND_SPEED"
    gcs.mav.param_set_send(1, 1, b"WPNAV_SPEED", 500.0, mavlink.MAV_PARAM_TYPE_REAL32)
    assert gcs.recv("PARAM_VALUE").param_value == 500.0
    # No range check, as on ArduCopter (measured: WPNAV_SPEED 50000 accepted) ...
    gcs.mav.param_set_send(1, 1, b"WPNAV_SPEED", 5e4, mavlink.MAV_PARAM_TYPE_REAL32)
    assert gcs.recv("PARAM_VALUE").param_value == 5e4
    # ... but integers saturate to their type (measured: INT8 DISARM_DELAY 500 reads 127),
    gcs.mav.param_set_send(1, 1, b"DISARM_DELAY", 500.0, mavlink.MAV_PARAM_TYPE_INT8)
    assert gcs.recv("PARAM_VALUE").param_value == 127.0
    # and NaN or an unknown name gets no answer at all.
    gcs.mav.param_set_send(1, 1, b"WPNAV_SPEED", float("nan"), mavlink.MAV_PARAM_TYPE_REAL32)
    gcs.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    assert gcs.recv("PARAM_VALUE", timeout_s=0.5) is None
    assert fake.params.get("WPNAV_SPEED") == 5e4
    gcs.mav.param_request_read_send(1, 1, b"NO_SUCH_PARAM", -1)
    assert gcs.recv("STATUSTEXT", where=lambda m: "NO_SUCH_PARAM" in m.text) is not None


def test_px4_integer_params_are_byte_wise(make_fake, make_gcs):
    fake = make_fake(flavor="px4")
    gcs = make_gcs(fake)
    gcs.hello()
    gcs.mav.param_request_read_send(1, 1, b"SYS_AUTOSTART", -1)
    msg = gcs.recv("PARAM_VALUE")
    assert msg.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", msg.param_value))[0] == 10040
    wire = struct.unpack("<f", struct.pack("<i", 4002))[0]
    gcs.mav.param_set_send(1, 1, b"SYS_AUTOSTART", wire, mavlink.MAV_PARAM_TYPE_INT32)
    reply = gcs.recv("PARAM_VALUE")
    assert struct.unpack("<i", struct.pack("<f", reply.param_value))[0] == 4002


def test_px4_offboard_timeout_follows_com_of_loss_t(make_fake, make_gcs):
    fake = make_fake(flavor="px4", time_scale=5.0)
    gcs = make_gcs(fake)
    gcs.hello()
    gcs.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 3.0, mavlink.MAV_PARAM_TYPE_REAL32)
    assert abs(gcs.recv("PARAM_VALUE").param_value - 3.0) < 1e-6
    hold = struct.unpack("<f", struct.pack("<i", 5))[0]  # COM_OBL_RC_ACT 5: Hold
    gcs.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", hold, mavlink.MAV_PARAM_TYPE_INT32)
    assert gcs.recv("PARAM_VALUE", where=lambda m: m.param_id == "COM_OBL_RC_ACT") is not None
    assert gcs.enter_offboard((0.0, 0.0, -3.0)) == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    assert fake.wait_for(lambda s: s.mode == "HOLD", 2.0)
    state = fake.state
    assert 3.0 < state.mode_since_s - state.last_setpoint_time_s <= 3.0 + 0.02 + 1e-9
