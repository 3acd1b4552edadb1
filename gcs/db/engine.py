"""Engine and sessions; the startup recovery that marks unfinished work ``interrupted``."""

from __future__ import annotations

from sqlalchemy import Engine, create_engine, event, update
from sqlalchemy.orm import Session, sessionmaker

from gcs.db.models import Base, Flight, Job, utcnow

# Flight states in which a vehicle may still be under our control.
ACTIVE_FLIGHT_STATES = ("starting", "running", "holding")
ACTIVE_JOB_STATES = ("queued", "running")
NEVER_STARTED = "never started: the service stopped before a worker took this job; plan again"


def make_engine(url: str) -> Engine:
    """An engine for ``url`` with the schema created (``metadata.create_all``, no migrations in v1).

    SQLite files get WAL journaling and a 30 s busy timeout so the API threads, the
    job callbacks and the flight threads can write concurrently.
    """
    is_sqlite = url.startswith("sqlite")
    connect_args = {"check_same_thread": False, "timeout": 30.0} if is_sqlite else {}
    engine = create_engine(url, connect_args=connect_args)
    if is_sqlite:
        event.listen(engine, "connect", _sqlite_pragmas)
    Base.metadata.create_all(engine)
    return engine


def _sqlite_pragmas(dbapi_connection: object, _record: object) -> None:
    cursor = dbapi_connection.cursor()  # type: ignore[attr-defined]
    cursor.execute("PRAGMA journal_mode=WAL")
    cursor.execute("PRAGMA foreign_keys=ON")
    cursor.execute("PRAGMA synchronous=NORMAL")
    cursor.close()


def make_session_factory(engine: Engine) -> sessionmaker[Session]:
    return sessionmaker(engine, expire_on_commit=False)


def recover_after_restart(sessions: sessionmaker[Session]) -> tuple[int, int]:
    """Mark what a previous process left unfinished as ``interrupted``: jobs a worker had
    taken (``running``) and active flights as interrupted while running, jobs still
    ``queued`` (no worker took them) with a message saying they never started.

    Returns ``(jobs, flights)`` counts. Called once at startup, before any new work.
    """
    now = utcnow()
    with sessions.begin() as session:
        ran = session.execute(
            update(Job)
            .where(Job.status == "running")
            .values(status="interrupted", message="the service stopped while this job ran", updated_at=now)
        ).rowcount
        queued = session.execute(
            update(Job)
            .where(Job.status == "queued")
            .values(status="interrupted", message=NEVER_STARTED, updated_at=now)
        ).rowcount
        flights = session.execute(
            update(Flight)
            .where(Flight.status.in_(ACTIVE_FLIGHT_STATES))
            .values(status="interrupted", message="the service stopped during this flight", updated_at=now)
        ).rowcount
    return int(ran or 0) + int(queued or 0), int(flights or 0)
