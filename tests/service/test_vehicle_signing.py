"""Signed vehicles in the service, against the fake (real sockets, real pymavlink signing):
a key generated and provisioned over a trusted link, kept owner-only and never returned,
the link's refusals counted on the vehicle's state and /health; PX4 v1.15 and an armed
vehicle refused with a 422 and nothing stored."""

from __future__ import annotations

import time

import pytest
from service_helpers import AUTH
from sqlalchemy import create_engine, text

from gcs.link import VehicleLink, commands, open_transport
from sitl_fixtures import FakeAutopilot

API = "/api/v1"


def _state_within(client, vid, predicate, seconds):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        state = client.get(f"{API}/vehicles/{vid}/state").json()
        if predicate(state):
            return state
        time.sleep(0.05)
    return None


def _stored(settings):
    with create_engine(settings.db_url).connect() as conn:
        return conn.execute(text("SELECT id, signing_key_hex, signing_fingerprint FROM vehicles")).all()


def test_a_generated_key_is_provisioned_stored_owner_only_and_never_returned(client, settings):
    with FakeAutopilot(flavor="ardupilot", listen="udpin:127.0.0.1:0", usb=True, ready_after_s=2.0) as fake:
        url = f"udpout:127.0.0.1:{fake.address[1]}"
        resp = client.post(f"{API}/vehicles", headers=AUTH, json={"url": url, "provision_url": url})
        assert resp.status_code == 201, resp.text
        body = resp.json()
        assert body["signing"] is True and len(body["signing_fingerprint"]) == 8
        assert fake.state.signing_enabled and fake.state.signing_setups >= 1
        key_file = settings.data_dir / "signing" / f"vehicle-{body['id']}.key"
        assert key_file.stat().st_mode & 0o777 == 0o600
        assert (settings.data_dir / "signing").stat().st_mode & 0o777 == 0o700
        key_hex = key_file.read_text().strip()
        assert len(key_hex) == 64 and key_hex not in resp.text
        assert [tuple(r) for r in _stored(settings)] == [(body["id"], None, body["signing_fingerprint"])]
        fake.signing.usb = False  # the vehicle now takes only signed packets
        state = _state_within(client, body["id"], lambda s: s["connected"] and s["signing"]
                              and s["signing"]["signed_accepted"] >= 1, 8.0)
        assert state is not None and state["signing"]["bad_signature"] == 0
        assert key_hex not in client.get(f"{API}/vehicles/{body['id']}").text
        health = client.get(f"{API}/health").json()
        assert key_hex not in str(health)
        assert "signed_accepted" in str(health)
        for log in settings.data_dir.glob("*.log"):
            assert key_hex not in log.read_text(errors="replace")


def test_the_vehicles_unsigned_telemetry_is_counted_and_refused(client):
    with FakeAutopilot(flavor="ardupilot", listen="udpin:127.0.0.1:0", ready_after_s=2.0) as fake:
        resp = client.post(f"{API}/vehicles", headers=AUTH,
                           json={"url": f"udpout:127.0.0.1:{fake.address[1]}", "signing": True})
        assert resp.status_code == 201, resp.text
        state = _state_within(client, resp.json()["id"],
                              lambda s: s["connected"] and s["signing"] and s["signing"]["unsigned_allowed"] >= 1, 8.0)
        assert state is not None and state["position_m"] is None  # no telemetry got through


def test_signing_on_px4_v1_15_is_refused_and_nothing_is_stored(client, settings):
    with FakeAutopilot(flavor="px4", listen="udpin:127.0.0.1:0", ready_after_s=2.0) as fake:
        url = f"udpout:127.0.0.1:{fake.address[1]}"
        for body in ({"url": url, "signing": True}, {"url": url, "provision_url": url}):
            resp = client.post(f"{API}/vehicles", headers=AUTH, json=body)
            assert resp.status_code == 422, resp.text
            assert "PX4 1.15.2 has no MAVLink 2 message signing" in resp.json()["detail"]
        assert _stored(settings) == []
        assert not list((settings.data_dir / "signing").glob("*")) if (settings.data_dir / "signing").exists() else True


