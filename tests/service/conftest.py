"""Fixtures of the service tests: settings on a fresh database, an in-process client (the
lifespan runs: real database, real job runner, real links).

Every test that takes ``settings`` or ``client`` runs twice: on a temporary SQLite file
and on a database of a real PostgreSQL server the suite starts itself (``initdb`` and
``pg_ctl``, see ``postgres_server.py``), each a copy of one migrated once per process (the
start-up migration then finds it at head; ``db_url`` is an empty database, for the
migrations' own tests). Without the binaries the PostgreSQL half skips,
saying why; ``GCS_REQUIRE_POSTGRES=1`` (CI) turns that skip into a failure.

The PostgreSQL half is marked ``slow`` (``make test-slow``, run by CI) unless the test is
marked ``both_backends``: one whose behaviour depends on the database (persistence,
migrations, faults, fuzzing, restarts, input limits) runs on both in the default run.
``running_app`` is the app of each backend the fuzz tests send to, its lifespan running for the module.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from _pytest.mark.expression import Expression
from fastapi.testclient import TestClient
from postgres_server import PostgresServer, PostgresUnavailable
from service_helpers import AUTH, BACKENDS, TOKEN, planned_mission, small_mission

from gcs.api.main import create_app
from gcs.db import migrate
from gcs.db.engine import make_engine
from gcs.settings import Settings

HERE = Path(__file__).resolve().parent


# files all of whose tests are slow and whose collection is dear (schemathesis builds its boundary
# cases when it collects): not collected where ``-m`` would deselect every test of theirs anyway
SLOW_ONLY_FILES = {"test_fuzz_more.py": {"slow", "both_backends", "xdist_spread"}}


def pytest_ignore_collect(collection_path: Path, config: pytest.Config) -> bool | None:
    """Skip collecting a ``SLOW_ONLY_FILES`` file when ``-m`` selects none of its tests (their marks
    are the file's: ``-m "not slow"``, `make test`); otherwise leave it to pytest."""
    marks = SLOW_ONLY_FILES.get(collection_path.name)
    expression = config.getoption("markexpr")
    if marks is None or not expression or collection_path.parent != HERE:
        return None
    return None if Expression.compile(expression).evaluate(lambda name, /, **_: name in marks) else True


@pytest.hookimpl(tryfirst=True)  # before ``-m`` deselects
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Mark ``slow`` the PostgreSQL half of the service tests not marked ``both_backends``."""
    for item in items:
        if not item.path.is_relative_to(HERE) or item.get_closest_marker("both_backends"):
            continue
        callspec = getattr(item, "callspec", None)
        if callspec is not None and "postgres" in (callspec.params.get("db_url"), callspec.params.get("migrated_db_url")):
            item.add_marker(pytest.mark.slow)


def _unavailable(reason: str) -> None:
    if os.environ.get("GCS_REQUIRE_POSTGRES") == "1":
        pytest.fail(f"GCS_REQUIRE_POSTGRES=1 but PostgreSQL cannot run: {reason}")
    pytest.skip(f"PostgreSQL half skipped: {reason}")


def start_postgres() -> PostgresServer:
    """A started server, or a skip (a failure under GCS_REQUIRE_POSTGRES=1) naming what is missing."""
    try:
        import psycopg  # noqa: F401
    except ImportError:
        _unavailable("the psycopg driver is not installed (pip install -e '.[dev]')")
    try:
        server = PostgresServer()
    except PostgresUnavailable as exc:
        _unavailable(str(exc))
    server.start()
    return server


@pytest.fixture(scope="session")
def postgres_server() -> Iterator[PostgresServer]:
    """One PostgreSQL server for the whole session; each test gets its own database."""
    server = start_postgres()
    try:
        yield server
    finally:
        server.close()


@pytest.fixture
def own_postgres() -> Iterator[PostgresServer]:
    """A PostgreSQL server of the test's own, to stop and start (fault injection)."""
    server = start_postgres()
    try:
        yield server
    finally:
        server.close()


@pytest.fixture(params=BACKENDS)
def db_url(request: pytest.FixtureRequest, tmp_path: Any) -> str:
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'gcs.db'}"
    server: PostgresServer = request.getfixturevalue("postgres_server")
    return server.new_database()


@pytest.fixture(scope="session")
def sqlite_template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A SQLite file migrated to head once per test process."""
    path = tmp_path_factory.mktemp("sqlite-template") / "gcs.db"
    engine = make_engine(f"sqlite:///{path}")
    try:
        migrate.upgrade(engine)
    finally:
        engine.dispose()
    return path


@pytest.fixture(params=BACKENDS)
def migrated_db_url(request: pytest.FixtureRequest, tmp_path: Any) -> str:
    """A database with the schema at head, as the service's start-up migration leaves an empty one: a copy
    of one migrated once per process (the migrations' own tests take ``db_url``, an empty database)."""
    if request.param == "sqlite":
        template: Path = request.getfixturevalue("sqlite_template")
        path = tmp_path / "gcs.db"
        for suffix in ("", "-wal", "-shm"):  # the journal's files too, where closing left any
            if Path(f"{template}{suffix}").exists():
                shutil.copyfile(f"{template}{suffix}", f"{path}{suffix}")
        return f"sqlite:///{path}"
    server: PostgresServer = request.getfixturevalue("postgres_server")
    return server.migrated_database()


@pytest.fixture
def settings(tmp_path: Any, migrated_db_url: str) -> Settings:
    return Settings(db_url=migrated_db_url, data_dir=tmp_path / "data",
                    api_token=TOKEN, plan_executor="thread", stream_interval_s=0.1)


@pytest.fixture
def client(settings: Settings) -> Any:
    """Sends the operator token (every scope) unless a request replaces its Authorization."""
    with TestClient(create_app(settings), headers=AUTH) as c:
        yield c


@pytest.fixture(scope="module", params=BACKENDS)
def running_app(request, tmp_path_factory):
    """The app with its lifespan running, once per backend (SQLite file, PostgreSQL database)."""
    tmp = tmp_path_factory.mktemp("fuzz")
    if request.param == "sqlite":
        db_url = f"sqlite:///{tmp / 'gcs.db'}"
    else:
        db_url = request.getfixturevalue("postgres_server").new_database()
    app = create_app(Settings(db_url=db_url, data_dir=tmp / "data", api_token=TOKEN, plan_executor="thread"))
    with TestClient(app, headers=AUTH) as client:
        planned_mission(client, small_mission())  # mission 1 exists, with a plan and a map
        yield client
