"""Persistence of the ground-station service: SQLAlchemy 2 models and the engine.

Portable types only (Integer, String, Float, Boolean, DateTime, JSON), so the same
models run on SQLite (the default) and PostgreSQL (psycopg 3). The schema comes from
the Alembic migrations in ``gcs/db/migrations`` (:func:`gcs.db.migrate.upgrade`, run at
startup), never from ``metadata.create_all``.
"""

from gcs.db.engine import make_engine, make_session_factory, recover_after_restart
from gcs.db.models import Base, Flight, Job, MapSnapshot, Mission, Plan, Scan, Vehicle

__all__ = [
    "Base",
    "Flight",
    "Job",
    "MapSnapshot",
    "Mission",
    "Plan",
    "Scan",
    "Vehicle",
    "make_engine",
    "make_session_factory",
    "recover_after_restart",
]
