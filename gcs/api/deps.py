"""Dependencies, declared once as ``Annotated`` aliases (FastAPI's documentation style).

Every long-lived resource lives in :class:`Services`, built by the app's lifespan
and stored on ``app.state``; tests replace any of them with
``app.dependency_overrides[get_services] = ...`` or per-dependency overrides.
"""

from __future__ import annotations

import secrets
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import Annotated

import anyio
from fastapi import Depends, Path, Query
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker
from starlette.requests import HTTPConnection

from gcs.api.errors import Unauthorized, Unavailable
from gcs.api.fleet import Fleet
from gcs.api.health import HealthRegistry
from gcs.api.jobs import JobRunner
from gcs.api.maps import MapStore
from gcs.api.schemas import MAX_ID, PAGE_LIMIT_DEFAULT, PAGE_LIMIT_MAX
from gcs.db.changes import Generations
from gcs.settings import Settings


@dataclass
class Services:
    """What the lifespan owns: settings, database, job runner, vehicle fleet, live maps, the
    health registry where each of them reports its part of ``/health``, and the tables' commit
    generations (:mod:`gcs.db.changes`)."""

    settings: Settings
    engine: Engine
    sessions: sessionmaker[Session]
    runner: JobRunner
    fleet: Fleet
    maps: MapStore
    health: HealthRegistry
    generations: Generations = field(default_factory=Generations)  # per-table commit counters (the read cache)
    stream_memo: dict[int | None, tuple[float, str]] = field(default_factory=dict)  # shared websocket snapshots
    session_closer: anyio.CapacityLimiter = field(default_factory=lambda: anyio.CapacityLimiter(8))


def get_services(conn: HTTPConnection) -> Services:
    return conn.app.state.services


ServicesDep = Annotated[Services, Depends(get_services)]


def get_settings(services: ServicesDep) -> Settings:
    return services.settings


async def get_session(services: ServicesDep) -> AsyncIterator[Session]:
    """One session per request, closed as soon as the route returns (``scope="function"``,
    before the response is sent). A route that then does slow work (a vehicle command)
    closes it first.

    Made on the event loop (no I/O: the session takes a connection at its first query)
    and closed on threads of its own (``Services.session_closer``): a sync dependency's
    exit would queue for the API's thread pool behind every waiting request, holding its
    connection all that time, and a burst would drain the pool.
    """
    session = services.sessions()
    try:
        yield session
    finally:
        await anyio.to_thread.run_sync(session.close, limiter=services.session_closer)


def get_runner(services: ServicesDep) -> JobRunner:
    return services.runner


def get_fleet(services: ServicesDep) -> Fleet:
    return services.fleet


def get_maps(services: ServicesDep) -> MapStore:
    return services.maps


SettingsDep = Annotated[Settings, Depends(get_settings)]
# At most this many request sessions at once, all routes together (well under anyio's thread
# pool of 40: fewer threads contending for the GIL; a 200-GET burst during a flight had p99
# 1.81 s with 40 and 1.39 s with 8 in benchmarks/bench_load.py). FastAPI ends a sync route's
# session only after one more hop onto that pool (response validation), so without this bound a burst of 200 GETs kept 50
# connections checked out by finished routes waiting in line, and the rest of the burst got
# 503 after the pool timeout. Requests beyond the bound wait on the event loop, holding
# neither a thread nor a connection. The pool (Settings.db_pool_size + db_max_overflow,
# 50 by default) leaves room above it for the service's own threads.
MAX_REQUEST_SESSIONS = 8

SessionDep = Annotated[Session, Depends(get_session, scope="function", max_concurrency=MAX_REQUEST_SESSIONS)]
RunnerDep = Annotated[JobRunner, Depends(get_runner)]
FleetDep = Annotated[Fleet, Depends(get_fleet)]
MapsDep = Annotated[MapStore, Depends(get_maps)]

bearer_scheme = HTTPBearer(auto_error=False, description="GCS_API_TOKEN; required to command a vehicle")
CredentialsDep = Annotated[HTTPAuthorizationCredentials | None, Depends(bearer_scheme)]


def require_token(
    settings: SettingsDep,
    credentials: CredentialsDep,
) -> None:
    """Refuse unless the request carries ``Authorization: Bearer <GCS_API_TOKEN>``.

    With no token configured, vehicle commands are disabled (503), never open.
    """
    expected = settings.token
    if expected is None:
        raise Unavailable(
            "vehicle commands are disabled: no API token is configured (set GCS_API_TOKEN)"
        )
    if credentials is None:
        raise Unauthorized("this endpoint commands a vehicle: send 'Authorization: Bearer <token>'")
    if not secrets.compare_digest(credentials.credentials.encode(), expected.encode()):
        raise Unauthorized("wrong API token")


TokenDep = Annotated[None, Depends(require_token)]


# Path identifiers: positive and within a portable INTEGER (a 422 otherwise, never a 500).
MissionId = Annotated[int, Path(ge=1, le=MAX_ID, description="mission id")]
JobId = Annotated[int, Path(ge=1, le=MAX_ID, description="job id")]
PlanId = Annotated[int, Path(ge=1, le=MAX_ID, description="plan id")]
VehicleId = Annotated[int, Path(ge=1, le=MAX_ID, description="vehicle id")]
FlightId = Annotated[int, Path(ge=1, le=MAX_ID, description="flight id")]


@dataclass(frozen=True)
class PageParams:
    """Which page of a list a request asks for: ``limit`` entries from index ``offset``."""

    limit: int
    offset: int


def get_page(
    limit: Annotated[int, Query(ge=1, le=PAGE_LIMIT_MAX, description="the most entries to return")]
    = PAGE_LIMIT_DEFAULT,
    offset: Annotated[int, Query(ge=0, le=MAX_ID, description="entries of the list to skip")] = 0,
) -> PageParams:
    """``?limit=&offset=`` of a list endpoint; a value out of bounds is a 422 naming it."""
    return PageParams(limit=limit, offset=offset)


PageDep = Annotated[PageParams, Depends(get_page)]
