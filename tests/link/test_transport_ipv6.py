"""Bracketed IPv6 connection strings: parsed to the bare address, refused unbracketed
(ambiguous), and carrying bytes both ways over ``[::1]``."""

from __future__ import annotations

import pytest

from gcs.link import Endpoint, open_transport, parse_connection_string


def test_bracketed_ipv6_is_parsed_and_unbracketed_refused():
    assert parse_connection_string("udpout:[::1]:14999") == Endpoint(kind="udpout", host="::1", port=14999)
    assert parse_connection_string("tcp:[fe80::1]:5760") == Endpoint(kind="tcp", host="fe80::1", port=5760)
    for url in ("udpout:::1:14999", "udpout:[::1:14999", "udpout:::1]:14999"):
        with pytest.raises(ValueError, match=r"must be bracketed, e.g. udpout:\[::1\]"):
            parse_connection_string(url)


def test_udp_over_ipv6_loopback_both_ways():
    server = open_transport("udpin:[::1]:0")
    port = server.local_address[1]  # type: ignore[attr-defined]
    client = open_transport(f"udpout:[::1]:{port}")
    try:
        assert client.description == f"udpout:[::1]:{port}"
        client.send_bytes(b"ping")
        assert server.recv_bytes(2.0) == b"ping"
        server.send_bytes(b"pong")  # to whoever spoke last
        assert client.recv_bytes(2.0) == b"pong"
    finally:
        client.close()
        server.close()
