"""Scripted faults (loss, latency, outages) and MAVLink 2 signing, on real sockets."""

from __future__ import annotations

import sys
import time

import numpy as np
import pytest
from sitl_support import mavlink

from sitl_fixtures import ConfigError
from sitl_fixtures.faults import Faults, LinkGate

KEY = bytes(range(32))


def _count(gcs, msg_type, duration_s):
    n = 0
    end = time.monotonic() + duration_s
    while time.monotonic() < end:
        if gcs.recv(msg_type, timeout_s=0.05) is not None:
            n += 1
    return n


def test_link_gate_drops_with_the_seeded_probability():
    def run(seed):
        faults = Faults(packet_loss=0.25)
        gate = LinkGate(faults, np.random.default_rng(seed))
        for i in range(4000):
            gate.admit(i, now_s=0.0, link_ok=True)
        return gate.due(now_s=0.0, link_ok=True)

    first, again, other = run(7), run(7), run(8)
    assert first == again  # same seed, same losses
    assert first != other
    assert abs(len(first) / 4000 - 0.75) < 0.03  # 3 sigma ~ 0.02


def test_link_gate_latency_keeps_order_and_outage_loses_in_flight():
    faults = Faults(latency_s=0.5)
    gate = LinkGate(faults, np.random.default_rng(0))
    for i in range(3):
        gate.admit(i, now_s=float(i) * 0.1, link_ok=True)
    assert gate.due(now_s=0.55, link_ok=True) == [0]
    assert gate.due(now_s=0.61, link_ok=True) == [1]
    assert gate.due(now_s=1.0, link_ok=False) == []  # the link went down with item 2 in flight
    assert gate.dropped == 1
    with pytest.raises(ConfigError, match="packet_loss"):
        Faults(packet_loss=1.5)
    with pytest.raises(ConfigError, match="latency_s"):
        faults.latency_s = -0.1
    with pytest.raises(ConfigError, match="reject_mode"):
        faults.reject_mode = "OFFBOARD"


def test_packet_loss_both_directions(make_fake, make_gcs):
    fake = make_fake(flavor="px4", seed=3)
    gcs = make_gcs(fake)
    gcs.hello()
    fake.faults.packet_loss = 0.3
    gcs.drain()
    sent = 200
    for _ in range(sent):
        gcs.mav.param_request_read_send(1, 1, b"NAV_ACC_RAD", -1)
        time.sleep(0.002)
    replies = _count(gcs, "PARAM_VALUE", 0.5)
    # Each request and each reply survive with 0.7: expect 0.49 * 200 = 98 (sd 7).
    assert 70 <= replies <= 126


def test_latency_delays_each_direction(make_fake, make_gcs):
    fake = make_fake(flavor="px4")
    gcs = make_gcs(fake)
    gcs.hello()
    fake.faults.latency_s = 0.2
    gcs.drain()
    start = time.monotonic()
    assert gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION) == \
        mavlink.MAV_RESULT_ACCEPTED
    rtt = time.monotonic() - start
    assert 0.4 <= rtt < 0.7


def test_drop_link_silences_then_recovers(make_fake, make_gcs):
    fake = make_fake(flavor="ardupilot")
    gcs = make_gcs(fake)
    gcs.hello()
    fake.drop_link(0.7)
    gcs.drain()
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout_s=0.5) is None
    assert not fake.state.armed
    hb = gcs.recv("HEARTBEAT", timeout_s=2.0)
    assert hb is not None  # back after the outage
    assert gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 242) == mavlink.MAV_RESULT_ACCEPTED


def test_link_up_flag(make_fake, make_gcs):
    fake = make_fake(flavor="px4")
    gcs = make_gcs(fake)
    gcs.hello()
    fake.faults.link_up = False
    time.sleep(0.05)
    gcs.drain()
    assert gcs.recv("HEARTBEAT", timeout_s=1.1) is None
    fake.faults.link_up = True
    assert gcs.recv("HEARTBEAT", timeout_s=1.2) is not None
    # A whole new Faults object takes effect too.
    fake.faults = Faults(reject_arm=True)
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == \
        mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    with pytest.raises(ConfigError, match="Faults instance"):
        fake.faults = {"packet_loss": 0.1}


def test_signed_link_accepts_signed_and_ignores_unsigned(make_fake, make_gcs):
    fake = make_fake(flavor="px4-signing", signing_key=KEY)
    signed = make_gcs(fake, signing_key=KEY)
    hb = signed.hello()  # our side rejects unsigned input, so this HEARTBEAT was signed
    assert hb.get_signed()
    assert signed.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    assert fake.state.armed
    assert signed.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mavlink.MAV_RESULT_ACCEPTED

    unsigned = make_gcs(fake)
    unsigned.heartbeat()
    unsigned.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    time.sleep(0.3)
    assert not fake.state.armed
    assert fake.state.rejected_signatures >= 2
    # The unsigned sender did not become the telemetry peer.
    signed.drain()
    assert signed.recv("HEARTBEAT", timeout_s=1.2) is not None


def test_wrong_key_is_rejected(make_fake, make_gcs):
    fake = make_fake(flavor="ardupilot", signing_key=KEY)
    wrong = make_gcs(fake, signing_key=bytes(32))
    wrong.heartbeat()
    wrong.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert wrong.recv("COMMAND_ACK", timeout_s=0.5) is None
    assert fake.state.rejected_signatures >= 2
    assert not fake.state.armed


