"""Input the service must refuse cleanly: control characters in stored text (422 naming the
field, on SQLite and PostgreSQL alike, where PostgreSQL itself rejects a NUL), and bodies
over ``GCS_MAX_BODY_BYTES`` (413 before they are read: the server's memory stays flat)."""

from __future__ import annotations

import json
import socket
import time
from pathlib import Path

import pytest
from service_helpers import AUTH, TOKEN, small_mission

from gcs.api.server import ServiceProcess

pytestmark = pytest.mark.both_backends  # input limits: the database matters

API = "/api/v1"
MB = 1024 * 1024


@pytest.mark.parametrize(("name", "char"), [("nul", "\x00"), ("escape", "\x1b"), ("newline", "\n"),
                                            ("del", "\x7f"), ("c1", "\x85")])
def test_control_characters_in_a_mission_name_are_422_naming_the_field(client, name, char):
    mission = small_mission()
    mission["name"] = f"survey{char}north"
    response = client.post(f"{API}/missions", json=mission)
    assert response.status_code == 422, response.text
    error = response.json()["errors"][0]
    assert error["field"] == "body.name" and f"U+{ord(char):04X}" in error["reason"]
    assert client.get(f"{API}/missions").json()["items"] == []  # nothing stored


def test_nul_anywhere_in_a_body_and_in_vehicle_fields(client):
    mission = small_mission()
    mission["planner"]["initial_guess"] = "straight\x00"
    response = client.post(f"{API}/missions", json=mission)
    assert response.status_code == 422 and response.json()["errors"][0]["field"] == "body.planner.initial_guess"
    bare = small_mission()
    bare["name"] = "a\x00b"
    untyped = client.post(f"{API}/missions", content=json.dumps(bare).encode())  # no content type
    assert untyped.status_code == 422 and untyped.json()["errors"][0]["field"] == "body.name"
    lone = client.post(f"{API}/missions", content=b'{"name": "a\\ud800b"}',
                       headers={"content-type": "application/json"})
    assert lone.status_code == 422 and "unpaired surrogate" in lone.json()["detail"]
    for field, body in (("body.name", {"url": "udpout:127.0.0.1:14999", "name": "v\x00"}),
                        ("body.url", {"url": "udpout:127.0.0.1:14999\x00"})):
        refused = client.post(f"{API}/vehicles", json=body, headers=AUTH)
        assert refused.status_code == 422, refused.text
        assert refused.json()["errors"][0]["field"] == field
    assert client.get(f"{API}/vehicles").json()["items"] == []
    ok = small_mission()
    ok["name"] = "Überflug Nord – 2"  # printable non-ASCII text is fine
    assert client.post(f"{API}/missions", json=ok).status_code == 201


def _rss_bytes(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise AssertionError("no VmRSS")


def _send_and_read(port: int, head: bytes, chunks, *, total_bytes: int) -> bytes:
    """Send ``head`` then the body ``chunks`` (until the server stops reading), and read the answer."""
    with socket.create_connection(("127.0.0.1", port), timeout=30) as sock:
        sock.sendall(head)
        sent = 0
        try:
            for chunk in chunks:
                sock.sendall(chunk)
                sent += len(chunk)
                if sent >= total_bytes:
                    break
        except (BrokenPipeError, ConnectionResetError):
            pass  # the server answered and closed: it does not read the rest
        sock.settimeout(30)
        answer = b""
        try:
            while b"\r\n\r\n" not in answer or not answer.endswith(b"}"):
                data = sock.recv(65536)
                if not data:
                    break
                answer += data
        except (ConnectionResetError, TimeoutError):
            pass
        return answer


def test_bodies_over_the_limit_are_413_without_growing_the_server(tmp_path):
    """52 MB with Content-Length and 70 MB chunked on a real uvicorn server (limit 4 MiB):
    413 with the JSON error, and the server's RSS grows by less than 50 MB."""
    service = ServiceProcess(db_url=f"sqlite:///{tmp_path / 'gcs.db'}", token=TOKEN, data_dir=tmp_path / "data",
                             log_path=tmp_path / "service.log", plan_executor="thread")
    block = b"[" + b"1," * (MB // 2 - 1) + b"1]"  # 1 MiB of valid JSON-ish bytes
    with service:
        port = int(service.url.rsplit(":", 1)[1])
        before = _rss_bytes(service.pid)

        size = 52 * MB
        head = (f"POST {API}/missions HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
                f"Content-Length: {size}\r\n\r\n").encode()
        answer = _send_and_read(port, head, iter(lambda: block, None), total_bytes=size)
        assert answer.startswith(b"HTTP/1.1 413"), answer[:300]
        assert b'"code":"too_large"' in answer and b"GCS_MAX_BODY_BYTES" in answer

        size = 70 * MB
        head = (f"POST {API}/missions HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
                "Transfer-Encoding: chunked\r\n\r\n").encode()
        chunk = f"{len(block):x}\r\n".encode() + block + b"\r\n"
        answer = _send_and_read(port, head, iter(lambda: chunk, None), total_bytes=size)
        assert answer.startswith(b"HTTP/1.1 413"), answer[:300]
        assert b"of at least" in answer

        time.sleep(0.5)
        grown = _rss_bytes(service.pid) - before
        assert grown < 50 * MB, f"server RSS grew by {grown / MB:.1f} MB"

        # a body under the limit is still read and judged on its content
        import httpx

        under = httpx.post(f"{service.url}{API}/missions", json={"name": "x" * (2 * MB)}, headers=AUTH, timeout=30)
        assert under.status_code == 422, under.text
        assert httpx.get(f"{service.url}{API}/health", timeout=10).status_code == 200
