"""The real service on the real autopilots: ``gcs serve`` (uvicorn on 127.0.0.1) with a PX4 SIH
and an ArduCopter SITL vehicle from the SITL builds beside the checkout (``GCS_SITL_DIR``,
by default ``../shared/sitl``), a flight on each, and each autopilot
killed (SIGKILL) mid-flight: the flight ends ``failed`` with a link-loss reason within the
heartbeat timeout plus a margin, and the vehicle shows disconnected.

Skipped, saying why, where ``../shared/sitl`` is absent (a user's clone); ``GCS_REQUIRE_SITL=1``
makes that a failure. PX4 SIH runs in real time (about 38 s from boot to take-off), ArduCopter
at ``--speedup 4``; both boot and fly at once to keep the run short.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor

import httpx
import pytest
from service_helpers import AUTH, SITL_DIR, SITL_SPEEDUP, TOKEN, require_sitl, sitl_mission

from gcs.api.server import ServiceProcess, wait_until
from sitl_fixtures import real_sitl

# Both autopilots boot again here (PX4 SIH in real time): make test-slow. The default run
# flies each real autopilot in tests/flight.
pytestmark = pytest.mark.slow

API = "/api/v1"
SPEEDUP = SITL_SPEEDUP
HEARTBEAT_TIMEOUT_S = 3.0
MARGIN_S = 2.0


def _kill_mid_flight(c: httpx.Client, mid: int, sitl: real_sitl.SitlProcess, flavor: str) -> dict:
    vid = c.post(f"{API}/vehicles", json={"url": sitl.gcs_url, "name": flavor}).json()["id"]
    assert wait_until(lambda: c.get(f"{API}/vehicles/{vid}").json()["connected"], timeout_s=20), flavor
    started = c.post(f"{API}/flights", json={"mission_id": mid, "vehicle_id": vid, "time_scale": SPEEDUP[flavor],
                                             "set_vehicle_limits": True})
    assert started.status_code == 201, started.text
    fid = started.json()["id"]
    assert wait_until(lambda: c.get(f"{API}/flights/{fid}").json()["status"] in ("running", "failed", "succeeded"),
                      timeout_s=150, interval_s=0.2), c.get(f"{API}/flights/{fid}").json()
    assert c.get(f"{API}/flights/{fid}").json()["status"] == "running", c.get(f"{API}/flights/{fid}").json()
    time.sleep(1.0)
    sitl.kill()
    killed = time.monotonic()
    assert wait_until(lambda: c.get(f"{API}/flights/{fid}").json()["status"] == "failed",
                      timeout_s=HEARTBEAT_TIMEOUT_S + MARGIN_S), c.get(f"{API}/flights/{fid}").json()
    flight = c.get(f"{API}/flights/{fid}").json()
    return {"flight": flight, "after_s": time.monotonic() - killed,
            "vehicle": c.get(f"{API}/vehicles/{vid}").json()}


def test_autopilot_killed_mid_flight_on_px4_and_ardupilot(tmp_path):
    require_sitl()
    with ThreadPoolExecutor(2) as pool:
        boots = {f: pool.submit(real_sitl.start, f, SITL_DIR, tmp_path / f, speedup=s)  # type: ignore[arg-type]
                 for f, s in SPEEDUP.items()}
        sitls = {f: b.result() for f, b in boots.items()}
    try:
        with ServiceProcess(db_url=f"sqlite:///{tmp_path / 'gcs.db'}", token=TOKEN, data_dir=tmp_path / "data",
                            log_path=tmp_path / "service.log", plan_executor="thread",
                            env={"GCS_HEARTBEAT_TIMEOUT_S": str(HEARTBEAT_TIMEOUT_S)}) as service, \
                httpx.Client(base_url=service.url, headers=AUTH, timeout=60) as c:
            mid = c.post(f"{API}/missions", json=sitl_mission()).json()["id"]
            job = c.post(f"{API}/missions/{mid}/plan").json()["id"]
            assert wait_until(lambda: c.get(f"{API}/jobs/{job}").json()["status"] == "succeeded", timeout_s=60)
            with ThreadPoolExecutor(2) as pool:
                runs = {f: pool.submit(_kill_mid_flight, c, mid, sitls[f], f) for f in SPEEDUP}
                outcomes = {f: r.result() for f, r in runs.items()}
    finally:
        for sitl in sitls.values():
            sitl.stop()
    for flavor, out in outcomes.items():
        flight = out["flight"]
        assert out["after_s"] <= HEARTBEAT_TIMEOUT_S + MARGIN_S, (flavor, out)
        assert flight["message"].startswith("link_lost:") and "no heartbeat" in flight["message"], (flavor, flight)
        assert out["vehicle"]["connected"] is False, (flavor, out)
