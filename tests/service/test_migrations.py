"""The schema comes from the Alembic migrations: from an empty database, and from a
database that v1 made with ``metadata.create_all`` (stamped, upgraded, rows kept).

``V1_SQLITE_DDL`` is that code path's exact output on SQLite, kept here verbatim;
``v1_metadata()`` is v1's models as tables, which ``create_all`` turns into v1's
schema on either backend.
"""

from __future__ import annotations

import sqlite3
import subprocess
import sys
from datetime import UTC, datetime

import pytest
import sqlalchemy as sa
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from fastapi.testclient import TestClient
from service_helpers import AUTH, TOKEN

from gcs.api.main import create_app
from gcs.db import migrate
from gcs.db.engine import make_engine
from gcs.db.models import Base
from gcs.settings import Settings

pytestmark = pytest.mark.both_backends  # migrations: the database matters

API = "/api/v1"

V1_SQLITE_DDL = """
CREATE TABLE missions (id INTEGER NOT NULL, name VARCHAR(200) NOT NULL, body JSON NOT NULL,
    created_at DATETIME NOT NULL, PRIMARY KEY (id));
CREATE TABLE vehicles (id INTEGER NOT NULL, name VARCHAR(200) NOT NULL, url VARCHAR(500) NOT NULL,
    signing_key_hex VARCHAR(64), created_at DATETIME NOT NULL, PRIMARY KEY (id));
CREATE TABLE flights (id INTEGER NOT NULL, mission_id INTEGER NOT NULL, plan_id INTEGER NOT NULL,
    vehicle_id INTEGER NOT NULL, status VARCHAR(20) NOT NULL, message TEXT NOT NULL,
    progress FLOAT NOT NULL, time_scale FLOAT NOT NULL, report JSON, created_at DATETIME NOT NULL,
    updated_at DATETIME NOT NULL, PRIMARY KEY (id),
    FOREIGN KEY(mission_id) REFERENCES missions (id) ON DELETE CASCADE);
CREATE INDEX ix_flights_mission_id ON flights (mission_id);
CREATE INDEX ix_flights_vehicle_id ON flights (vehicle_id);
CREATE INDEX ix_flights_status ON flights (status);
CREATE TABLE jobs (id INTEGER NOT NULL, mission_id INTEGER NOT NULL, kind VARCHAR(20) NOT NULL,
    status VARCHAR(20) NOT NULL, progress FLOAT NOT NULL, message TEXT NOT NULL, request JSON NOT NULL,
    plan_id INTEGER, fly_vehicle_id INTEGER, options JSON NOT NULL, created_at DATETIME NOT NULL,
    updated_at DATETIME NOT NULL, PRIMARY KEY (id),
    FOREIGN KEY(mission_id) REFERENCES missions (id) ON DELETE CASCADE);
CREATE INDEX ix_jobs_mission_id ON jobs (mission_id);
CREATE INDEX ix_jobs_status ON jobs (status);
CREATE TABLE map_snapshots (id INTEGER NOT NULL, mission_id INTEGER NOT NULL, scan_id INTEGER,
    time_s FLOAT, body TEXT NOT NULL, created_at DATETIME NOT NULL, PRIMARY KEY (id),
    FOREIGN KEY(mission_id) REFERENCES missions (id) ON DELETE CASCADE);
CREATE INDEX ix_map_snapshots_mission_id ON map_snapshots (mission_id);
CREATE TABLE plans (id INTEGER NOT NULL, mission_id INTEGER NOT NULL, job_id INTEGER,
    planned_mission JSON NOT NULL, body JSON NOT NULL, objective FLOAT, feasible BOOLEAN NOT NULL,
    created_at DATETIME NOT NULL, PRIMARY KEY (id),
    FOREIGN KEY(mission_id) REFERENCES missions (id) ON DELETE CASCADE);
CREATE INDEX ix_plans_mission_id ON plans (mission_id);
CREATE TABLE scans (id INTEGER NOT NULL, mission_id INTEGER NOT NULL, time_s FLOAT NOT NULL,
    position_m JSON NOT NULL, heading_deg FLOAT NOT NULL, detections_m JSON NOT NULL,
    peak JSON NOT NULL, created_at DATETIME NOT NULL, PRIMARY KEY (id),
    FOREIGN KEY(mission_id) REFERENCES missions (id) ON DELETE CASCADE);
CREATE INDEX ix_scans_mission_id ON scans (mission_id);
"""


