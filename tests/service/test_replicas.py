"""Two ``gcs serve`` replicas (real uvicorn on 127.0.0.1) on one real PostgreSQL behave as one
service (docs/replicas.md): a write on one is read on the other at once; a plan job runs once,
on the replica that took it, and is cancelled through the other; a vehicle registered on one
is seen and commanded through the other; and when the replica holding a flying vehicle is
killed (SIGKILL), the other takes the vehicle's lease and link over and reports the flight
``interrupted``, naming the replica that stopped.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import psycopg
import pytest
import websockets
from service_helpers import AUTH, M100_SPEED, TOKEN, FakeProcess, small_mission

from gcs.api.live import conninfo
from gcs.api.server import ServiceProcess, wait_until

# two service start-ups on PostgreSQL per test (20-30 s on the shared 2-core machine)
pytestmark = pytest.mark.slow

API = "/api/v1"
LEASE_S = 4.0
TIME_SCALE = 2.0


def _ok(response: httpx.Response, code: int = 200) -> Any:
    assert response.status_code == code, response.text
    return response.json()


class Pair:
    """Replicas ``a`` and ``b`` on one database, each with its own client."""

    def __init__(self, db_url: str, tmp_path: Path, lease_s: float) -> None:
        self.db_url = db_url
        env = {"GCS_LEASE_S": f"{lease_s:g}", "GCS_STREAM_INTERVAL_S": "0.2"}
        self.services = {name: ServiceProcess(db_url=db_url, token=TOKEN, data_dir=tmp_path / f"data-{name}",
                                              log_path=tmp_path / f"service-{name}.log", plan_executor="thread",
                                              env={**env, "GCS_REPLICA_ID": name})
                         for name in ("a", "b")}
        self.clients: dict[str, httpx.Client] = {}

    def start(self) -> None:
        for name, service in self.services.items():  # one after the other: the first migrates
            service.start()
            self.clients[name] = httpx.Client(base_url=service.url + API, headers=AUTH, timeout=60)

    def close(self) -> None:
        for client in self.clients.values():
            client.close()
        for service in self.services.values():
            service.stop()

    def sql(self, query: str, *args: Any) -> list[tuple[Any, ...]]:
        with psycopg.connect(conninfo(self.db_url), autocommit=True) as conn:
            return conn.execute(query, args).fetchall()


def _ended(client: httpx.Client, job_id: int, pair: Pair, timeout_s: float = 120.0) -> dict[str, Any]:
    """Job ``job_id`` once it has ended, read through ``client``; a job still running after
    ``timeout_s`` fails the test with both replicas' log tails."""
    job: dict[str, Any] = {}
    if wait_until(lambda: (job.update(_ok(client.get(f"/jobs/{job_id}"))) or
                           job["status"] not in ("queued", "running")), timeout_s=timeout_s):
        return job
    logs = {name: s.log_path.read_text(errors="replace")[-3000:] for name, s in pair.services.items()
            if s.log_path.exists()}
    raise AssertionError(f"job {job_id} still {job.get('status')} after {timeout_s:g} s: {job}; logs: {logs}")


def _pair(postgres_server: Any, tmp_path: Path, lease_s: float) -> Iterator[Pair]:
    replicas = Pair(postgres_server.new_database(), tmp_path, lease_s)
    try:
        replicas.start()
        yield replicas
    finally:
        replicas.close()


@pytest.fixture
def pair(postgres_server: Any, tmp_path: Path) -> Iterator[Pair]:
    """Two replicas with the default lease (10 s): a busy machine's pause is not a death."""
    yield from _pair(postgres_server, tmp_path, 10.0)


@pytest.fixture
def fast_pair(postgres_server: Any, tmp_path: Path) -> Iterator[Pair]:
    """Two replicas with a short lease (LEASE_S), for the take-over test."""
    yield from _pair(postgres_server, tmp_path, LEASE_S)


def test_a_write_on_one_replica_is_read_on_the_other_at_once_and_a_job_runs_once(pair: Pair) -> None:
    a, b = pair.clients["a"], pair.clients["b"]
    assert _ok(b.get("/missions"))["items"] == []  # b's read cache now holds the empty list
    mid = _ok(a.post("/missions", json=small_mission()), 201)["id"]
    assert [m["id"] for m in _ok(b.get("/missions"))["items"]] == [mid]  # at once: no wait, no retry
    assert _ok(b.get(f"/missions/{mid}"))["id"] == mid
    assert _ok(b.get(f"/missions/{mid}"))["id"] == mid  # kept by b's cache
    # plan jobs taken by each replica run once, on the replica that took them
    jobs = {name: [_ok(pair.clients[name].post(f"/missions/{mid}/plan"), 202)["id"] for _ in range(2)]
            for name in ("a", "b")}
    for name, ids in jobs.items():
        for job_id in ids:
            other = b if name == "a" else a
            job = _ended(other, job_id, pair)
            assert job["status"] == "succeeded", job
            assert pair.sql("SELECT replica_id FROM jobs WHERE id = %s", job_id) == [(name,)]
            assert pair.sql("SELECT count(*) FROM plans WHERE job_id = %s", job_id) == [(1,)]
    # a delete on a is seen by b's next reads (its cached answers are not reused)
    assert a.delete(f"/missions/{mid}").status_code == 204
    assert b.get(f"/missions/{mid}").status_code == 404
    assert _ok(b.get("/missions"))["items"] == []


