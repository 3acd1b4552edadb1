"""Truthful state when things die: an autopilot killed mid-flight ends the flight ``failed``
with a link-loss reason within the heartbeat timeout, and a vehicle process killed mid-flight
ends it ``failed`` naming the exit; the supervisor restarts the process and the vehicle is
usable again without restarting the service. A database locked by another writer delays
the flight's rows, never its setpoints."""

from __future__ import annotations

import os
import signal
import sqlite3
import time

import pytest
from fastapi.testclient import TestClient
from service_helpers import (
    AUTH,
    M100_SPEED,
    TOKEN,
    FakeProcess,
    hop_mission,
    planned_mission,
    small_mission,
)

from gcs.api.main import create_app
from gcs.settings import Settings
from sitl_fixtures.stalls import StallMeter

API = "/api/v1"
TIME_SCALE = 4.0
HEARTBEAT_TIMEOUT_S = 2.0
MARGIN_S = 1.5  # a status period, the writer's period and a loaded machine's scheduling
RATE_HZ = 20.0  # the service's setpoint rate (FlightOptions' default), wall Hz


@pytest.fixture
def client(tmp_path):
    settings = Settings(db_url=f"sqlite:///{tmp_path / 'gcs.db'}", data_dir=tmp_path / "data", api_token=TOKEN,
                        plan_executor="thread", stream_interval_s=0.1, heartbeat_timeout_s=HEARTBEAT_TIMEOUT_S)
    with TestClient(create_app(settings), headers=AUTH) as c:
        yield c


def _until(predicate, timeout_s, what):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"not within {timeout_s} s: {what}")


def _flying(client, fake, mission=None):
    mid = planned_mission(client, mission or small_mission())
    vid = client.post(f"{API}/vehicles", json={"url": fake.url}, headers=AUTH).json()["id"]
    _until(lambda: client.get(f"{API}/vehicles/{vid}").json()["connected"], 10, "heartbeat from the fake")
    fid = client.post(f"{API}/flights", headers=AUTH,
                      json={"mission_id": mid, "vehicle_id": vid, "time_scale": TIME_SCALE}).json()["id"]
    _until(lambda: client.get(f"{API}/flights/{fid}").json()["status"] == "running", 40, "flight running")
    return mid, vid, fid


def test_autopilot_killed_mid_flight_fails_the_flight_within_the_heartbeat_timeout(client):
    with FakeProcess(flavor="px4", time_scale=TIME_SCALE, seed=5, params=M100_SPEED["px4"]) as fake:
        mid, vid, fid = _flying(client, fake, hop_mission())  # in the air 11 m from home
        fake.proc.send_signal(signal.SIGKILL)
        fake.proc.wait(timeout=5)
        killed = time.monotonic()
        flight = _until(lambda: (f := client.get(f"{API}/flights/{fid}").json())["status"] == "failed" and f,
                        HEARTBEAT_TIMEOUT_S + MARGIN_S, "flight failed after the autopilot died")
        assert time.monotonic() - killed <= HEARTBEAT_TIMEOUT_S + MARGIN_S
        assert flight["message"].startswith("link_lost:") and "no heartbeat" in flight["message"], flight
        vehicle = client.get(f"{API}/vehicles/{vid}").json()
        assert vehicle["connected"] is False
        with client.websocket_connect(f"{API}/stream?mission_id={mid}") as ws:
            shown = [f for f in ws.receive_json()["flights"] if f["flight_id"] == fid]
        assert all(f["streaming"] is False for f in shown), shown
        assert client.get(f"{API}/vehicles/{vid}/state").json()["connected"] is False


def test_vehicle_process_killed_mid_flight_fails_the_flight_and_comes_back(client):
    fleet = client.app.state.services.fleet
    with FakeProcess(flavor="px4", time_scale=TIME_SCALE, seed=6, params=M100_SPEED["px4"]) as fake:
        _mid, vid, fid = _flying(client, fake, hop_mission())
        pid = fleet.process(vid).pid
        os.kill(pid, signal.SIGKILL)
        flight = _until(lambda: (f := client.get(f"{API}/flights/{fid}").json())["status"] == "failed" and f,
                        5.0, "flight failed after its vehicle process died")
        assert "vehicle process killed by signal SIGKILL" in flight["message"], flight
        # restarted: a new process, the link reopened, the vehicle usable again
        _until(lambda: fleet.process(vid).pid not in (None, pid), 20, "a new vehicle process")
        _until(lambda: client.get(f"{API}/vehicles/{vid}").json()["connected"], 20, "the link reopened")
        vehicle = client.get(f"{API}/vehicles/{vid}").json()
        assert vehicle["flight_id"] is None
        (health,) = fleet.health()  # what /health reports of the vehicle
        assert health["process_alive"] and health["connected"] and health["restarts"] >= 1
        assert "SIGKILL" in health["last_exit"]
        assert client.get(f"{API}/vehicles/{vid}/limits").status_code == 200
        hold = client.post(f"{API}/vehicles/{vid}/commands", headers=AUTH,
                           json={"action": "hold", "time_scale": TIME_SCALE})
        assert hold.status_code == 200, hold.text
        assert hold.json()["status"]["mode"] == "AUTO.LOITER"


@pytest.mark.flaky(reruns=2, only_rerun=["MachineStalled"])  # sitl_fixtures/stalls.py
def test_a_locked_database_delays_the_rows_not_the_flight(client, tmp_path):
    with FakeProcess(flavor="px4", time_scale=TIME_SCALE, seed=8, params=M100_SPEED["px4"]) as fake, \
            StallMeter() as meter:
        _mid, _vid, fid = _flying(client, fake)
        blocker = sqlite3.connect(tmp_path / "gcs.db", timeout=30)
        blocker.execute("BEGIN EXCLUSIVE")  # every writer of the service waits behind this
        time.sleep(4.0)
        assert client.get(f"{API}/flights/{fid}").json()["status"] == "running"  # reads still answer
        blocker.rollback()
        blocker.close()
        flight = _until(lambda: (f := client.get(f"{API}/flights/{fid}").json())["status"]
                        not in ("starting", "running", "holding") and f, 60, "flight finished")
    assert flight["status"] == "succeeded", flight
    assert not [e for e in flight["report"]["events"] if e["kind"] == "mode_changed"]
    # an overrun is a tick more than a period late: only a gap of a period explains one
    meter.check_timing("stream overruns", flight["report"]["stream_overruns"], at_most=0, explain_s=1.0 / RATE_HZ,
                       detail=[e for e in flight["report"]["events"] if e["kind"] == "stream_overrun"])