def v1_metadata() -> sa.MetaData:
    """v1's tables (before migrations) for create_all on any backend."""
    md = sa.MetaData()

    def created() -> sa.Column:
        return sa.Column("created_at", sa.DateTime(timezone=True), nullable=False)

    def fk() -> sa.Column:
        return sa.Column("mission_id", sa.Integer, sa.ForeignKey("missions.id", ondelete="CASCADE"),
                         nullable=False, index=True)

    sa.Table("missions", md, sa.Column("id", sa.Integer, primary_key=True),
             sa.Column("name", sa.String(200), nullable=False), sa.Column("body", sa.JSON, nullable=False),
             created())
    sa.Table("plans", md, sa.Column("id", sa.Integer, primary_key=True), fk(),
             sa.Column("job_id", sa.Integer), sa.Column("planned_mission", sa.JSON, nullable=False),
             sa.Column("body", sa.JSON, nullable=False), sa.Column("objective", sa.Float),
             sa.Column("feasible", sa.Boolean, nullable=False), created())
    sa.Table("jobs", md, sa.Column("id", sa.Integer, primary_key=True), fk(),
             sa.Column("kind", sa.String(20), nullable=False),
             sa.Column("status", sa.String(20), nullable=False, index=True),
             sa.Column("progress", sa.Float, nullable=False), sa.Column("message", sa.Text, nullable=False),
             sa.Column("request", sa.JSON, nullable=False), sa.Column("plan_id", sa.Integer),
             sa.Column("fly_vehicle_id", sa.Integer), sa.Column("options", sa.JSON, nullable=False),
             created(), sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False))
    sa.Table("vehicles", md, sa.Column("id", sa.Integer, primary_key=True),
             sa.Column("name", sa.String(200), nullable=False), sa.Column("url", sa.String(500), nullable=False),
             sa.Column("signing_key_hex", sa.String(64)), created())
    sa.Table("flights", md, sa.Column("id", sa.Integer, primary_key=True), fk(),
             sa.Column("plan_id", sa.Integer, nullable=False),
             sa.Column("vehicle_id", sa.Integer, nullable=False, index=True),
             sa.Column("status", sa.String(20), nullable=False, index=True),
             sa.Column("message", sa.Text, nullable=False), sa.Column("progress", sa.Float, nullable=False),
             sa.Column("time_scale", sa.Float, nullable=False), sa.Column("report", sa.JSON),
             created(), sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False))
    sa.Table("scans", md, sa.Column("id", sa.Integer, primary_key=True), fk(),
             sa.Column("time_s", sa.Float, nullable=False), sa.Column("position_m", sa.JSON, nullable=False),
             sa.Column("heading_deg", sa.Float, nullable=False),
             sa.Column("detections_m", sa.JSON, nullable=False), sa.Column("peak", sa.JSON, nullable=False),
             created())
    sa.Table("map_snapshots", md, sa.Column("id", sa.Integer, primary_key=True), fk(),
             sa.Column("scan_id", sa.Integer), sa.Column("time_s", sa.Float),
             sa.Column("body", sa.Text, nullable=False), created())
    return md


def _schema_diff(engine: sa.Engine) -> list:
    with engine.connect() as conn:
        return compare_metadata(MigrationContext.configure(conn), Base.metadata)


def _v1_rows(conn: sa.Connection, md: sa.MetaData) -> None:
    """A mission with its plan job and plan, a replan job (flown on vehicle 1) and its plan."""
    t = md.tables
    now = datetime(2026, 1, 2, 3, 4, 5, tzinfo=UTC)
    conn.execute(t["missions"].insert(), [{"id": 1, "name": "m", "body": {"name": "m"}, "created_at": now}])
    conn.execute(t["vehicles"].insert(), [{"id": 1, "name": "v", "url": "udpout:127.0.0.1:14550",
                                            "signing_key_hex": None, "created_at": now}])
    job = {"mission_id": 1, "status": "succeeded", "progress": 1.0, "message": "planned",
           "request": {"name": "m"}, "options": {}, "created_at": now, "updated_at": now}
    conn.execute(t["jobs"].insert(), [{**job, "id": 1, "kind": "plan", "plan_id": 1, "fly_vehicle_id": None},
                                      {**job, "id": 2, "kind": "replan", "plan_id": 2, "fly_vehicle_id": 1}])
    plan = {"mission_id": 1, "planned_mission": {"name": "m"}, "body": {"duration_s": 30.0},
            "objective": 0.5, "feasible": True, "created_at": now}
    conn.execute(t["plans"].insert(), [{**plan, "id": 1, "job_id": 1}, {**plan, "id": 2, "job_id": 2}])


