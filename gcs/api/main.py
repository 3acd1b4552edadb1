"""The FastAPI application: wiring only (routers, error handlers, lifespan).

:func:`create_app` builds the app; the lifespan opens the database (marking work a
previous process left running as ``interrupted``), starts the plan-job runner and
the vehicle fleet, and closes them on shutdown. Nothing happens at import time.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI

from gcs.api.deps import Services
from gcs.api.errors import install_handlers
from gcs.api.fleet import Fleet
from gcs.api.jobs import JobRunner, job_caps
from gcs.api.maps import MapStore
from gcs.api.routers import console, flights, jobs, missions, plans, scans, stream, system, vehicles
from gcs.db.engine import make_engine, make_session_factory, recover_after_restart
from gcs.settings import Settings, load_settings

API_PREFIX = "/api/v1"


def create_app(settings: Settings | None = None) -> FastAPI:
    """The service; ``settings`` default to the environment (``GCS_*``), read at startup."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        cfg = settings if settings is not None else load_settings()
        engine = make_engine(cfg.db_url)
        sessions = make_session_factory(engine)
        recover_after_restart(sessions)
        maps = MapStore(sessions)
        fleet = Fleet(sessions, settings=cfg)
        runner = JobRunner(sessions, workers=cfg.plan_workers, replan_workers=cfg.replan_workers,
                           kind=cfg.plan_executor, caps=job_caps(cfg), on_finished=fleet.on_job_finished)
        runner.start()
        fleet.start()
        app.state.services = Services(settings=cfg, engine=engine, sessions=sessions,
                                      runner=runner, fleet=fleet, maps=maps)
        try:
            yield
        finally:
            fleet.shutdown()
            runner.shutdown()
            engine.dispose()

    app = FastAPI(
        title="Search ground station",
        version="1.0.0",
        summary="Plan certified search trajectories, fly them over MAVLink, keep the target map.",
        lifespan=lifespan,
    )
    install_handlers(app)
    for module in (system, missions, jobs, plans, vehicles, flights, scans, stream):
        app.include_router(module.router, prefix=API_PREFIX)
    console.install(app, api_prefix=API_PREFIX)
    return app
