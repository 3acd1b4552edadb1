"""Vehicle registration against the fake autopilot: MAVLink 2 signing per vehicle (the
key from the body or the settings), duplicate URLs, unreachable TCP endpoints."""

from __future__ import annotations

import socket
import time

from fastapi.testclient import TestClient
from service_helpers import AUTH, TOKEN

from gcs.api.main import create_app
from gcs.settings import Settings
from sitl_fixtures import FakeAutopilot

API = "/api/v1"
KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))


def _connected_within(client, vid, seconds):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if client.get(f"{API}/vehicles/{vid}").json()["connected"]:
            return True
        time.sleep(0.05)
    return False


def test_signing_key_in_the_body(client):
    with FakeAutopilot(flavor="px4-signing", listen="udpin:127.0.0.1:0", signing_key=KEY, ready_after_s=2.0) as good, \
            FakeAutopilot(flavor="px4-signing", listen="udpin:127.0.0.1:0", signing_key=KEY, ready_after_s=2.0) as wrong:
        ok = client.post(f"{API}/vehicles", headers=AUTH,
                         json={"url": f"udpout:127.0.0.1:{good.address[1]}", "signing_key_hex": KEY.hex()})
        bad = client.post(f"{API}/vehicles", headers=AUTH,
                          json={"url": f"udpout:127.0.0.1:{wrong.address[1]}", "signing_key_hex": OTHER_KEY.hex()})
        assert ok.status_code == bad.status_code == 201
        assert ok.json()["signing"] and bad.json()["signing"]
        assert _connected_within(client, ok.json()["id"], 5.0)
        assert client.get(f"{API}/vehicles/{ok.json()['id']}/state").json()["flavor"] == "px4"
        assert wrong.wait_for(lambda s: s.rejected_signatures > 0, 5.0)  # our wrongly signed heartbeats
        assert good.state.rejected_signatures == 0


def test_signing_key_from_the_settings(tmp_path):
    settings = Settings(db_url=f"sqlite:///{tmp_path / 'gcs.db'}", data_dir=tmp_path / "data", api_token=TOKEN,
                        plan_executor="thread", signing_key_hex=KEY.hex())
    with TestClient(create_app(settings), headers=AUTH) as client, \
            FakeAutopilot(flavor="ardupilot", listen="udpin:127.0.0.1:0", signing_key=KEY, ready_after_s=2.0) as fake:
        vid = client.post(f"{API}/vehicles", headers=AUTH,
                          json={"url": f"udpout:127.0.0.1:{fake.address[1]}"}).json()["id"]
        assert client.get(f"{API}/vehicles/{vid}").json()["signing"] is True
        assert _connected_within(client, vid, 5.0)
        assert fake.state.rejected_signatures == 0


def test_duplicate_url_is_409_and_unreachable_tcp_is_422(client):
    first = client.post(f"{API}/vehicles", headers=AUTH, json={"url": "udpout:127.0.0.1:9"})
    assert first.status_code == 201
    again = client.post(f"{API}/vehicles", headers=AUTH, json={"url": "udpout:127.0.0.1:9"})
    assert again.status_code == 409 and "already registered" in again.json()["detail"]
    with socket.socket() as probe:  # a port nobody listens on
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    refused = client.post(f"{API}/vehicles", headers=AUTH, json={"url": f"tcp:127.0.0.1:{port}"})
    assert refused.status_code == 422 and "connect failed" in refused.json()["detail"]
    assert [v["id"] for v in client.get(f"{API}/vehicles").json()["items"]] == [first.json()["id"]]