def test_ardupilot_gcs_failsafe_returns_home_when_heartbeats_stop(make_fake, make_gcs):
    fake = make_fake(flavor="ardupilot", time_scale=20.0)
    gcs = make_gcs(fake)
    gcs.hello()
    for name, value in ((b"FS_GCS_ENABLE", 1.0), (b"FS_GCS_TIMEOUT", 2.0)):
        gcs.mav.param_set_send(1, 1, name, value, mavlink.MAV_PARAM_TYPE_REAL32)
        assert gcs.recv("PARAM_VALUE").param_value == value
    gcs.set_mode("ardupilot", "GUIDED")
    gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0)
    gcs.heartbeat()
    assert fake.wait_for(lambda s: -s.position_ned_m[2] > 4.5, 3.0)
    start = time.monotonic()
    assert fake.wait_for(lambda s: s.mode == "RTL", 3.0)  # no GCS heartbeat for 2 s (wall)
    assert time.monotonic() - start >= 1.5
    assert gcs.recv("STATUSTEXT", where=lambda m: "GCS connection lost" in m.text) is not None


def test_px4_data_link_failsafe_follows_nav_dll_act():
    # The vehicle logic directly: COM_DL_LOSS_T is at least 5 s, too slow for the wire here.
    from sitl_fixtures.dynamics import Limits
    from sitl_fixtures.geo import FlatEarth
    from sitl_fixtures.params import Params
    from sitl_fixtures.profiles import PX4_PROFILE
    from sitl_fixtures.vehicle import Vehicle

    params = Params("px4")
    vehicle = Vehicle(profile=PX4_PROFILE, origin=FlatEarth(45.0, 7.0, 0.0), limits=Limits(),
                      params=params, faults=Faults())
    assert vehicle.gcs_loss_timeout_s() is None  # NAV_DLL_ACT = 0: disabled (PX4 default)
    params.set(params.index_of("NAV_DLL_ACT"), 3)
    assert vehicle.gcs_loss_timeout_s() == 10.0
    vehicle.gcs_lost()
    assert vehicle.mode == "HOLD"  # on the ground nothing happens
    assert vehicle.takeoff(alt_param_m=4.0) == mavlink.MAV_RESULT_ACCEPTED
    assert vehicle.request_arm(arm=True, force=False) == mavlink.MAV_RESULT_ACCEPTED
    for _ in range(300):
        vehicle.advance(0.02)
    assert vehicle.mode == "HOLD" and not vehicle.landed
    vehicle.gcs_lost()
    assert vehicle.mode == "LAND"
    assert any("data link lost" in e.text for e in vehicle.outbox)


@pytest.mark.parametrize("telemetry", [True, False])
def test_a_simulator_stall_pauses_the_physics_and_the_boot_clock_and_keeps_the_heartbeat(
        make_fake, make_gcs, telemetry):
    fake = make_fake(flavor="px4", time_scale=2.0)
    gcs = make_gcs(fake)
    gcs.hello()
    assert gcs.recv("ATTITUDE", timeout_s=2.0) is not None
    sim_before = fake.state.time_s
    fake.stall(1.5, telemetry=telemetry)
    assert fake.stalled
    time.sleep(0.2)
    gcs.drain()
    stamps, heartbeats = [], 0
    end = time.monotonic() + 1.0  # inside the stall
    while time.monotonic() < end:
        msg = gcs.recv(["ATTITUDE", "HEARTBEAT"], timeout_s=0.05)
        if msg is None:
            continue
        if msg.get_type() == "HEARTBEAT":
            heartbeats += 1
        else:
            stamps.append(msg.time_boot_ms)
    assert heartbeats >= 1  # the heartbeat keeps its wall-clock rate
    # the simulated clock stood still (a step of the loop at most), and the stamps with it
    assert fake.state.time_s - sim_before < 0.1
    if telemetry:
        assert len(stamps) >= 5 and max(stamps) - min(stamps) <= 20
    else:
        assert stamps == []
    assert fake.wait_for(lambda s: s.time_s > sim_before + 0.5, timeout_s=3.0)  # and then it goes on
    assert not fake.stalled
    with pytest.raises(ConfigError, match="duration_s"):
        fake.stall(0.0)


def test_a_loop_that_ran_late_catches_up_a_tenth_of_a_second_at_most_as_ardupilots_sitl_does(make_fake):
    """The fake's loop held off for ~0.4 s (this thread keeps the interpreter lock, as a busy test
    process does): like ArduPilot's SITL (its sleep debt goes no lower than -0.1 s of wall time) it
    owes at most 0.1 s of wall time at its speed-up and loses the rest, instead of stepping the
    whole delay at once on stale setpoints."""
    scale = 4.0
    fake = make_fake(flavor="ardupilot", time_scale=scale)
    assert fake.wait_for(lambda s: s.time_s > 0.5, timeout_s=3.0)
    before, held = fake.state.time_s, 0.4
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1.0)
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < held:  # pure Python: the fake's thread cannot run meanwhile
            pass
    finally:
        sys.setswitchinterval(interval)
    after_s = 0.3
    time.sleep(after_s)
    advanced = fake.state.time_s - before
    on_time = (held + after_s) * scale  # 2.8 s: what catching all of it up would give
    assert advanced <= (0.1 + after_s + 0.1) * scale, (advanced, on_time)
    assert advanced >= 0.5 * after_s * scale, advanced  # and it runs on