def test_scans_posted_to_either_replica_make_one_map_read_alike_on_both(pair: Pair) -> None:
    a, b = pair.clients["a"], pair.clients["b"]
    mid = _ok(a.post("/missions", json=small_mission()), 201)["id"]
    assert _ok(b.get(f"/missions/{mid}/map"))["scans"] == 0  # b now holds the prior in memory
    view = {"vehicle": {"position_m": [150.0, 150.0], "heading_deg": 45.0}}
    _ok(a.post(f"/missions/{mid}/scans", json={"time_s": 1.0, **view, "detections": [[160.0, 160.0]]}), 201)
    on_b = _ok(b.get(f"/missions/{mid}/map"))  # a's scan, at once
    assert on_b["scans"] == 1 and on_b == _ok(a.get(f"/missions/{mid}/map"))
    # the next scan, posted to b, is applied on top of a's (not to b's stale prior)
    _ok(b.post(f"/missions/{mid}/scans", json={"time_s": 2.0, **view, "detections": [[160.0, 160.0]]}), 201)
    both = _ok(a.get(f"/missions/{mid}/map")), _ok(b.get(f"/missions/{mid}/map"))
    assert both[0] == both[1] and both[0]["scans"] == 2
    # time order is kept across replicas: a scan before the last one is refused on either
    late = a.post(f"/missions/{mid}/scans", json={"time_s": 1.5, **view, "detections": []})
    assert late.status_code == 422 and "before the mission's last scan" in late.json()["detail"]
    assert pair.sql("SELECT count(*) FROM scans WHERE mission_id = %s", mid) == [(2,)]


def test_a_job_running_on_one_replica_is_cancelled_through_the_other(pair: Pair) -> None:
    a, b = pair.clients["a"], pair.clients["b"]
    slow = small_mission(grid_points=61, time_samples=61, degree="auto", time_budget_s=30.0, max_evaluations=20000)
    mid = _ok(a.post("/missions", json=slow), 201)["id"]
    job = _ok(a.post(f"/missions/{mid}/plan"), 202)["id"]
    assert wait_until(lambda: b.get(f"/jobs/{job}").json()["status"] == "running", timeout_s=60)
    assert _ok(b.post(f"/jobs/{job}/cancel"))["status"] == "cancelled"
    # a's runner notices the row and stops its worker (it polls every 0.5 s)
    assert wait_until(lambda: a.get("/health").json()["checks"]["plan_workers"]["running"] == 0, timeout_s=30)
    assert _ok(a.get(f"/jobs/{job}"))["status"] == "cancelled"
    assert pair.sql("SELECT count(*) FROM plans WHERE job_id = %s", job) == [(0,)]


async def _stream_vehicle(url: str, vehicle_id: int, *, flight: bool, timeout_s: float) -> dict[str, Any]:
    """The first websocket snapshot of ``url`` that shows the vehicle (and, with ``flight``, its flight)."""
    async with websockets.connect(url.replace("http://", "ws://") + f"{API}/stream", open_timeout=30) as ws:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            snap = json.loads(await asyncio.wait_for(ws.recv(), timeout=timeout_s))
            seen = any(v["vehicle_id"] == vehicle_id and v["connected"] for v in snap["vehicles"])
            flying = any(f["vehicle_id"] == vehicle_id for f in snap["flights"])
            if seen and (flying or not flight):
                return snap
    raise AssertionError(f"vehicle {vehicle_id} never showed in the stream of {url}")


def test_a_vehicle_registered_on_one_replica_is_seen_and_commanded_through_the_other(pair: Pair) -> None:
    a, b = pair.clients["a"], pair.clients["b"]
    with FakeProcess(flavor="px4", time_scale=TIME_SCALE, seed=11, params=M100_SPEED["px4"]) as fake:
        vid = _ok(a.post("/vehicles", json={"url": fake.url}), 201)["id"]
        assert wait_until(lambda: b.get(f"/vehicles/{vid}").json()["connected"], timeout_s=20)
        assert pair.sql("SELECT replica_id FROM vehicle_leases WHERE vehicle_id = %s", vid) == [("a",)]
        assert _ok(b.get(f"/vehicles/{vid}/state"))["connected"]
        asyncio.run(_stream_vehicle(pair.services["b"].url, vid, flight=False, timeout_s=20))
        limits = b.get(f"/vehicles/{vid}/limits")
        assert _ok(limits)["vehicle_id"] == vid and limits.headers.get("x-gcs-served-by") == "a"
        # the command goes to a, which holds the link; b answers with a's answer
        done = b.post(f"/vehicles/{vid}/commands", json={"action": "takeoff", "altitude_m": 5.0,
                                                          "time_scale": TIME_SCALE})
        assert done.headers.get("x-gcs-served-by") == "a", done.text
        out = _ok(done)
        assert out["action"] == "takeoff" and out["status"]["armed"], out
        land = b.post(f"/vehicles/{vid}/commands", json={"action": "land", "time_scale": TIME_SCALE})
        assert _ok(land)["action"] == "land"
        # a refusal of the holder comes back as it is (a body error is a 422 from b itself)
        assert b.post(f"/vehicles/{vid}/commands", json={"action": "fly-away"}).status_code == 422
    # each forwarded write is in the audit trail once, recorded by a (which checked the credential)
    rows = pair.sql("SELECT status FROM audit WHERE route = '/api/v1/vehicles/{vehicle_id}/commands' ORDER BY id")
    assert [r[0] for r in rows] == [200, 200, 422], rows


