"""The read cache across replicas (docs/replicas.md): two services in this process on one real
PostgreSQL database (each with its own read cache, runner, fleet and replica row) see each
other's writes at once; the database's table counters rise inside each writing transaction;
and a burst shares counter reads without ever using one that began before it arrived."""

from __future__ import annotations

import asyncio
import threading
from typing import Any

import pytest
from fastapi.testclient import TestClient
from service_helpers import AUTH, TOKEN, small_mission

from gcs.api.main import create_app
from gcs.api.readcache import SharedGenerations
from gcs.settings import Settings

API = "/api/v1"


def test_a_read_never_uses_a_counter_read_that_began_before_it() -> None:
    release = [threading.Event(), threading.Event(), threading.Event()]
    began: list[int] = []

    def read() -> dict[str, int]:
        k = len(began)
        began.append(k)
        release[k].wait(10)
        return {"missions": k}

    async def main() -> tuple[list[Any], int]:
        shared = SharedGenerations(read)
        first = asyncio.ensure_future(shared.current())
        await asyncio.sleep(0.05)  # read 0 is running now
        later = [asyncio.ensure_future(shared.current()) for _ in range(50)]  # arrive during read 0
        await asyncio.sleep(0.05)
        release[0].set()
        await asyncio.sleep(0.05)
        release[1].set()
        got = await asyncio.gather(first, *later)
        shared.close()
        return got, shared.reads

    got, reads = asyncio.run(main())
    assert got[0] == {"missions": 0}
    assert all(g == {"missions": 1} for g in got[1:])  # never read 0's answer: it began before them
    assert reads == 2  # the 50 shared one read


@pytest.fixture
def two_services(postgres_server: Any, tmp_path: Any) -> Any:
    url = postgres_server.new_database()
    apps = [create_app(Settings(db_url=url, data_dir=tmp_path / f"data-{name}", api_token=TOKEN,
                                plan_executor="thread", replica_id=name, lease_s=5.0))
            for name in ("a", "b")]
    with TestClient(apps[0], headers=AUTH) as a, TestClient(apps[1], headers=AUTH) as b:
        yield a, b


def test_two_services_on_one_postgres_read_each_others_writes_at_once(two_services: Any) -> None:
    a, b = two_services
    assert b.get(f"{API}/missions").json()["items"] == []
    mid = a.post(f"{API}/missions", json=small_mission()).json()["id"]
    assert [m["id"] for m in b.get(f"{API}/missions").json()["items"]] == [mid]
    assert b.get(f"{API}/missions/{mid}").status_code == 200
    hits = b.app.state.services.shared_generations.reads
    assert b.get(f"{API}/missions/{mid}").status_code == 200  # from b's cache, after a counter read
    assert b.app.state.services.shared_generations.reads == hits + 1
    assert a.delete(f"{API}/missions/{mid}").status_code == 204
    assert b.get(f"{API}/missions/{mid}").status_code == 404
    assert b.get(f"{API}/missions").json()["items"] == []
    replicas = b.get(f"{API}/health").json()["checks"]["replicas"]
    assert replicas["id"] == "b" and {r["id"] for r in replicas["replicas"]} == {"a", "b"}


def test_a_second_service_under_a_live_replica_id_is_refused(postgres_server: Any, tmp_path: Any) -> None:
    url = postgres_server.new_database()
    first = create_app(Settings(db_url=url, data_dir=tmp_path / "d1", api_token=TOKEN, plan_executor="thread",
                                replica_id="same"))
    second = create_app(Settings(db_url=url, data_dir=tmp_path / "d2", api_token=TOKEN, plan_executor="thread",
                                 replica_id="same"))
    with TestClient(first, headers=AUTH):
        with pytest.raises(RuntimeError, match="another service runs as replica 'same'.*GCS_REPLICA_ID"), \
                TestClient(second, headers=AUTH):
            pass
