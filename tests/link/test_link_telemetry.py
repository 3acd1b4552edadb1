"""VehicleLink against the fake: telemetry fields, subscriptions, MAVLink 2 signing, serial transport."""

from __future__ import annotations

import math
import os
import threading

import pytest

from gcs.link import (
    ConnectionLost,
    SerialTransport,
    VehicleState,
    commands,
    open_transport,
    readiness,
)

KEY = bytes(range(100, 132))


def test_state_is_filled_from_every_telemetry_message(make_fake, make_link):
    fake = make_fake("ardupilot", home_lat_deg=45.5, home_lon_deg=7.25, home_alt_m=300.0)
    link = make_link(fake)
    seen: list[VehicleState] = []
    unsubscribe = link.telemetry.subscribe(seen.append)
    # ArduCopter (and so the fake) streams only what a GCS asks for.
    link.wait_heartbeat(timeout_s=5.0)
    readiness.request_streams(link, readiness.streams_for(link.flavor, rate_hz=10.0, need_global=True),
                              flavor=link.flavor)
    state = link.telemetry.wait_for(
        lambda s: s.home_lat_deg is not None and s.battery_voltage_v is not None and s.yaw_rad is not None
        and s.position_ned_m is not None and s.lat_deg is not None,
        timeout_s=10.0,
    )
    unsubscribe()
    assert state is not None, link.state
    assert state.flavor == "ardupilot" and state.mode == "STABILIZE" and not state.armed
    assert (state.system_id, state.component_id) == (1, 1)
    assert state.home_lat_deg == pytest.approx(45.5) and state.home_lon_deg == pytest.approx(7.25)
    assert state.home_alt_amsl_m == pytest.approx(300.0, abs=0.01)
    assert state.lat_deg == pytest.approx(45.5, abs=1e-6) and state.alt_rel_m == pytest.approx(0.0, abs=0.05)
    assert state.position_ned_m.shape == (3,) and not state.position_ned_m.flags.writeable
    assert state.heartbeat_age_s() < 1.5
    assert seen and all(isinstance(s, VehicleState) for s in seen)
    n_seen = len(seen)
    link.telemetry.wait_for(lambda s: False, timeout_s=0.3)
    assert len(seen) == n_seen  # unsubscribed: no more callbacks


def test_link_events_and_heartbeat_loss_flag(make_fake, make_link):
    fake = make_fake("px4")
    link = make_link(fake, heartbeat_timeout_s=1.2)
    events: list[tuple[str, str]] = []
    link.on_event(lambda kind, detail: events.append((kind, detail)))
    link.wait_heartbeat(timeout_s=5.0)
    fake.drop_link(2.5)
    lost = threading.Event()
    link.on_event(lambda kind, _: lost.set() if kind == "heartbeat_lost" else None)
    assert lost.wait(3.0) and link.heartbeat_lost
    assert link.telemetry.wait_for(lambda s: s.heartbeat_age_s() < 0.5, timeout_s=4.0) is not None
    assert link.telemetry.wait_for(lambda s: not link.heartbeat_lost, timeout_s=1.0) is not None
    assert [k for k, _ in events if k.startswith("heartbeat")] == ["heartbeat_lost", "heartbeat_regained"]


def test_signed_link_works_and_a_wrong_key_hears_nothing(make_fake, make_link):
    fake = make_fake("px4-signing", signing_key=KEY)
    good = make_link(fake, signing_key=KEY)
    good.wait_heartbeat(timeout_s=5.0)
    commands.set_message_interval(good, 32, rate_hz=10.0)  # a signed command, accepted
    assert fake.state.rejected_signatures == 0
    good.close()

    fake2 = make_fake("px4-signing", signing_key=KEY)
    wrong = make_link(fake2, signing_key=bytes(32))
    with pytest.raises(ConnectionLost, match="no PX4/ArduPilot heartbeat"):
        wrong.wait_heartbeat(timeout_s=1.5)
    assert fake2.state.rejected_signatures > 0  # our packets, signed with the wrong key, refused


def test_serial_transport_on_a_pseudo_terminal():
    pytest.importorskip("serial")  # pyserial comes with MAVProxy in the dev extra
    master, slave = os.openpty()
    try:
        transport = open_transport(f"{os.ttyname(slave)},115200")
        assert isinstance(transport, SerialTransport)
        transport.send_bytes(b"\xfd\x01")
        assert os.read(master, 16) == b"\xfd\x01"
        os.write(master, b"\xfe\x02")
        got = b""
        for _ in range(10):
            got += transport.recv_bytes(0.2)
            if len(got) >= 2:
                break
        assert got == b"\xfe\x02"
        assert transport.recv_bytes(0.01) == b""
        transport.close()
    finally:
        os.close(master)
        os.close(slave)


def test_serial_transport_missing_device_is_connection_lost():
    pytest.importorskip("serial")
    with pytest.raises(ConnectionLost, match="open failed"):
        open_transport("/dev/ttyDOES_NOT_EXIST,57600")


def test_heartbeat_age_is_infinite_before_the_first():
    assert math.isinf(VehicleState().heartbeat_age_s())


def _decoded(build):
    from gcs.link.codec import make_codec

    class Capture:
        description = "capture"
        packets: list[bytes] = []

        def send_bytes(self, data):
            self.packets.append(data)

        def recv_bytes(self, timeout_s):
            return b""

        def close(self):
            pass

    cap = Capture()
    cap.packets = []
    sysid, compid, make = build
    mav = make_codec(cap, system_id=sysid, component_id=compid)
    mav.send(make(mav))
    (msg,) = make_codec(Capture(), system_id=255, component_id=190).parse_buffer(cap.packets[0])
    return msg


def test_telemetry_locks_onto_the_first_autopilot_and_ignores_gcs_heartbeats():
    from gcs.link import Telemetry

    tel = Telemetry()
    px4_offboard = 6 << 16
    first = _decoded((1, 1, lambda m: m.heartbeat_encode(2, 12, 0, px4_offboard, 4)))
    other = _decoded((2, 1, lambda m: m.heartbeat_encode(2, 3, 128, 4, 4)))
    gcs = _decoded((255, 230, lambda m: m.heartbeat_encode(6, 8, 0, 0, 4)))
    pos_other = _decoded((2, 1, lambda m: m.local_position_ned_encode(0, 9, 9, 9, 0, 0, 0)))
    for msg in (gcs, first, other, pos_other):
        tel.handle(msg)
    st = tel.state
    assert (st.system_id, st.flavor, st.mode, st.armed) == (1, "px4", "OFFBOARD", False)
    assert st.heartbeat_count == 1 and st.position_ned_m is None


def test_a_flight_runs_once(make_link, trajectory):
    import socket

    from gcs.flight import Flight, FlightOptions

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        link = make_link(f"udpout:127.0.0.1:{sock.getsockname()[1]}")
        flight = Flight(link, trajectory, FlightOptions(altitude_m=10.0, connect_timeout_s=0.2))
        assert flight.run().outcome == "link_failed"
        with pytest.raises(RuntimeError, match="already run"):
            flight.run()
