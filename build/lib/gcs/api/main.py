"""The FastAPI application: wiring only (routers, error handlers, lifespan).

:func:`create_app` builds the app; the lifespan opens the database (migrating its
schema to the latest revision), registers this replica (marking work a previous run of it
left running as ``interrupted``; on SQLite, whatever is unfinished), starts the plan-job
runner, the vehicle fleet and the replica's lease keeper (on PostgreSQL also the live relay
and the shared read-cache counters, docs/replicas.md), registers their health checks, and
closes them on shutdown. Nothing happens at import time.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import Any

from fastapi import Depends, FastAPI

from gcs.api.audit import AuditTrail
from gcs.api.campaigns import CampaignRunner
from gcs.api.deps import Services, read_gate
from gcs.api.errors import install_handlers
from gcs.api.fleet import Fleet
from gcs.api.forward import ForwardToHolder
from gcs.api.health import DatabaseProbe, HealthRegistry
from gcs.api.jobs import JobRunner, job_caps
from gcs.api.limits import BodyLimit
from gcs.api.live import LiveRelay
from gcs.api.maps import MapStore
from gcs.api.readcache import ReadCache, SharedGenerations, hot_routes
from gcs.api.replicas import Replicas
from gcs.api.routers import (
    campaigns,
    console,
    credentials,
    flights,
    jobs,
    missions,
    plans,
    scans,
    stream,
    system,
    team_flights,
    vehicles,
)
from gcs.api.text import refuse_control_text
from gcs.db import migrate
from gcs.db.changes import Generations, read_shared, watch
from gcs.db.engine import DatabasePool, make_engine, make_session_factory
from gcs.settings import Settings, load_settings

API_PREFIX = "/api/v1"


def create_app(settings: Settings | None = None) -> FastAPI:
    """The service; ``settings`` default to the environment (``GCS_*``), read at startup."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        cfg = settings if settings is not None else load_settings()
        engine = make_engine(cfg.db_url, pool=DatabasePool(
            size=cfg.db_pool_size, overflow=cfg.db_max_overflow, timeout_s=cfg.db_pool_timeout_s))
        migrate.upgrade(engine)
        sessions = make_session_factory(engine)
        generations = Generations()
        shared = engine.dialect.name == "postgresql"  # several replicas may share it
        watch(sessions, generations, shared=shared)
        replicas = Replicas(sessions, cfg, shared=shared)
        try:
            replicas.register()
        except BaseException:  # another live service under this replica id: nothing started yet
            engine.dispose()
            raise
        maps = MapStore(sessions, shared=shared)  # several replicas: maps follow the latest snapshot
        fleet = Fleet(sessions, settings=cfg)
        fleet.replicas = replicas
        bridge = None
        if cfg.dask_scheduler is not None:  # the one asynchronous Dask client of this service
            from gcs.cluster import DaskBridge

            bridge = await DaskBridge.connect(cfg.dask_scheduler)
        runner = JobRunner(sessions, workers=cfg.plan_workers, replan_workers=cfg.replan_workers,
                           kind=cfg.plan_executor, caps=job_caps(cfg), on_finished=fleet.on_job_finished,
                           replica_id=replicas.id, dask=bridge)
        runner.start()
        campaign_runner = CampaignRunner(sessions, workers=cfg.campaign_workers, dask=bridge)
        campaign_runner.start()
        fleet.start()
        replicas.start(fleet)
        live = None
        counters = None
        if shared:
            live = LiveRelay(cfg.db_url, replica_id=replicas.id, fleet=fleet, interval_s=cfg.stream_interval_s)
            fleet.live = live
            live.start()

            def read_counters() -> dict[str, int]:
                with engine.connect() as conn:
                    return read_shared(conn)

            counters = SharedGenerations(read_counters)
        health = HealthRegistry()
        probe = DatabaseProbe(cfg.db_url, timeout_s=cfg.db_health_timeout_s)
        health.register("database", _forgetting_when_down(probe.check, generations), critical=True,
                        timeout_s=cfg.db_health_timeout_s)
        health.register("plan_workers", runner.health)
        health.register("campaigns", campaign_runner.health)
        health.register("vehicles", lambda: _vehicles_health(fleet.health()))
        health.register("replicas", replicas.health)
        app.state.health = health
        app.state.services = Services(settings=cfg, engine=engine, sessions=sessions,
                                      runner=runner, fleet=fleet, maps=maps, health=health,
                                      generations=generations, replicas=replicas, shared_generations=counters,
                                      campaigns=campaign_runner)
        try:
            yield
        finally:
            if live is not None:
                live.stop()
            fleet.shutdown()
            replicas.shutdown()
            if counters is not None:
                counters.close()
            if bridge is None:
                campaign_runner.shutdown()
                runner.shutdown()
            else:  # the lane and campaign threads wait on the client's loop: keep it free while they end
                await asyncio.to_thread(campaign_runner.shutdown)
                await asyncio.to_thread(runner.shutdown)
                await bridge.close()
            health.close()
            probe.close()
            engine.dispose()

    app = FastAPI(
        title="Search ground station",
        version="1.0.0",
        summary="Plan certified search trajectories, fly them over MAVLink, keep the target map.",
        lifespan=lifespan,
        dependencies=[Depends(refuse_control_text), Depends(read_gate)],
    )
    install_handlers(app)
    app.add_middleware(ForwardToHolder, prefix=API_PREFIX)  # inside BodyLimit: bodies are bounded first
    app.add_middleware(BodyLimit, max_bytes=lambda: app.state.services.settings.max_body_bytes)
    app.add_middleware(ReadCache, routes=hot_routes(API_PREFIX),
                       # no shared answers when reads need a credential: each request is checked
                       ttl_s=lambda services: 0.0 if services.settings.reads_need_credential
                       else services.settings.read_cache_ttl_s)
    app.add_middleware(AuditTrail, prefix=API_PREFIX)  # outermost: refused bodies are recorded too
    for module in (system, missions, jobs, plans, vehicles, flights, team_flights, scans, stream, credentials, campaigns):
        app.include_router(module.router, prefix=API_PREFIX)
    console.install(app, api_prefix=API_PREFIX)
    return app


def _forgetting_when_down(check: Callable[[], dict[str, Any]],
                          generations: Generations) -> Callable[[], dict[str, Any]]:
    """The database check, dropping the read cache's kept answers when the database is down
    (reads then answer 503 as writes do, until it is back)."""
    def checked() -> dict[str, Any]:
        part = check()
        if part.get("status") != "ok":
            generations.bump_all()
        return part
    return checked


def _vehicles_health(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The ``vehicles`` part of ``/health``: ok when every vehicle's process runs and hears its vehicle."""
    dead = [r["vehicle_id"] for r in rows if not r["process_alive"]]
    silent = [r["vehicle_id"] for r in rows if r["process_alive"] and not r["connected"]]
    problems = ([f"vehicle process not running: {dead}"] if dead else []) + (
        [f"no heartbeat from vehicles {silent}"] if silent else [])
    return {"status": "; ".join(problems) or "ok", "vehicles": rows}
