"""Dependencies, declared once as ``Annotated`` aliases (FastAPI's documentation style).

Every long-lived resource lives in :class:`Services`, built by the app's lifespan
and stored on ``app.state``; tests replace any of them with
``app.dependency_overrides[get_services] = ...`` or per-dependency overrides.
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from typing import Annotated

import anyio
from fastapi import Depends, Path, Query
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker
from starlette.requests import HTTPConnection

from gcs.api.auth import MAX_TOKEN_CHARS, Principal, Scope, any_credential, lookup
from gcs.api.campaigns import CampaignRunner
from gcs.api.errors import Forbidden, Unauthorized, Unavailable
from gcs.api.fleet import Fleet
from gcs.api.health import HealthRegistry
from gcs.api.jobs import JobRunner
from gcs.api.maps import MapStore
from gcs.api.readcache import SharedGenerations
from gcs.api.replicas import Replicas
from gcs.api.schemas import MAX_ID, PAGE_LIMIT_DEFAULT, PAGE_LIMIT_MAX
from gcs.db.changes import Generations
from gcs.settings import Settings


@dataclass
class Services:
    """What the lifespan owns: settings, database, job runner, vehicle fleet, live maps, the
    health registry where each of them reports its part of ``/health``, the tables' commit
    generations (:mod:`gcs.db.changes`) and this replica (:mod:`gcs.api.replicas`)."""

    settings: Settings
    engine: Engine
    sessions: sessionmaker[Session]
    runner: JobRunner
    fleet: Fleet
    maps: MapStore
    health: HealthRegistry
    campaigns: CampaignRunner | None = None  # POST /campaigns (started by the lifespan)
    generations: Generations = field(default_factory=Generations)  # per-table commit counters (the read cache)
    stream_memo: dict[int | None, tuple[float, str]] = field(default_factory=dict)  # shared websocket snapshots
    session_closer: anyio.CapacityLimiter = field(default_factory=lambda: anyio.CapacityLimiter(8))
    replicas: Replicas | None = None  # this replica: its id, heartbeat, vehicle leases (gcs/api/replicas.py)
    shared_generations: SharedGenerations | None = None  # PostgreSQL: the database's table counters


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


def get_campaigns(services: ServicesDep) -> CampaignRunner:
    if services.campaigns is None:
        raise RuntimeError("the campaign runner is not started")
    return services.campaigns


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
CampaignsDep = Annotated[CampaignRunner, Depends(get_campaigns)]
FleetDep = Annotated[Fleet, Depends(get_fleet)]
MapsDep = Annotated[MapStore, Depends(get_maps)]

bearer_scheme = HTTPBearer(auto_error=False, description=(
    "a credential (`gcs credentials create`) or GCS_API_TOKEN; every write needs one of its scope"))
CredentialsDep = Annotated[HTTPAuthorizationCredentials | None, Depends(bearer_scheme)]

_CONFIGURE = "set GCS_API_TOKEN or make one with 'gcs credentials create'"


def _principal(conn: HTTPConnection, services: Services, settings: Settings, scope: Scope, *,
               query_token: bool = False) -> Principal:
    """Who sent ``conn``, or a 401 (no, malformed, unknown or revoked credential) / 503 (none
    configured at all) naming ``scope``. The websocket may send its token as ``?access_token=``."""
    header = conn.headers.get("authorization")
    if header is None and query_token and "access_token" in conn.query_params:
        header = "Bearer " + conn.query_params["access_token"]
    need = f"this endpoint needs a credential of scope '{scope}'"
    if header is not None and len(header) > MAX_TOKEN_CHARS + len("Bearer "):
        raise Unauthorized(f"{need}: the Authorization header is too long "
                           f"(a token has at most {MAX_TOKEN_CHARS} characters)")
    kind, _, token = (header or "").partition(" ")
    token = token.strip()
    with services.sessions() as session:
        principal = None
        if kind.lower() == "bearer" and token:
            principal = lookup(session, token, settings.token)
        if principal is None and settings.token is None and not any_credential(session):
            raise Unavailable(f"writes are disabled: no credential is configured ({_CONFIGURE})")
    if principal is not None:
        return principal
    if header is None:
        raise Unauthorized(f"{need}: send 'Authorization: Bearer <token>'")
    if kind.lower() != "bearer" or not token:
        raise Unauthorized(f"{need}: malformed Authorization header, expected 'Bearer <token>'")
    raise Unauthorized(f"{need}: unknown or revoked token")


def _requiring(scope: Scope) -> Callable[..., Principal]:
    def require(conn: HTTPConnection, services: ServicesDep, settings: SettingsDep,
                _bearer: CredentialsDep) -> Principal:
        principal = _principal(conn, services, settings, scope)
        conn.state.principal = principal  # the audit trail names it (gcs.api.audit)
        if scope not in principal.scopes:
            raise Forbidden(f"this endpoint needs scope '{scope}'; credential '{principal.name}' "
                            f"has {', '.join(sorted(principal.scopes))}")
        return principal

    require.__name__ = f"require_{scope}"
    return require


# One dependency per scope: every write route declares exactly one of these
# (tests/service/test_credentials.py enumerates the routes to check it).
CameraScope = Annotated[Principal, Depends(_requiring("camera"))]
PlanScope = Annotated[Principal, Depends(_requiring("plan"))]
PilotScope = Annotated[Principal, Depends(_requiring("pilot"))]
AdminScope = Annotated[Principal, Depends(_requiring("admin"))]


def identify(conn: HTTPConnection, services: ServicesDep, settings: SettingsDep,
             _bearer: CredentialsDep) -> Principal:
    """Whoever sent the request, whatever their scopes (401 without a valid credential)."""
    return _principal(conn, services, settings, "read")


WhoDep = Annotated[Principal, Depends(identify)]


def require_also(principal: Principal, scope: Scope) -> None:
    """403 unless ``principal`` also has ``scope`` (a route whose options need a second one)."""
    if scope not in principal.scopes:
        raise Forbidden(f"this request also needs scope '{scope}'; credential '{principal.name}' "
                        f"has {', '.join(sorted(principal.scopes))}")


def read_gate(conn: HTTPConnection, services: ServicesDep, settings: SettingsDep) -> None:
    """App-wide: GETs and the websocket need a ``read`` credential when
    ``Settings.reads_need_credential``; writes are checked by their own scope dependency. The
    console's page and files (``/``, ``/static``) hold no data and stay open: it asks for the token."""
    is_socket = conn.scope["type"] == "websocket"
    if not settings.reads_need_credential or not conn.url.path.startswith("/api/") or (
            not is_socket and conn.scope.get("method") not in ("GET", "HEAD")):
        return
    principal = _principal(conn, services, settings, "read", query_token=is_socket)
    if "read" not in principal.scopes:
        raise Forbidden(f"this endpoint needs scope 'read'; credential '{principal.name}' "
                        f"has {', '.join(sorted(principal.scopes))}")


# Path identifiers: positive and within a portable INTEGER (a 422 otherwise, never a 500).
CampaignId = Annotated[int, Path(ge=1, le=MAX_ID, description="campaign id")]
MissionId = Annotated[int, Path(ge=1, le=MAX_ID, description="mission id")]
JobId = Annotated[int, Path(ge=1, le=MAX_ID, description="job id")]
PlanId = Annotated[int, Path(ge=1, le=MAX_ID, description="plan id")]
VehicleId = Annotated[int, Path(ge=1, le=MAX_ID, description="vehicle id")]
FlightId = Annotated[int, Path(ge=1, le=MAX_ID, description="flight id")]
TeamFlightId = Annotated[int, Path(ge=1, le=MAX_ID, description="team flight id")]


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
