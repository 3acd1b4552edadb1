"""The read cache answers only what the route would answer now (gcs/api/readcache.py).

- ``Generations`` on a real SQLite file: a commit raises the tables it wrote, after the
  commit; a flush alone, a rollback and a read raise nothing; a delete raises all.
- ``ReadCache`` on a small Starlette app: a second GET with the same version does not run
  the route, a new version does, 50 concurrent misses run it once, and query strings,
  errors and an expired entry go to the route.
- The service (SQLite and PostgreSQL): every kind of write the service makes, by a route
  or by its own threads' sessions, bulk updates and cascading deletes, shows in the next GET.
"""

from __future__ import annotations

import asyncio
import re
from typing import Any

import httpx
from service_helpers import small_mission, wait_job
from sqlalchemy import create_engine, update
from sqlalchemy.orm import sessionmaker
from starlette.applications import Starlette
from starlette.responses import JSONResponse, PlainTextResponse
from starlette.routing import Route

from gcs.api.readcache import CachedRoute, ReadCache
from gcs.db.changes import ALL, Generations, watch
from gcs.db.models import Base, Flight, Job, Mission, Vehicle


def test_generations_follow_commits_only(tmp_path: Any) -> None:
    engine = create_engine(f"sqlite:///{tmp_path / 'g.db'}")
    Base.metadata.create_all(engine)
    sessions = sessionmaker(engine, expire_on_commit=False)
    gens = Generations()
    watch(sessions, gens)
    before = gens.of("missions", "jobs")
    with sessions() as session:
        session.add(Mission(name="m", body={}))
        session.flush()
        assert gens.of("missions", "jobs") == before, "a flush is not yet visible to others"
        session.commit()
    after_insert = gens.of("missions", "jobs")
    assert after_insert[1] > before[1] and after_insert[2] == before[2]

    with sessions() as session:
        session.add(Mission(name="n", body={}))
        session.flush()
        session.rollback()
    assert gens.of("missions", "jobs") == after_insert, "a rollback changes nothing"

    with sessions() as session:
        session.get(Mission, 1)
        session.commit()
    assert gens.of("missions", "jobs") == after_insert, "a read changes nothing"

    with sessions.begin() as session:
        session.execute(update(Mission).values(name="renamed"))
    after_bulk = gens.of("missions", "jobs")
    assert after_bulk[1] > after_insert[1] and after_bulk[2] == after_insert[2]

    with sessions.begin() as session:
        session.delete(session.get(Mission, 1))
    assert gens.of("jobs")[0] > after_bulk[0], "a delete (cascades) raises every table"
    gens.bump([ALL])
    engine.dispose()


def _cache_app(version: list[int], runs: list[str]) -> Starlette:
    async def item(request: Any) -> JSONResponse:
        runs.append(request.url.path)
        await asyncio.sleep(0.05)
        return JSONResponse({"run": len(runs), "query": str(request.query_params)})

    async def missing(request: Any) -> PlainTextResponse:
        runs.append(request.url.path)
        return PlainTextResponse("no", status_code=404)

    app = Starlette(routes=[Route("/items/{n}", item), Route("/missing", missing)])
    app.state.services = object()
    routes = [CachedRoute(re.compile(r"/items/\d+"), lambda _s, _m: version[0]),
              CachedRoute(re.compile(r"/missing"), lambda _s, _m: version[0])]
    ttl = {"s": 60.0}
    app.add_middleware(ReadCache, routes=routes, ttl_s=lambda _services: ttl["s"])
    app.state.ttl = ttl
    return app


