"""Connection strings, UDP/TCP transports on 127.0.0.1, the .tlog format and MAVLink 2 signing."""

from __future__ import annotations

import socket
import threading

import pytest
from link_support import CaptureTransport
from pymavlink import mavutil

from gcs.link import (
    ConnectionLost,
    Endpoint,
    TcpTransport,
    UdpInTransport,
    UdpOutTransport,
    parse_connection_string,
    read_tlog,
)
from gcs.link.codec import TlogWriter, make_codec


@pytest.mark.parametrize(
    ("url", "expected"),
    [
        ("udpin:127.0.0.1:14550", Endpoint(kind="udpin", host="127.0.0.1", port=14550)),
        ("udp:127.0.0.1:0", Endpoint(kind="udpin", host="127.0.0.1", port=0)),
        ("udpout:127.0.0.1:14555", Endpoint(kind="udpout", host="127.0.0.1", port=14555)),
        ("tcp:127.0.0.1:5760", Endpoint(kind="tcp", host="127.0.0.1", port=5760)),
        ("/dev/ttyACM0,115200", Endpoint(kind="serial", device="/dev/ttyACM0", baud=115200)),
        ("/dev/ttyUSB0", Endpoint(kind="serial", device="/dev/ttyUSB0", baud=57600)),
        ("serial:/dev/ttyS1:921600", Endpoint(kind="serial", device="/dev/ttyS1", baud=921600)),
    ],
)
def test_parse_connection_string(url, expected):
    assert parse_connection_string(url) == expected


@pytest.mark.parametrize(
    ("url", "fragment"),
    [
        ("", "non-empty"),
        ("ftp:127.0.0.1:21", "unknown scheme 'ftp'"),
        ("udpout:127.0.0.1", "expected udpout:HOST:PORT"),
        ("udpout:127.0.0.1:abc", "port must be an integer, got 'abc'"),
        ("tcp:127.0.0.1:70000", "port must be in 1..65535, got 70000"),
        ("tcp:127.0.0.1:0", "port must be in 1..65535, got 0"),
        ("/dev/ttyACM0,fast", "baud must be an integer, got 'fast'"),
        ("localhost", "expected udpin:HOST:PORT"),
    ],
)
def test_parse_connection_string_rejects_with_reason(url, fragment):
    with pytest.raises(ValueError, match=fragment):
        parse_connection_string(url)


def test_udpout_to_udpin_round_trip_answers_last_sender():
    server = UdpInTransport("127.0.0.1", 0)
    client = UdpOutTransport("127.0.0.1", server.local_address[1])
    try:
        server.send_bytes(b"dropped: no peer yet")  # must not raise
        client.send_bytes(b"hello")
        assert server.recv_bytes(1.0) == b"hello"
        server.send_bytes(b"world")
        assert client.recv_bytes(1.0) == b"world"
        assert client.recv_bytes(0.01) == b""
    finally:
        server.close()
        client.close()


def test_tcp_transport_reports_peer_close_as_connection_lost():
    listener = socket.create_server(("127.0.0.1", 0))
    port = listener.getsockname()[1]
    accepted: list[socket.socket] = []
    thread = threading.Thread(target=lambda: accepted.append(listener.accept()[0]))
    thread.start()
    client = TcpTransport("127.0.0.1", port)
    thread.join(2.0)
    peer = accepted[0]
    try:
        client.send_bytes(b"abc")
        assert peer.recv(16) == b"abc"
        peer.sendall(b"xyz")
        assert client.recv_bytes(1.0) == b"xyz"
        peer.close()
        with pytest.raises(ConnectionLost, match="closed by the peer"):
            client.recv_bytes(1.0)
    finally:
        client.close()
        listener.close()


def test_tcp_connect_refused_is_connection_lost():
    listener = socket.create_server(("127.0.0.1", 0))
    port = listener.getsockname()[1]
    listener.close()
    with pytest.raises(ConnectionLost, match="connect failed"):
        TcpTransport("127.0.0.1", port, connect_timeout_s=0.5)


def test_tlog_is_replayable_by_pymavlink(tmp_path):
    path = tmp_path / "flight.tlog"
    tlog = TlogWriter(path)
    cap = CaptureTransport()
    mav = make_codec(cap, system_id=255, component_id=190, tlog=tlog)
    mav.send(mav.heartbeat_encode(6, 8, 0, 0, 4))
    mav.send(mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    tlog.close()
    ours = [(t, m.get_type()) for t, m in read_tlog(path)]
    assert [kind for _, kind in ours] == ["HEARTBEAT", "COMMAND_LONG"]
    assert all(t > 1_600_000_000 * 10**6 for t, _ in ours)  # microseconds since the epoch
    # pymavlink's own .tlog reader (what MAVProxy's replay uses) sees the same messages
    replay = mavutil.mavlink_connection(str(path))
    kinds = []
    try:
        while (msg := replay.recv_match(blocking=False)) is not None:
            kinds.append(msg.get_type())
    finally:
        replay.close()
    assert kinds == ["HEARTBEAT", "COMMAND_LONG"]


def test_signing_accepts_same_key_and_drops_wrong_or_unsigned():
    key = bytes(range(32))
    cap = CaptureTransport()
    sender = make_codec(cap, system_id=1, component_id=1, signing_key=key)
    sender.send(sender.heartbeat_encode(2, 12, 0, 0, 4))
    signed = cap.packets[-1]
    assert signed[2] & 0x01  # MAVLINK_IFLAG_SIGNED
    good = make_codec(CaptureTransport(), system_id=255, component_id=190, signing_key=key)
    assert [m.get_type() for m in good.parse_buffer(signed) or []] == ["HEARTBEAT"]
    wrong = make_codec(CaptureTransport(), system_id=255, component_id=190, signing_key=bytes(32))
    assert not [m for m in wrong.parse_buffer(signed) or [] if m.get_type() != "BAD_DATA"]
    unsigned_cap = CaptureTransport()
    plain = make_codec(unsigned_cap, system_id=1, component_id=1)
    plain.send(plain.attitude_encode(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    strict = make_codec(CaptureTransport(), system_id=255, component_id=190, signing_key=key)
    assert not [m for m in strict.parse_buffer(unsigned_cap.packets[-1]) or [] if m.get_type() != "BAD_DATA"]
    assert strict.counters.unsigned_rejected == 1
    plain.send(plain.heartbeat_encode(2, 12, 0, 0, 4))  # on the allowlist, as PX4 does
    assert [m.get_type() for m in strict.parse_buffer(unsigned_cap.packets[-1]) or []] == ["HEARTBEAT"]
    assert strict.counters.unsigned_allowed == 1
    lenient = make_codec(CaptureTransport(), system_id=255, component_id=190, signing_key=key, accept_unsigned=True)
    assert [m.get_type() for m in lenient.parse_buffer(unsigned_cap.packets[-2]) or []] == ["ATTITUDE"]


@pytest.mark.parametrize("key", [b"short", bytes(33), "x" * 32])
def test_signing_key_must_be_32_bytes(key):
    with pytest.raises(ValueError, match="signing_key must be 32 bytes"):
        make_codec(CaptureTransport(), system_id=255, component_id=190, signing_key=key)
