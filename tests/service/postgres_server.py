"""A throw-away PostgreSQL server for the tests: ``initdb`` + ``pg_ctl`` on a free port of 127.0.0.1.

The binaries are looked up on ``PATH``, then in ``/usr/lib/postgresql/<version>/bin``
(Debian), newest first; ``GCS_PG_BIN`` names the directory explicitly. ``initdb``
refuses to run as root, so under root the server runs as the ``postgres`` user
(``runuser``), with its data directory in a fresh temporary directory it owns.
Authentication is ``trust`` on 127.0.0.1 only; fsync is off (test data).
"""

from __future__ import annotations

import itertools
import os
import pwd
import shutil
import socket
import subprocess
import tempfile
from pathlib import Path

SUPERUSER = "postgres"


class PostgresUnavailable(RuntimeError):
    """The PostgreSQL binaries (or a user to run them as) are not there: the reason says which."""


def find_bin_dir() -> Path:
    explicit = os.environ.get("GCS_PG_BIN")
    if explicit:
        path = Path(explicit)
        if not (path / "initdb").exists():
            raise PostgresUnavailable(f"GCS_PG_BIN={explicit} has no initdb")
        return path
    on_path = shutil.which("initdb")
    if on_path and shutil.which("pg_ctl"):
        return Path(on_path).parent
    debian = sorted(Path("/usr/lib/postgresql").glob("*/bin/initdb"),
                    key=lambda p: int(p.parent.parent.name) if p.parent.parent.name.isdigit() else 0)
    if debian:
        return debian[-1].parent
    raise PostgresUnavailable("PostgreSQL binaries (initdb, pg_ctl) not found on PATH, in "
                              "/usr/lib/postgresql/*/bin or in GCS_PG_BIN")


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class PostgresServer:
    """``with PostgresServer() as pg: url = pg.new_database()``; ``stop()``/``start()`` to fault it."""

    def __init__(self, bin_dir: Path | None = None) -> None:
        self.bin_dir = bin_dir or find_bin_dir()
        self.port = _free_port()
        self._run_as: str | None = None
        if os.geteuid() == 0:
            try:
                pwd.getpwnam(SUPERUSER)
            except KeyError:
                raise PostgresUnavailable(
                    "running as root, and initdb refuses root: create a 'postgres' user to run it as"
                ) from None
            if shutil.which("runuser") is None:
                raise PostgresUnavailable("running as root without runuser to drop to 'postgres'")
            self._run_as = SUPERUSER
        self.base = Path(tempfile.mkdtemp(prefix="gcs-pg-"))
        self.data = self.base / "data"
        self._names = itertools.count(1)
        self._template: str | None = None
        if self._run_as is not None:
            entry = pwd.getpwnam(self._run_as)
            os.chown(self.base, entry.pw_uid, entry.pw_gid)
        self._initdb()

    def _run(self, *args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess[str]:
        cmd = [str(self.bin_dir / args[0]), *args[1:]]
        if self._run_as is not None:
            cmd = ["runuser", "-u", self._run_as, "--", *cmd]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, check=False)
        if done.returncode != 0:
            raise RuntimeError(f"{args[0]} failed ({done.returncode}): {done.stdout}{done.stderr}")
        return done

    def _initdb(self) -> None:
        self._run("initdb", "-D", str(self.data), "-U", SUPERUSER, "--auth=trust", "-E", "UTF8",
                  "--locale=C", "--no-sync")

    def start(self) -> None:
        options = f"-h 127.0.0.1 -p {self.port} -k {self.base} -F -c max_connections=200"
        self._run("pg_ctl", "-D", str(self.data), "-o", options, "-l", str(self.base / "server.log"),
                  "-w", "-t", "60", "start", timeout_s=90.0)

    def stop(self) -> None:
        self._run("pg_ctl", "-D", str(self.data), "-m", "fast", "-w", "stop")

    def running(self) -> bool:
        cmd = [str(self.bin_dir / "pg_ctl"), "-D", str(self.data), "status"]
        if self._run_as is not None:
            cmd = ["runuser", "-u", self._run_as, "--", *cmd]
        return subprocess.run(cmd, capture_output=True, check=False).returncode == 0

    def url(self, database: str = "postgres") -> str:
        return f"postgresql+psycopg://{SUPERUSER}@127.0.0.1:{self.port}/{database}"

    def new_database(self, *, template: str | None = None) -> str:
        """A new database, empty or a copy of the database named ``template``; its SQLAlchemy URL."""
        import psycopg

        name = f"gcs_test_{next(self._names)}"
        copy = "" if template is None else f' TEMPLATE "{template}"'
        with psycopg.connect(f"host=127.0.0.1 port={self.port} user={SUPERUSER} dbname=postgres",
                             autocommit=True) as conn:
            conn.execute(f'CREATE DATABASE "{name}"{copy}')
        return self.url(name)

    def migrated_database(self) -> str:
        """A new database with the service's schema at head: a copy of one migrated the first time
        (``CREATE DATABASE ... TEMPLATE``), what the service's start-up migration makes of an empty one."""
        if self._template is None:
            from gcs.db import migrate
            from gcs.db.engine import make_engine

            url = self.new_database()
            engine = make_engine(url)
            try:
                migrate.upgrade(engine)
            finally:
                engine.dispose()  # a template must have no open connection when it is copied
            self._template = url.rsplit("/", 1)[1]
        return self.new_database(template=self._template)

    def close(self) -> None:
        if self.running():
            self.stop()
        shutil.rmtree(self.base, ignore_errors=True)

    def __enter__(self) -> PostgresServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
