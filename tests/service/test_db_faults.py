"""Database faults answer 503 with Retry-After and a JSON body, never a 500 or plain text:
a saturated pool (every connection held), and a PostgreSQL server that stopped. ``/health``
tells the truth about the database in both cases (its own round-trip, outside the pool)."""

from __future__ import annotations

import time
from typing import Any

import pytest
from fastapi.testclient import TestClient
from service_helpers import AUTH, TOKEN, small_mission

from gcs.api.main import create_app
from gcs.settings import Settings

pytestmark = pytest.mark.both_backends  # faults: the database matters

API = "/api/v1"


def _tiny_pool(settings: Settings) -> Settings:
    return settings.model_copy(update={"db_pool_size": 1, "db_max_overflow": 0, "db_pool_timeout_s": 0.5})


def test_saturated_pool_answers_503_with_retry_after(settings):
    with TestClient(create_app(_tiny_pool(settings)), headers=AUTH) as client:
        mid = client.post(f"{API}/missions", json=small_mission()).json()["id"]
        engine = client.app.state.services.engine
        held = engine.connect()  # the pool's only connection, held as a slow request would
        try:
            held.exec_driver_sql("SELECT 1")
            for response in (client.get(f"{API}/missions/{mid}"), client.get(f"{API}/missions"),
                             client.post(f"{API}/missions", json=small_mission())):
                assert response.status_code == 503, response.text
                assert response.headers["retry-after"] == "1"
                assert response.headers["content-type"] == "application/json"
                body = response.json()
                assert body["code"] == "database_busy" and "no database connection free" in body["detail"]
            health = client.get(f"{API}/health")
            assert health.status_code == 200 and health.json()["checks"]["database"]["status"] == "ok"
        finally:
            held.close()
        assert client.get(f"{API}/missions/{mid}").status_code == 200
        assert [m["id"] for m in client.get(f"{API}/missions").json()["items"]] == [mid]  # nothing half-written


def test_postgres_stopped_gives_health_503_and_json_503s_then_recovers(own_postgres, tmp_path: Any):
    settings = Settings(db_url=own_postgres.new_database(), data_dir=tmp_path / "data", api_token=TOKEN,
                        plan_executor="thread", db_pool_timeout_s=2.0, db_health_timeout_s=2.0)
    with TestClient(create_app(settings), headers=AUTH) as client:
        mid = client.post(f"{API}/missions", json=small_mission()).json()["id"]
        assert client.get(f"{API}/health").json()["checks"]["database"]["status"] == "ok"
        read_before = client.get(f"{API}/missions/{mid}")  # kept by the read cache
        assert read_before.status_code == 200
        own_postgres.stop()
        try:
            # One /health report is reused for GCS_HEALTH_CACHE_S (1 s): the next shows the loss.
            deadline = time.monotonic() + settings.health_cache_s + settings.db_health_timeout_s + 2.0
            while (health := client.get(f"{API}/health")).status_code == 200 and time.monotonic() < deadline:
                time.sleep(0.1)
            assert health.status_code == 503, health.text
            assert health.json()["status"] == "unavailable"
            database = health.json()["checks"]["database"]
            assert database["status"].startswith("unavailable:") and database["backend"] == "postgresql"
            for response in (client.get(f"{API}/missions"), client.get(f"{API}/missions/{mid}"),
                             client.post(f"{API}/missions", json=small_mission()),
                             client.post(f"{API}/missions/{mid}/plan")):
                assert response.status_code == 503, response.text
                assert response.headers["retry-after"] == "5"
                assert response.json()["code"] == "database_unavailable"
                assert response.json()["detail"].startswith("the database is unavailable:")
        finally:
            own_postgres.start()
        deadline = time.monotonic() + settings.health_cache_s + settings.db_health_timeout_s + 2.0
        while (health := client.get(f"{API}/health")).status_code == 503 and time.monotonic() < deadline:
            time.sleep(0.1)
        assert health.status_code == 200, health.text
        missions = client.get(f"{API}/missions")
        assert missions.status_code == 200 and [m["id"] for m in missions.json()["items"]] == [mid]


def test_a_burst_of_200_concurrent_gets_gets_no_5xx(db_url, tmp_path: Any):
    """The issue's burst on a real uvicorn: every GET answered 200 with the default pool (the
    request sessions are bounded below the pool size, so the pool is never drained)."""
    import asyncio

    import httpx

    from gcs.api.server import ServiceProcess

    async def burst(url: str, n: int) -> list[int]:
        async with httpx.AsyncClient(base_url=url, headers=AUTH, timeout=120, limits=httpx.Limits(max_connections=n)) as c:
            responses = await asyncio.gather(*(c.get(f"{API}/missions/1") for _ in range(n)))
            health = await c.get(f"{API}/health")
        return [r.status_code for r in responses] + [health.status_code]

    with ServiceProcess(db_url=db_url, token=TOKEN, data_dir=tmp_path / "data", log_path=tmp_path / "service.log",
                        plan_executor="thread") as service:
        assert httpx.post(f"{service.url}{API}/missions", json=small_mission(), headers=AUTH, timeout=30).status_code == 201
        codes = asyncio.run(burst(service.url, 200))
    assert codes == [200] * 201, sorted(set(codes))
