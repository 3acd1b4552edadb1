"""Alembic environment of the service's schema.

The service runs the migrations itself (:func:`gcs.db.migrate.upgrade`), handing
the open connection in ``config.attributes["connection"]``; the ``alembic`` command
line (``alembic -x db=URL upgrade head`` with ``script_location = gcs.db:migrations``)
works too.
"""

from __future__ import annotations

from alembic import context
from sqlalchemy import Connection, create_engine

from gcs.db.models import Base

config = context.config
target_metadata = Base.metadata


def _run(connection: Connection) -> None:
    context.configure(connection=connection, target_metadata=target_metadata,
                      render_as_batch=connection.dialect.name == "sqlite")
    with context.begin_transaction():
        context.run_migrations()


connection = config.attributes.get("connection")
if connection is not None:
    _run(connection)
else:
    url = context.get_x_argument(as_dictionary=True).get("db") or config.get_main_option("sqlalchemy.url")
    if not url:
        raise SystemExit("give the database: alembic -x db=sqlite:///gcs.db upgrade head")
    engine = create_engine(url)
    with engine.connect() as conn:
        _run(conn)
    engine.dispose()