def test_provisioning_an_armed_vehicle_is_refused(client, settings):
    with FakeAutopilot(flavor="ardupilot", listen="udpin:127.0.0.1:0", usb=True, ready_after_s=0.5,
                       params={"DISARM_DELAY": 0}) as fake:
        url = f"udpout:127.0.0.1:{fake.address[1]}"
        pilot = VehicleLink(open_transport(url))
        with pilot:
            pilot.wait_heartbeat(timeout_s=5.0)
            assert fake.wait_for(lambda s: s.ready and s.prearm_ok, 5.0)
            commands.send_command_long(pilot, 400, (1,))
            assert fake.wait_for(lambda s: s.armed, 2.0)
        resp = client.post(f"{API}/vehicles", headers=AUTH, json={"url": url, "provision_url": url})
        assert resp.status_code == 422 and "armed" in resp.json()["detail"]
        assert not fake.state.signing_enabled
        assert _stored(settings) == []


def test_a_malformed_key_is_a_422(client, settings):
    for bad, says in (("ab" * 31, "64 hex digits"), ("zz" * 32, "hex digits")):
        resp = client.post(f"{API}/vehicles", headers=AUTH,
                           json={"url": "udpout:127.0.0.1:9", "signing_key_hex": bad})
        assert resp.status_code == 422 and says in resp.text
    assert _stored(settings) == []


def test_a_key_left_in_the_database_by_an_older_service_moves_to_its_file(settings):
    from fastapi.testclient import TestClient

    from gcs.api.main import create_app

    key_hex = "5a" * 32
    with TestClient(create_app(settings), headers=AUTH) as client:  # the schema, at head
        assert client.get(f"{API}/vehicles").status_code == 200
    with create_engine(settings.db_url).begin() as conn:  # what a service before migration 0006 stored
        conn.execute(text("INSERT INTO vehicles (id, name, url, signing_key_hex, created_at) "
                          "VALUES (7, 'old', 'udpout:127.0.0.1:9', :k, CURRENT_TIMESTAMP)"), {"k": key_hex})
    with TestClient(create_app(settings), headers=AUTH) as client:
        body = client.get(f"{API}/vehicles/7").json()
        assert body["signing"] is True and key_hex not in str(body)
    key_file = settings.data_dir / "signing" / "vehicle-7.key"
    assert key_file.read_text().strip() == key_hex and key_file.stat().st_mode & 0o777 == 0o600
    [(vid, legacy, fingerprint)] = _stored(settings)
    assert (vid, legacy) == (7, None) and fingerprint == body["signing_fingerprint"]


@pytest.mark.slow  # three service starts, about 20 s
def test_a_restarted_service_resumes_the_signed_link_from_its_persisted_timestamp(settings):
    """The vehicle's clock runs ahead of ours (GPS time at a simulator's speed-up: the fake's runs
    20 times faster than the wall clock): the link's timestamp follows it, so a service restarted
    at the wall clock would be refused as a replay of its own earlier packets. It resumes from
    the persisted timestamp; without it, it does not."""
    from fastapi.testclient import TestClient

    from gcs.api.main import create_app
    from gcs.link import signing as link_signing

    key = bytes(range(7, 39))
    signed = lambda s: s["connected"] and s["signing"] and s["signing"]["signed_accepted"] >= 2  # noqa: E731
    with FakeAutopilot(flavor="ardupilot", listen="udpin:127.0.0.1:0", signing_key=key, time_scale=20.0,
                       ready_after_s=2.0) as fake:
        with TestClient(create_app(settings), headers=AUTH) as client:
            vid = client.post(f"{API}/vehicles", headers=AUTH, json={
                "url": f"udpout:127.0.0.1:{fake.address[1]}", "signing_key_hex": key.hex()}).json()["id"]
            assert _state_within(client, vid, signed, 8.0) is not None
        stamp_file = settings.data_dir / "signing" / f"vehicle-{vid}.stamp"
        assert link_signing.TimestampStore(stamp_file).load() > link_signing.now_ticks()  # ahead, with the vehicle
        rejected = fake.state.rejected_signatures
        with TestClient(create_app(settings), headers=AUTH) as client:  # the restart
            assert _state_within(client, vid, signed, 8.0) is not None
        assert fake.state.rejected_signatures == rejected
        stamp_file.unlink()  # the control: a restart at the wall clock
        with TestClient(create_app(settings), headers=AUTH) as client:
            time.sleep(3.0)
            assert not client.get(f"{API}/vehicles/{vid}/state").json()["connected"]
        assert fake.state.rejected_signatures > rejected  # refused as replays
