"""The schema from Alembic migrations (``gcs/db/migrations``), run by the service at startup.

:func:`upgrade` brings any database to the latest revision:

- an empty database gets every migration;
- a database that v1 made with ``metadata.create_all`` (tables, no ``alembic_version``)
  is stamped at revision ``0001`` (that schema, kept verbatim) and upgraded from there,
  keeping its rows;
- a database already at the head is left alone.
"""

from __future__ import annotations

from importlib.resources import files

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Connection, Engine, inspect

# The revision whose schema is exactly what v1's create_all made.
BASELINE = "0001"
_V1_TABLES = {"missions", "plans", "jobs", "vehicles", "flights", "scans", "map_snapshots"}


def alembic_config(connection: Connection | None = None) -> Config:
    """An Alembic configuration for the packaged migrations, bound to ``connection``."""
    config = Config()
    config.set_main_option("script_location", str(files("gcs.db") / "migrations"))
    if connection is not None:
        config.attributes["connection"] = connection
    return config


def head_revision() -> str:
    head = ScriptDirectory.from_config(alembic_config()).get_current_head()
    if head is None:
        raise RuntimeError("no migrations found in gcs/db/migrations")
    return head


def current_revision(engine: Engine) -> str | None:
    with engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


def upgrade(engine: Engine) -> str:
    """Migrate ``engine``'s database to the head revision; returns the revision it is at."""
    with engine.begin() as conn:
        tables = set(inspect(conn).get_table_names())
        config = alembic_config(conn)
        if "alembic_version" not in tables and tables & _V1_TABLES:
            missing = _V1_TABLES - tables
            if missing:
                raise RuntimeError(
                    f"the database has some of the service's tables but not {sorted(missing)}: "
                    "not a database this service made; refusing to migrate it"
                )
            command.stamp(config, BASELINE)
        command.upgrade(config, "head")
    return current_revision(engine) or ""
