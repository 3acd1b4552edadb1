"""Engine and sessions; the startup recovery that marks unfinished work ``interrupted``.

The pool is sized by :class:`DatabasePool` (``Settings.db_pool_size`` and friends). A
request that cannot get a connection within ``pool_timeout_s`` gets
``sqlalchemy.exc.TimeoutError``, which the API answers with 503 and ``Retry-After``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from sqlalchemy import CursorResult, Engine, Update, create_engine, event, select, update
from sqlalchemy.engine import make_url
from sqlalchemy.engine.interfaces import DBAPIConnection
from sqlalchemy.exc import ArgumentError, NoSuchModuleError
from sqlalchemy.orm import Session, sessionmaker
from sqlalchemy.pool import StaticPool

from gcs.db.models import Flight, Job, utcnow

# Flight states in which a vehicle may still be under our control.
ACTIVE_FLIGHT_STATES = ("starting", "running", "holding")
INTERRUPTED_FLIGHT = "the service stopped during this flight"
ACTIVE_JOB_STATES = ("queued", "running")
NEVER_STARTED = "never started: the service stopped before a worker took this job; plan again"

# Drivers the documented URLs need, and the extra that installs each.
_DRIVER_HINTS = {
    "psycopg": "pip install 'search-gcs[postgres]' (psycopg 3)",
    "psycopg2": "use postgresql+psycopg://... with pip install 'search-gcs[postgres]' (psycopg 3)",
}


class DatabaseConfigError(ValueError):
    """The database URL cannot be used: malformed, unknown dialect or driver not installed."""


@dataclass(frozen=True)
class DatabasePool:
    """Connection-pool sizing: ``size`` kept open, ``overflow`` more on demand, and how long
    a caller waits for one (``timeout_s``) before ``sqlalchemy.exc.TimeoutError``."""

    size: int = 20
    overflow: int = 30
    timeout_s: float = 5.0


def check_database_url(url: str) -> None:
    """Raise :class:`DatabaseConfigError` naming the fix when ``url``'s driver is not usable."""
    try:
        parsed = make_url(url)
        dialect = parsed.get_dialect()
    except (ArgumentError, NoSuchModuleError, ValueError) as exc:
        raise DatabaseConfigError(f"invalid database URL {url!r}: {exc}") from None
    try:
        dialect.import_dbapi()
    except ImportError as exc:
        driver = parsed.get_driver_name()
        hint = _DRIVER_HINTS.get(driver, f"install the {driver!r} driver")
        raise DatabaseConfigError(
            f"the database URL needs the {driver!r} driver, which is not installed ({exc}): {hint}"
        ) from None


def make_engine(url: str, *, pool: DatabasePool | None = None) -> Engine:
    """An engine for ``url``; the schema comes from :func:`gcs.db.migrate.upgrade`, not from here.

    SQLite files get WAL journaling and a 30 s busy timeout so the API threads, the
    job callbacks and the flight threads can write concurrently; an in-memory SQLite
    database is one shared connection. Other databases get a bounded pool (``pool``).
    """
    check_database_url(url)
    pool = pool or DatabasePool()
    parsed = make_url(url)
    if parsed.get_backend_name() == "sqlite":
        connect_args = {"check_same_thread": False, "timeout": 30.0}
        if parsed.database in (None, "", ":memory:"):
            engine = create_engine(url, connect_args=connect_args, poolclass=StaticPool)
        else:
            engine = create_engine(url, connect_args=connect_args, pool_size=pool.size,
                                   max_overflow=pool.overflow, pool_timeout=pool.timeout_s)
        event.listen(engine, "connect", _sqlite_pragmas)
        return engine
    connect_args = {"connect_timeout": max(1, round(pool.timeout_s))} if parsed.get_backend_name() == \
        "postgresql" else {}
    return create_engine(url, connect_args=connect_args, pool_size=pool.size, max_overflow=pool.overflow,
                         pool_timeout=pool.timeout_s, pool_pre_ping=True)


def _sqlite_pragmas(dbapi_connection: DBAPIConnection, _record: object) -> None:
    cursor = dbapi_connection.cursor()
    cursor.execute("PRAGMA journal_mode=WAL")
    cursor.execute("PRAGMA foreign_keys=ON")
    cursor.execute("PRAGMA synchronous=NORMAL")
    cursor.close()


def make_session_factory(engine: Engine) -> sessionmaker[Session]:
    return sessionmaker(engine, expire_on_commit=False)


def rows_matched(session: Session, statement: Update) -> int:
    """Run an UPDATE and return how many rows it matched (Session.execute types any result as Result)."""
    result = session.execute(statement)
    if not isinstance(result, CursorResult):
        raise TypeError(f"an UPDATE gives a CursorResult, got {type(result).__name__}")
    return result.rowcount


def recover_after_restart(sessions: sessionmaker[Session], *, replica_id: str | None = None) -> tuple[int, int]:
    """Mark what a previous process left unfinished as ``interrupted``: jobs a worker had
    taken (``running``) and active flights as interrupted while running, jobs still
    ``queued`` (no worker took them) with a message saying they never started.

    With ``replica_id`` (several replicas on one database), only that replica's own work (a
    previous run under the same id) is marked; the work of other replicas is theirs, or is
    marked when they are found dead (:func:`interrupt_work`). Returns ``(jobs, flights)``
    counts. Called once at startup, before any new work.
    """
    with sessions.begin() as session:
        mine = None if replica_id is None else (Job.replica_id == replica_id, Flight.replica_id == replica_id)
        return interrupt_work(session, mine, ran="the service stopped while this job ran",
                              flight=INTERRUPTED_FLIGHT)


def interrupt_work(session: Session, where: tuple[Any, Any] | None, *, ran: str, flight: str,
                   never_started: str = NEVER_STARTED) -> tuple[int, int]:
    """Mark the unfinished jobs and flights that ``where`` (a job and a flight condition; None:
    all) selects as ``interrupted``, with these messages; ``(jobs, flights)`` counts."""
    now = utcnow()
    job_where = [] if where is None else [where[0]]
    ran_n = rows_matched(session, update(Job)
                         .where(Job.status == "running", *job_where)
                         .values(status="interrupted", message=ran, updated_at=now))
    queued = rows_matched(session, update(Job)
                          .where(Job.status == "queued", *job_where)
                          .values(status="interrupted", message=never_started, updated_at=now))
    flights = 0
    flight_where = [] if where is None else [where[1]]
    for row in session.scalars(select(Flight).where(Flight.status.in_(ACTIVE_FLIGHT_STATES),
                                                    *flight_where)).all():
        row.status, row.updated_at = "interrupted", now
        row.message = flight
        if row.vehicle_setup:  # nobody restored what the flight changed on the vehicle
            still = describe_vehicle_setup(row.vehicle_setup)
            row.message += f"; still set on the vehicle, restore by hand: {still}"
        flights += 1
    return ran_n + queued, flights


def describe_vehicle_setup(setup: dict[str, Any]) -> str:
    """``flights.vehicle_setup`` in words: ``"WPNAV_SPEED 1000 -> 1500, COM_OBL_RC_ACT 0 -> 5 (Hold)"``."""
    parts = [f"{name} {old:g} -> {new:g}" for name, (old, new) in (setup.get("limits_raised") or {}).items()]
    if setup.get("failsafe"):
        parts.append(str(setup["failsafe"]))
    return ", ".join(parts)
