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

At ``--speedup 4`` ArduCopter's GPS clock, which its signing timestamp follows, runs four times
faster than the wall clock; the link's own timestamp follows the vehicle's, so a restart at the
wall clock would be refused. Marked slow (a SITL boot, three service starts): ``make test-slow``.
Skipped, saying why, without the SITL builds; a failure under ``GCS_REQUIRE_SITL=1``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import httpx
import pytest
from service_helpers import AUTH, SITL_DIR, SITL_SPEEDUP, TOKEN, Relay, require_sitl

from gcs.api.server import ServiceProcess, wait_until
from gcs.link import signing as link_signing
from sitl_fixtures import real_sitl

pytestmark = pytest.mark.slow

API = "/api/v1"
SPEEDUP = SITL_SPEEDUP["ardupilot"]
REFUSALS = ("bad_signature", "replay", "stale_timestamp")


@pytest.fixture(scope="module")
def sitl(tmp_path_factory: pytest.TempPathFactory) -> Any:
    require_sitl()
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
    usb = f"tcp:127.0.0.1:{5760 + 10 * sitl.instance}"  # SERIAL0: the trusted link
    relay = Relay(sitl.gcs_port)
    try:
        _three_runs(sitl, relay, usb, tmp_path)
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


def _three_runs(sitl: real_sitl.SitlProcess, relay: Relay, usb: str, tmp_path: Path) -> None:
    url = f"udpin:127.0.0.1:{relay.service_port}"
    relay.run = 1
    first = _service(tmp_path)
    first.start()
    try:
        with httpx.Client(base_url=first.url, headers=AUTH, timeout=60) as c:
            body = _ok(c.post(f"{API}/vehicles", json={"url": url, "name": "signed copter",
                                                       "signing": True, "provision_url": usb}), 201)
            vid = body["id"]
            assert vid == 1 and body["signing"] is True and len(body["signing_fingerprint"]) == 8, body
            _check_signed_and_answering(c, vid)
    finally:
        first.stop()  # SIGINT: the vehicle process closes its link and saves its timestamp
    stamp = link_signing.TimestampStore(tmp_path / "data" / "signing" / f"vehicle-{vid}.stamp").load()
    assert stamp is not None and stamp > link_signing.now_ticks(), "the vehicle's clock runs ahead of ours"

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
        finally:
            service.kill() if end == "kill" else service.stop()