def test_kill_9_of_the_replica_flying_a_vehicle_hands_it_to_the_other(fast_pair: Pair) -> None:
    pair = fast_pair
    a, b = pair.clients["a"], pair.clients["b"]
    mid = _ok(a.post("/missions", json=small_mission()), 201)["id"]
    job = _ended(a, _ok(a.post(f"/missions/{mid}/plan"), 202)["id"], pair)
    assert job["status"] == "succeeded", job
    with FakeProcess(flavor="px4", time_scale=TIME_SCALE, seed=12, params=M100_SPEED["px4"]) as fake:
        vid = _ok(a.post("/vehicles", json={"url": fake.url}), 201)["id"]
        assert wait_until(lambda: a.get(f"/vehicles/{vid}").json()["connected"], timeout_s=20)
        # the flight is asked for on b and flown by a, which holds the vehicle
        started = b.post("/flights", json={"mission_id": mid, "vehicle_id": vid, "time_scale": TIME_SCALE})
        fid = _ok(started, 201)["id"]
        assert started.headers.get("x-gcs-served-by") == "a", started.headers
        assert wait_until(lambda: b.get(f"/flights/{fid}").json()["status"] == "running", timeout_s=60)
        snap = asyncio.run(_stream_vehicle(pair.services["b"].url, vid, flight=True, timeout_s=20))
        assert [f["flight_id"] for f in snap["flights"] if f["vehicle_id"] == vid] == [fid]

        pair.services["a"].kill()
        killed = time.monotonic()
        assert wait_until(lambda: pair.sql("SELECT replica_id FROM vehicle_leases WHERE vehicle_id = %s", vid)
                          == [("b",)], timeout_s=4 * LEASE_S + 30)
        took_s = time.monotonic() - killed
        flight = _ok(b.get(f"/flights/{fid}"))
        assert flight["status"] == "interrupted", flight
        assert "replica a" in flight["message"] and "replica b" in flight["message"], flight["message"]
        # b opened the link itself: its own process hears the vehicle, and commands are b's
        def b_hears_it() -> bool:
            rows = b.get("/health").json()["checks"]["vehicles"]["vehicles"]
            return [(r["vehicle_id"], r["connected"]) for r in rows] == [(vid, True)]
        assert wait_until(b_hears_it, timeout_s=120)  # a vehicle process starts slowly on a loaded machine
        assert _ok(b.get(f"/vehicles/{vid}"))["connected"]
        health = _ok(b.get("/health"))["checks"]
        assert health["replicas"]["vehicles"] == {str(vid): "b"}
        assert [r["id"] for r in health["replicas"]["replicas"]] == ["b"]
        hold = b.post(f"/vehicles/{vid}/commands", json={"action": "hold"})
        assert "x-gcs-served-by" not in hold.headers
        assert _ok(hold)["action"] == "hold"
    # the lease passed once the killed replica's heartbeat was older than the lease (plus a tick);
    # generous bound: the machine is shared
    assert took_s < 4 * LEASE_S + 30, took_s


def test_a_second_gcs_serve_on_one_sqlite_file_is_refused(tmp_path: Path) -> None:
    db = f"sqlite:///{tmp_path / 'gcs.db'}"

    def service(name: str) -> ServiceProcess:
        return ServiceProcess(db_url=db, token=TOKEN, data_dir=tmp_path / f"data-{name}",
                              log_path=tmp_path / f"service-{name}.log", plan_executor="thread")

    with service("first") as first:
        mid = _ok(httpx.post(first.url + f"{API}/missions", json=small_mission(), headers=AUTH), 201)["id"]
        second = service("second")
        second.start(timeout_s=60)  # returns when its output ends: it exited at start-up
        with pytest.raises(RuntimeError, match="not running"):
            _ = second.url
        second.kill()
        assert "SQLite is served by one process" in (tmp_path / "service-second.log").read_text()
        # the first is untouched: still serving, its rows intact
        assert _ok(httpx.get(first.url + f"{API}/missions/{mid}", headers=AUTH))["id"] == mid