def test_read_cache_mechanics() -> None:
    version, runs = [0], []
    app = _cache_app(version, runs)

    async def main() -> None:
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://test") as client:
            first = await client.get("/items/1")
            again = await client.get("/items/1")
            assert first.json() == again.json() == {"run": 1, "query": ""}
            assert again.headers["content-type"] == "application/json" and len(runs) == 1

            version[0] += 1  # what the view reads changed
            assert (await client.get("/items/1")).json()["run"] == 2

            version[0] += 1  # 50 concurrent misses of one route run it once
            answers = await asyncio.gather(*(client.get("/items/1") for _ in range(50)))
            assert {a.json()["run"] for a in answers} == {3} and len(runs) == 3

            assert (await client.get("/items/2")).json()["run"] == 4, "each path is its own entry"
            assert (await client.get("/items/1?x=1")).json() == {"run": 5, "query": "x=1"}
            for _ in range(2):
                assert (await client.get("/missing")).status_code == 404
            assert len(runs) == 7, "errors are not kept"

            app.state.ttl["s"] = 0.0  # switched off: every GET runs the route
            await client.get("/items/1")
            assert len(runs) == 8

    asyncio.run(main())


def test_service_reads_see_every_write(client: Any) -> None:
    services = client.app.state.services
    mission = small_mission()
    mid = client.post("/api/v1/missions", json=mission).json()["id"]
    def read(path: str) -> Any:
        response = client.get(path)
        assert response.status_code == 200, response.text
        return response.json()

    for _ in range(2):
        assert read(f"/api/v1/missions/{mid}")["plan_id"] is None
    job_id = client.post(f"/api/v1/missions/{mid}/plan").json()["id"]
    job = wait_job(client, job_id)  # the runner's own sessions write the job and the plan
    assert read(f"/api/v1/missions/{mid}")["plan_id"] == job["plan_id"] is not None
    assert read(f"/api/v1/jobs/{job_id}")["status"] == "succeeded"
    assert [m["plan_id"] for m in read("/api/v1/missions")["items"]] == [job["plan_id"]]

    # A write by one of the service's own sessions (as the flight writer makes) shows at once.
    with services.sessions.begin() as session:
        vehicle_free_flight = Flight(mission_id=mid, plan_id=job["plan_id"], vehicle_id=999,
                                     status="running", message="", progress=0.0, time_scale=1.0)
        session.add(vehicle_free_flight)
    fid = vehicle_free_flight.id
    assert read(f"/api/v1/flights/{fid}")["progress"] == 0.0
    for progress in (0.25, 0.5):
        with services.sessions.begin() as session:
            session.get(Flight, fid).progress = progress
        assert read(f"/api/v1/flights/{fid}")["progress"] == progress
        assert read("/api/v1/flights")["items"][-1]["progress"] == progress
    with services.sessions.begin() as session:  # a bulk update, as recovery after a restart makes
        session.execute(update(Job).where(Job.id == job_id).values(message="bulk"))
    assert read(f"/api/v1/jobs/{job_id}")["message"] == "bulk"

    # The database's ON DELETE CASCADE removes the flight and the job with the mission.
    with services.sessions.begin() as session:
        session.get(Flight, fid).status = "succeeded"
    assert client.delete(f"/api/v1/missions/{mid}").status_code == 204
    for path in (f"/api/v1/missions/{mid}", f"/api/v1/flights/{fid}", f"/api/v1/jobs/{job_id}"):
        assert client.get(path).status_code == 404, path
    assert read("/api/v1/missions")["items"] == [] and read("/api/v1/flights")["items"] == []


def test_vehicle_views_follow_rows(client: Any) -> None:
    services = client.app.state.services
    assert client.get("/api/v1/vehicles").json()["items"] == []
    with services.sessions.begin() as session:
        session.add(Vehicle(name="v", url="udpin:127.0.0.1:14999"))
    vehicles = client.get("/api/v1/vehicles").json()["items"]
    assert [(v["name"], v["connected"]) for v in vehicles] == [("v", False)]
    vid = vehicles[0]["id"]
    assert client.get(f"/api/v1/vehicles/{vid}").json()["name"] == "v"
    with services.sessions.begin() as session:
        session.get(Vehicle, vid).name = "renamed"
    assert client.get(f"/api/v1/vehicles/{vid}").json()["name"] == "renamed"
    assert client.get("/api/v1/vehicles").json()["items"][0]["name"] == "renamed"
