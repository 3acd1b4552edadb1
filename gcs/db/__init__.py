"""Persistence of the ground-station service: SQLAlchemy 2 models and the engine.

Portable types only (Integer, String, Float, Boolean, DateTime, JSON), so the same
models run on SQLite (the default) and PostgreSQL. Schema creation is
``metadata.create_all`` for v1 (no migrations yet).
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
