"""A flight keeps its setpoint timing while the service is busy: a real ``gcs serve``
(uvicorn on 127.0.0.1) answers a stream of concurrent GETs from many clients during a
flight, and the flight report shows no stream overrun and no mode change. Behaviour, not a
benchmark (``benchmarks/`` measures latencies)."""

from __future__ import annotations

import os
import threading

import httpx
import pytest
from service_helpers import AUTH, M100_SPEED, TOKEN, FakeProcess, small_mission

from gcs.api.server import ServiceProcess, wait_until
from sitl_fixtures.stalls import StallMeter

API = "/api/v1"
TIME_SCALE = 2.0
CLIENTS = 32
RATE_HZ = 20.0  # the service's setpoint rate (FlightOptions' default), wall Hz


@pytest.fixture
def service(tmp_path):
    with ServiceProcess(db_url=f"sqlite:///{tmp_path / 'gcs.db'}", token=TOKEN, data_dir=tmp_path / "data",
                        log_path=tmp_path / "service.log", plan_executor="thread") as svc:
        yield svc


def _hammer(base_url: str, paths: list[str], stop: threading.Event, codes: list[int]) -> None:
    # The load under test is the service's; this test's own client threads yield to everything else.
    os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 19)
    with httpx.Client(base_url=base_url, headers=AUTH, timeout=60) as c:
        k = 0
        while not stop.is_set():
            try:
                codes.append(c.get(paths[k % len(paths)]).status_code)
            except httpx.HTTPError:
                codes.append(-1)
            k += 1


# an overrun that a gap the StallMeter measured explains (hypervisor steal, sitl_fixtures/stalls.py)
# is flown again; the witness runs at nice -10, so this test's own load does not count as a stall
@pytest.mark.flaky(reruns=2, only_rerun=["MachineStalled"])
def test_flight_keeps_its_stream_while_the_service_is_hammered(service):
    c = httpx.Client(base_url=service.url, headers=AUTH, timeout=60)
    mid = c.post(f"{API}/missions", json=small_mission()).json()["id"]
    job = c.post(f"{API}/missions/{mid}/plan").json()["id"]
    assert wait_until(lambda: c.get(f"{API}/jobs/{job}").json()["status"] == "succeeded", timeout_s=60)
    with FakeProcess(flavor="px4", time_scale=TIME_SCALE, seed=7, params=M100_SPEED["px4"]) as fake:
        vid = c.post(f"{API}/vehicles", json={"url": fake.url}).json()["id"]
        assert wait_until(lambda: c.get(f"{API}/vehicles/{vid}").json()["connected"], timeout_s=10)
        meter = StallMeter().start()
        fid = c.post(f"{API}/flights", json={"mission_id": mid, "vehicle_id": vid,
                                             "time_scale": TIME_SCALE}).json()["id"]
        paths = [f"{API}/missions/{mid}", f"{API}/vehicles/{vid}", f"{API}/vehicles/{vid}/state",
                 f"{API}/flights/{fid}", f"{API}/flights", f"{API}/missions/{mid}/plan", f"{API}/health"]
        stop, codes = threading.Event(), []
        threads = [threading.Thread(target=_hammer, args=(service.url, paths[k % 7:] + paths[:k % 7], stop, codes),
                                    daemon=True) for k in range(CLIENTS)]
        for t in threads:
            t.start()
        try:
            assert wait_until(lambda: c.get(f"{API}/flights/{fid}").json()["status"] not in
                              ("starting", "running", "holding"), timeout_s=120, interval_s=0.5)
        finally:
            meter.stop()
            stop.set()
            for t in threads:
                t.join(timeout=60)
        flight = c.get(f"{API}/flights/{fid}").json()
    report = flight["report"]
    assert flight["status"] == "succeeded", flight
    assert not [e for e in report["events"] if e["kind"] == "mode_changed"], report["events"]
    # an overrun is a tick more than a period late: only a gap of a period explains one
    meter.check_timing("stream overruns", report["stream_overruns"], at_most=0, explain_s=1.0 / RATE_HZ,
                       detail=[e for e in report["events"] if e["kind"] == "stream_overrun"])  # when, in which phase
    assert len(codes) > 200 and all(code == 200 for code in codes), sorted(set(codes))