def _check_upgraded(engine: sa.Engine) -> None:
    assert migrate.current_revision(engine) is None  # v1 had no alembic_version
    assert migrate.upgrade(engine) == migrate.head_revision()
    assert _schema_diff(engine) == []
    with engine.connect() as conn:
        plans = conn.execute(sa.text("SELECT id, origin, vehicle_id, objective FROM plans ORDER BY id")).all()
        jobs = conn.execute(sa.text("SELECT id, kind, vehicle_id FROM jobs ORDER BY id")).all()
        names = conn.execute(sa.text("SELECT name FROM missions")).scalars().all()
    assert [tuple(p) for p in plans] == [(1, "plan", None, 0.5), (2, "replan", 1, 0.5)]
    assert [tuple(j) for j in jobs] == [(1, "plan", None), (2, "replan", 1)]
    assert names == ["m"]


def test_empty_database_gets_the_models_schema(db_url):
    engine = make_engine(db_url)
    try:
        assert migrate.current_revision(engine) is None
        assert migrate.upgrade(engine) == migrate.head_revision()
        assert _schema_diff(engine) == []
        assert migrate.upgrade(engine) == migrate.head_revision()  # a second run changes nothing
    finally:
        engine.dispose()


def test_v1_create_all_database_is_stamped_and_upgraded_keeping_its_rows(db_url):
    md = v1_metadata()
    engine = make_engine(db_url)
    try:
        md.create_all(engine)
        with engine.begin() as conn:
            _v1_rows(conn, md)
        _check_upgraded(engine)
    finally:
        engine.dispose()


def test_sqlite_file_made_by_v1_ddl_is_upgraded_and_served(tmp_path):
    path = tmp_path / "v1.db"
    raw = sqlite3.connect(path)
    raw.executescript(V1_SQLITE_DDL)
    raw.close()
    engine = make_engine(f"sqlite:///{path}")
    try:
        with engine.begin() as conn:
            _v1_rows(conn, v1_metadata())
        _check_upgraded(engine)
    finally:
        engine.dispose()
    # and the service opens it: the mission's plan is its own, the replan is listed as one
    settings = Settings(db_url=f"sqlite:///{path}", data_dir=tmp_path / "data", api_token=TOKEN,
                        plan_executor="thread")
    with TestClient(create_app(settings), headers=AUTH) as client:
        assert client.get(f"{API}/missions/1").json()["plan_id"] == 1
        plans = client.get(f"{API}/missions/1/plans").json()["items"]
        assert [(p["origin"], p["vehicle_id"]) for p in plans] == [("plan", None), ("replan", 1)]


def test_a_foreign_database_with_some_tables_is_refused(tmp_path):
    engine = make_engine(f"sqlite:///{tmp_path / 'other.db'}")
    try:
        with engine.begin() as conn:
            conn.execute(sa.text("CREATE TABLE missions (id INTEGER PRIMARY KEY)"))
        with pytest.raises(RuntimeError, match="not a database this service made"):
            migrate.upgrade(engine)
    finally:
        engine.dispose()


def _serve(*args: str, block_psycopg: bool = False) -> subprocess.CompletedProcess[str]:
    blocker = "sys.modules['psycopg'] = None; " if block_psycopg else ""
    code = f"import sys; {blocker}from gcs.cli import main; sys.argv[0] = 'gcs'; main()"
    return subprocess.run([sys.executable, "-c", code, "serve", "--port", "0", *args],
                          capture_output=True, text=True, timeout=60, check=False)


def test_serve_without_the_postgres_driver_says_what_to_install():
    done = _serve("--db", "postgresql+psycopg://gcs@127.0.0.1:1/gcs", block_psycopg=True)
    assert done.returncode == 1, done.stderr
    assert "pip install 'search-gcs[postgres]'" in done.stderr
    assert "Traceback" not in done.stderr


def test_serve_with_an_unreachable_database_says_so():
    done = _serve("--db", "postgresql+psycopg://gcs@127.0.0.1:1/gcs")
    assert done.returncode == 1, done.stderr
    assert "cannot open the database postgresql+psycopg://gcs@127.0.0.1:1/gcs" in done.stderr
    assert "Traceback" not in done.stderr
    bad = _serve("--db", "nosuchdialect://x")
    assert bad.returncode == 1 and "invalid database URL" in bad.stderr and "Traceback" not in bad.stderr


def test_alembic_command_line_runs_the_packaged_migrations(tmp_path):
    """``alembic -x db=URL upgrade head`` with the packaged script location, as an operator would."""
    ini = tmp_path / "alembic.ini"
    ini.write_text("[alembic]\nscript_location = gcs.db:migrations\n")
    url = f"sqlite:///{tmp_path / 'cli.db'}"
    done = subprocess.run([sys.executable, "-m", "alembic", "-c", str(ini), "-x", f"db={url}", "upgrade",
                           "head"], capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 0, done.stderr
    engine = make_engine(url)
    try:
        assert migrate.current_revision(engine) == migrate.head_revision()
        assert _schema_diff(engine) == []
    finally:
        engine.dispose()
