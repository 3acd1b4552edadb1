"""Signed vehicles in the service, against the fake (real sockets, real pymavlink signing):
a key generated and provisioned over a trusted link, kept owner-only and never returned,
the link's refusals counted on the vehicle's state and /health; PX4 v1.15 and an armed
vehicle refused with a 422 and nothing stored."""

from __future__ import annotations

import time
from datetime import datetime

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


REFUSAL_KINDS = ("unsigned_rejected", "bad_signature", "replay", "stale_timestamp")
AUDIT_PERIOD_S = 1.0  # GCS_LINK_AUDIT_PERIOD_S in the test (60 s by default)


def _forgeries(key: bytes, captured: bytes) -> dict[str, list[bytes]]:
    """What a second sender on the vehicle's radio channel sends the service, by the refusal it earns
    (a different number of each, to tell them apart): spoofed positions unsigned, signed with another
    key, a genuine signed packet of the vehicle replayed, a genuine signed packet too old for a new stream."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    from gcs.link import signing as link_signing

    spoof = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    position = lambda m: m.global_position_int_encode(1000, 450_100_000, 70_100_000, 50_000, 50_000,  # noqa: E731
                                                      0, 0, 0, 9000).pack(m)
    wrong = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    wrong.signing.secret_key, wrong.signing.sign_outgoing = bytes(reversed(key)), True
    wrong.signing.timestamp = link_signing.now_ticks()
    old = mavlink.MAVLink(None, srcSystem=1, srcComponent=42)  # a stream the service has not heard yet
    old.signing.secret_key, old.signing.sign_outgoing = key, True
    old.signing.timestamp = link_signing.now_ticks() - 600 * link_signing.TICKS_PER_S  # ten minutes old
    return {"unsigned_rejected": [position(spoof) for _ in range(5)],
            "bad_signature": [position(wrong) for _ in range(7)],
            "replay": [captured] * 3,
            "stale_timestamp": [position(old) for _ in range(4)]}


def _link_rows(rows: list[dict], vid: int) -> list[dict]:
    return [r for r in rows if r["method"] == "MAVLINK" and r["targets"]["vehicle_id"] == vid]


def _sums(rows: list[dict]) -> dict[str, int]:
    return {k: sum(r["targets"]["count"] for r in rows if r["targets"]["refused"] == k) for k in REFUSAL_KINDS}


def test_a_signed_links_refusals_are_audit_rows_that_survive_a_kill_9(tmp_path, db_url):
    """On the fake in both signing flavours, one real service: a second sender on the radio channel
    (a relay between each fake and the service's GCS port) injects forged packets; each kind of
    refusal is an audit row at once, then at most one row a period with the count since the last
    (a flood of 200 is a row or two), and the rows are in the database after a SIGKILL of the service."""
    import httpx
    from service_helpers import TOKEN, Relay
    from sqlalchemy import select
    from sqlalchemy.orm import Session

    from gcs.api.server import ServiceProcess, wait_until
    from gcs.db.engine import make_engine
    from gcs.db.models import AuditEntry

    key = bytes(range(50, 82))
    flavors = ("ardupilot", "px4-signing")
    service = ServiceProcess(db_url=db_url, token=TOKEN, data_dir=tmp_path / "data", log_path=tmp_path / "service.log",
                             plan_executor="thread", env={"GCS_LINK_AUDIT_PERIOD_S": str(AUDIT_PERIOD_S)})
    relays = {f: Relay() for f in flavors}
    fakes = {f: FakeAutopilot(flavor=f, listen="udpin:127.0.0.1:0", signing_key=key, ready_after_s=2.0,
                              peer=("127.0.0.1", relays[f].vehicle_port)) for f in flavors}
    try:
        for fake in fakes.values():
            fake.start()
        with service, httpx.Client(base_url=service.url + API, headers=AUTH, timeout=30) as c:
            vids = {}
            for flavor in flavors:  # the service's GCS port: udpin, the vehicle talks first
                resp = c.post("/vehicles", json={"url": relays[flavor].service_url, "name": flavor,
                                                 "signing_key_hex": key.hex()})
                assert resp.status_code == 201, resp.text
                vids[flavor] = resp.json()["id"]

            def counters(flavor):
                return c.get(f"/vehicles/{vids[flavor]}/state").json()["signing"] or {}

            for flavor in flavors:
                assert wait_until(lambda f=flavor: counters(f).get("signed_accepted", 0) >= 2, timeout_s=15), flavor
                assert all(counters(flavor)[k] == 0 for k in REFUSAL_KINDS), counters(flavor)
            # a genuine signed packet of each vehicle, heard on the channel, to replay
            forged = {f: _forgeries(key, relays[f].heard[0]) for f in flavors}
            sent = {f: {k: len(v) for k, v in forged[f].items()} for f in flavors}
            for flavor in flavors:
                for packets in forged[flavor].values():
                    relays[flavor].inject(packets)

            def rows():
                return c.get("/audit", params={"limit": 500}).json()["items"]

            for flavor in flavors:  # every packet counted, and every count in the audit trail
                assert wait_until(lambda f=flavor: all(counters(f)[k] == n for k, n in sent[f].items()), timeout_s=5), (
                    flavor, counters(flavor), sent[flavor])
                assert wait_until(lambda f=flavor: _sums(_link_rows(rows(), vids[f])) == sent[f],
                                  timeout_s=3 * AUDIT_PERIOD_S + 2), (flavor, _link_rows(rows(), vids[flavor]))

            relays["ardupilot"].inject(forged["ardupilot"]["bad_signature"][:1] * 200, gap_s=0.002)
            total = sent["ardupilot"]["bad_signature"] + 200
            assert wait_until(lambda: counters("ardupilot")["bad_signature"] == total, timeout_s=5), counters("ardupilot")
            assert wait_until(lambda: _sums(_link_rows(rows(), vids["ardupilot"]))["bad_signature"] == total,
                              timeout_s=3 * AUDIT_PERIOD_S + 2), _link_rows(rows(), vids["ardupilot"])
            assert all(fake.state.armed is False for fake in fakes.values())
            shown = [r for r in rows() if r["method"] == "MAVLINK"]
            service.kill()
    finally:
        for fake in fakes.values():
            fake.stop()
        for relay in relays.values():
            relay.close()

    for flavor, vid in vids.items():
        mine = _link_rows(shown, vid)
        for row in mine:
            assert (row["route"], row["path"], row["status"], row["credential_id"]) == (
                "vehicles/{vehicle_id}/link", relays[flavor].service_url, 403, None), row
        for kind in REFUSAL_KINDS:
            of_kind = [r for r in mine if r["targets"]["refused"] == kind]
            assert of_kind and of_kind[-1]["targets"]["total"] == sum(r["targets"]["count"] for r in of_kind)
            times = [datetime.fromisoformat(r["at"]) for r in of_kind]
            gaps = [(b - a).total_seconds() for a, b in zip(times, times[1:], strict=False)]
            assert all(g >= AUDIT_PERIOD_S - 0.05 for g in gaps), (flavor, kind, gaps)  # at most one a period
    flooded = [r for r in _link_rows(shown, vids["ardupilot"]) if r["targets"]["refused"] == "bad_signature"]
    assert len(flooded) <= 4, flooded  # 207 refusals, a handful of rows
    engine = make_engine(db_url)
    try:
        with Session(engine) as session:
            stored = session.scalars(select(AuditEntry).where(AuditEntry.method == "MAVLINK")
                                     .order_by(AuditEntry.id)).all()
            assert [(r.id, r.targets, r.status) for r in stored] == [(r["id"], r["targets"], r["status"]) for r in shown]
    finally:
        engine.dispose()
