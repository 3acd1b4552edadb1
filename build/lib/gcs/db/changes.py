"""Which tables changed: a generation counter per table, raised after every commit that wrote it.

The service writes its database only through sessions of its own session factory (routes,
the job runner, the flight writer, the map store); :func:`watch` hooks that factory, so
every committed insert, update or delete raises the generation of its table, *after* the
commit, when other connections can see it. A reader that notes :meth:`Generations.of`
before its query and finds the same value later knows that nothing it read has changed
since (the read cache, docs/api.md#read-cache, relies on it).

A delete raises every table: the database's own ``ON DELETE CASCADE`` removes rows the
session never saw. A rolled-back transaction raises nothing.

Several replicas on one PostgreSQL (docs/replicas.md) cannot see each other's commits in
these counters, so there :func:`watch` (``shared=True``) also raises a counter per table in
the database (``table_generations``), *in the transaction of the write*, just before its
COMMIT: a reader that reads those counters (:func:`read_shared`) after a commit sees it. The
rows are raised in name order, so two writers never wait on each other in a cycle.
"""

from __future__ import annotations

import threading
from collections.abc import Iterable
from typing import Any

from sqlalchemy import Connection, bindparam, event, select, text
from sqlalchemy.orm import ORMExecuteState, Session, UOWTransaction, sessionmaker

from gcs.db.models import TableGeneration

_KEY = "gcs_tables_written"
ALL = "*"


class Generations:
    """Per-table generation counters; ``of(*tables)`` is a value equal only while none changed."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._tables: dict[str, int] = {}
        self._all = 0

    def of(self, *tables: str) -> tuple[int, ...]:
        with self._lock:
            return (self._all, *(self._tables.get(t, 0) for t in tables))

    def bump_all(self) -> None:
        """Every table changed (or may have): a delete's cascades, a database found down."""
        self.bump([ALL])

    def bump(self, tables: Iterable[str]) -> None:
        with self._lock:
            for table in tables:
                if table == ALL:
                    self._all += 1
                else:
                    self._tables[table] = self._tables.get(table, 0) + 1


# the rows of table_generations (migration 0007); a write to any other table raises "*"
SHARED_NAMES = frozenset({ALL, "missions", "plans", "jobs", "vehicles", "flights", "replans", "scans",
                          "map_snapshots", "credentials", "audit", "replicas", "vehicle_leases"})
_RAISE = text("UPDATE table_generations SET gen = gen + 1 WHERE name IN :names").bindparams(
    bindparam("names", expanding=True))
_SHARED_KEY = "gcs_tables_raised"


def read_shared(conn: Connection) -> dict[str, int]:
    """Every table's counter in the database (``table_generations``), as committed now."""
    return {name: int(gen) for name, gen in conn.execute(select(TableGeneration.name, TableGeneration.gen))}


def watch(sessions: sessionmaker[Session], generations: Generations, *, shared: bool = False) -> None:
    """Raise ``generations`` after each commit of a session made by ``sessions``; with
    ``shared``, raise the database's ``table_generations`` too, inside each writing transaction."""

    def written(session: Session) -> set[str]:
        return session.info.setdefault(_KEY, set())

    def after_flush(session: Session, _flush: UOWTransaction) -> None:
        tables = written(session)
        for obj in (*session.new, *session.dirty):
            tables.add(obj.__table__.name)
        if session.deleted:
            tables.add(ALL)

    def do_orm_execute(state: ORMExecuteState) -> None:
        if state.is_delete:
            written(state.session).add(ALL)
        elif state.is_update or state.is_insert:
            table = getattr(state.statement, "table", None)
            written(state.session).add(getattr(table, "name", ALL))

    def after_commit(session: Session) -> None:
        tables = session.info.pop(_KEY, None)
        if tables:
            generations.bump(tables)

    def before_commit(session: Session) -> None:
        session.flush()  # the commit's own flush: every table written is known now
        tables = {t if t in SHARED_NAMES else ALL for t in session.info.get(_KEY, ())}
        raised = session.info.setdefault(_SHARED_KEY, set())
        todo = sorted(tables - raised)
        if todo:  # one statement per row, in name order: writers lock these rows in one order
            for name in todo:
                session.execute(_RAISE, {"names": [name]})
            raised.update(todo)

    def after_rollback(session: Session, *_args: Any) -> None:
        session.info.pop(_KEY, None)
        session.info.pop(_SHARED_KEY, None)

    def after_commit_shared(session: Session) -> None:
        session.info.pop(_SHARED_KEY, None)

    event.listen(sessions, "after_flush", after_flush)
    event.listen(sessions, "do_orm_execute", do_orm_execute)
    event.listen(sessions, "after_commit", after_commit)
    event.listen(sessions, "after_rollback", after_rollback)
    if shared:
        event.listen(sessions, "before_commit", before_commit)
        event.listen(sessions, "after_commit", after_commit_shared)
