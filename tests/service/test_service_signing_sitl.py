"""A signed ArduCopter SITL vehicle (4.7, ``GCS_SITL_DIR``, by default ``../shared/sitl``) through
restarts of the real service: ``gcs serve`` (uvicorn on 127.0.0.1) registers the vehicle with a
generated key, provisioned over SITL's SERIAL0 (its "USB", the trusted link), and flies its
signed link on SERIAL1. The service is then stopped cleanly (SIGINT) and started again on the
same database and data directory, then killed (SIGKILL) and started again. After each restart
the signed link comes back connected with no refusal on either side, as far as either side
shows it:

- the service's side: the vehicle's signing counters (a fresh vehicle process's) count signed
  packets accepted and zero bad signatures, replays and stale timestamps;
- the vehicle's side (ArduCopter keeps no counter we can read): it answers the restarted
  service's signed requests (a parameter read, ``GET .../limits``), and every signed packet that
  reached it from the service, across all three runs, carries a timestamp past the one before.
  ArduCopter refuses a packet of a known sender whose timestamp is not past that sender's last
  one (the "replay" rule; the restarted service is the same sender: link id, system and
  component), so that is the condition for it to take every packet. The packets are seen by a
  UDP relay on the radio's path (SERIAL1 to the service's port), which, unlike the service's
  .tlog, misses nothing when the service is killed.

The vehicle's signing clock is put ten minutes ahead of ours first (SETUP_SIGNING again over
the trusted link, the same key with an initial timestamp ten minutes ahead), as a vehicle whose
clock leads the ground station's has it: ArduCopter's advances only by a tick a packet between
GPS time updates (measured: a minute's lead after provisioning shrinks with the wall clock), so
without this the wall clock catches up with it within the test. The link's
own timestamp follows the vehicle's, so a service restarted at the wall clock would be refused
as a replay of its own earlier packets (the relay check fails then: tried by deleting the
timestamp file between runs). Marked slow (a SITL boot, three service starts): ``make test-slow``.
Skipped, saying why, without the SITL builds; a failure under ``GCS_REQUIRE_SITL=1``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import httpx
import pytest
from service_helpers import AUTH, SITL_DIR, SITL_SPEEDUP, TOKEN, Relay, require_sitl

from gcs.api.server import ServiceProcess, wait_until
from gcs.link import VehicleLink, open_transport, provisioning
from gcs.link import signing as link_signing
from sitl_fixtures import real_sitl

pytestmark = pytest.mark.slow

API = "/api/v1"
SPEEDUP = SITL_SPEEDUP["ardupilot"]
REFUSALS = ("bad_signature", "replay", "stale_timestamp")
KEY = bytes(range(150, 182))
AHEAD_TICKS = 600 * link_signing.TICKS_PER_S  # the vehicle's clock: ten minutes ahead of ours


@pytest.fixture(scope="module")
def sitl(tmp_path_factory: pytest.TempPathFactory) -> Any:
    require_sitl("ardupilot")
    proc = real_sitl.start("ardupilot", SITL_DIR, tmp_path_factory.mktemp("sitl-signed-service"), speedup=SPEEDUP)
    try:
        yield proc
    finally:
        proc.stop()


def _ok(response: httpx.Response, code: int = 200) -> Any:
    assert response.status_code == code, f"{response.request.method} {response.request.url}: {response.text}"
    return response.json()


def _service(tmp: Path) -> ServiceProcess:
    return ServiceProcess(db_url=f"sqlite:///{tmp / 'gcs.db'}", token=TOKEN, data_dir=tmp / "data",
                          log_path=tmp / "service.log", plan_executor="thread")


def _put_the_vehicles_clock_ahead(usb_port: int) -> int:
    """SETUP_SIGNING over SERIAL0 with the same key and a timestamp AHEAD_TICKS past now: ArduCopter
    signs from there on. Returns that timestamp."""
    ahead = link_signing.now_ticks() + AHEAD_TICKS
    with VehicleLink(open_transport(f"tcp:127.0.0.1:{usb_port}")) as usb:
        usb.wait_heartbeat(timeout_s=10.0)
        provisioning.provision(usb, KEY, initial_timestamp=ahead, timeout_s=10.0)
    return ahead


def _check_signed_and_answering(c: httpx.Client, vid: int) -> dict[str, Any]:
    """Connected, signed packets accepted, nothing refused but unsigned ones, a signed request answered."""
    def signed() -> bool:
        state = c.get(f"{API}/vehicles/{vid}/state").json()
        return bool(state["connected"] and state["signing"] and state["signing"]["signed_accepted"] >= 5)

    assert wait_until(signed, timeout_s=30, interval_s=0.2), c.get(f"{API}/vehicles/{vid}/state").json()
    limits = _ok(c.get(f"{API}/vehicles/{vid}/limits"))  # PARAM_REQUEST_READs, signed, answered
    assert limits["flavor"] == "ardupilot" and {p["param"] for p in limits["params"]} >= {"WPNAV_SPEED"}, limits
    state = _ok(c.get(f"{API}/vehicles/{vid}/state"))
    counters = state["signing"]
    assert all(counters[k] == 0 for k in REFUSALS), counters
    [health] = [v for v in _ok(c.get(f"{API}/health"))["checks"]["vehicles"]["vehicles"] if v["vehicle_id"] == vid]
    assert health["connected"] and all(health["signing"][k] == 0 for k in REFUSALS), health
    return counters


def test_the_signed_link_resumes_after_a_clean_stop_and_a_kill_of_the_service(sitl, tmp_path):
    relay = Relay(sitl.gcs_port, service_speaks_first=True)
    try:
        _three_runs(sitl, relay, 5760 + 10 * sitl.instance, tmp_path)  # SERIAL0: the trusted link
    finally:
        relay.close()
    runs = [[stamp for run, stamp, signed in relay.sent if run == n and signed] for n in (1, 2, 3)]
    assert all(len(r) >= 5 for r in runs), [len(r) for r in runs]
    unsigned = [(run, stamp) for run, stamp, signed in relay.sent if not signed]
    assert unsigned == [], unsigned  # everything the service sent the vehicle was signed
    everything = [stamp for run in runs for stamp in run]
    backwards = [(a, b) for a, b in zip(everything, everything[1:], strict=False) if b <= a]
    assert backwards == [], backwards[:5]  # the vehicle took every packet: none not past the one before
    for before, after in zip(runs, runs[1:], strict=False):
        print(f"restart: first timestamp {after[0] - before[-1]} ticks past the last one before")


def _three_runs(sitl: real_sitl.SitlProcess, relay: Relay, usb_port: int, tmp_path: Path) -> None:
    url = relay.service_url  # udpout: the service speaks first, with the timestamp it starts at
    relay.run = 1
    first = _service(tmp_path)
    first.start()
    try:
        with httpx.Client(base_url=first.url, headers=AUTH, timeout=60) as c:
            body = _ok(c.post(f"{API}/vehicles", json={"url": url, "name": "signed copter",
                                                       "signing_key_hex": KEY.hex(),
                                                       "provision_url": f"tcp:127.0.0.1:{usb_port}"}), 201)
            vid = body["id"]
            assert vid == 1 and body["signing"] is True and len(body["signing_fingerprint"]) == 8, body
            _check_signed_and_answering(c, vid)
            ahead = _put_the_vehicles_clock_ahead(usb_port)
            # the service's link follows the vehicle's clock (pymavlink: the latest timestamp accepted)
            assert wait_until(lambda: any(stamp >= ahead for _, stamp, _ in relay.sent), timeout_s=10)
            _check_signed_and_answering(c, vid)
    finally:
        first.stop()  # SIGINT: the vehicle process closes its link and saves its timestamp
    stamp = link_signing.TimestampStore(tmp_path / "data" / "signing" / f"vehicle-{vid}.stamp").load()
    assert stamp is not None and stamp >= ahead, "the saved timestamp is the vehicle's, ahead of ours"

    for n, end in ((2, "kill"), (3, "stop")):
        relay.run = n
        service = _service(tmp_path)
        service.start()
        try:
            with httpx.Client(base_url=service.url, headers=AUTH, timeout=60) as c:
                vehicle = _ok(c.get(f"{API}/vehicles/{vid}"))
                assert vehicle["signing"] is True and vehicle["signing_fingerprint"] == body["signing_fingerprint"]
                counters = _check_signed_and_answering(c, vid)
                print(f"\nrun {n} (after a {'clean stop' if n == 2 else 'kill -9'}): {counters}")
                refused = [r for r in _ok(c.get(f"{API}/audit", params={"limit": 500}))["items"]
                           if r["method"] == "MAVLINK" and r["targets"]["refused"] in REFUSALS]
                assert refused == [], refused  # the audit trail of every run so far: no such refusal
        finally:
            service.kill() if end == "kill" else service.stop()
