"""``gcs serve``: run the ground-station service with uvicorn (127.0.0.1 by default)."""

from __future__ import annotations

import click


@click.command("serve")
@click.option("--host", default="127.0.0.1", show_default=True, help="Address to bind.")
@click.option("--port", default=8000, show_default=True, type=click.IntRange(0, 65535),
              help="TCP port (0 picks a free one).")
@click.option("--db", "db_url", default=None, help="SQLAlchemy URL [default: GCS_DB_URL or sqlite:///gcs.db].")
@click.option("--data-dir", default=None, type=click.Path(file_okay=False),
              help="Where flight logs (.tlog, summaries) go [default: GCS_DATA_DIR or ./gcs-data].")
@click.option("--plan-executor", type=click.Choice(["process", "thread"]), default=None,
              help="Run plan jobs in a process pool (default) or a thread pool.")
@click.option("--log-level", default="info", show_default=True,
              type=click.Choice(["critical", "error", "warning", "info", "debug"]))
@click.option("--http", "http_impl", envvar="GCS_HTTP", show_envvar=True, show_default=True,
              type=click.Choice(["httptools", "h11"]), default="httptools",
              help="HTTP/1.1 parser: httptools (C, the default) or h11 (pure Python, slower).")
@click.option("--access-log/--no-access-log", envvar="GCS_ACCESS_LOG", show_envvar=True, default=False,
              show_default=True, help="One log line per request; off by default: it doubles what a cached GET "
                                      "costs, and every write is in the audit trail (GET /audit) anyway.")
@click.option("--backlog", envvar="GCS_BACKLOG", show_envvar=True, default=2048, show_default=True,
              type=click.IntRange(64, 65535), help="Connections the kernel queues before they are accepted.")
@click.option("--ssl-certfile", type=click.Path(dir_okay=False, exists=True), default=None,
              help="PEM certificate (chain) to serve HTTPS with; needs --ssl-keyfile.")
@click.option("--ssl-keyfile", type=click.Path(dir_okay=False, exists=True), default=None,
              help="PEM private key of --ssl-certfile.")
@click.option("--accept-exposure-risk", is_flag=True,
              help="Bind beyond loopback without TLS or without a credential: anyone who reaches the port "
                   "reads the traffic or commands the vehicles. Off by default.")
def serve(host: str, port: int, db_url: str | None, data_dir: str | None, plan_executor: str | None,
          log_level: str, http_impl: str = "httptools", access_log: bool = False, backlog: int = 2048,
          ssl_certfile: str | None = None, ssl_keyfile: str | None = None,
          accept_exposure_risk: bool = False) -> None:
    """Serve the REST API (/api/v1, OpenAPI at /docs) until Ctrl-C.

    Writes need a credential of their scope: GCS_API_TOKEN (every scope) or one made with
    'gcs credentials create' (clients send 'Authorization: Bearer <token>').

    The service binds to 127.0.0.1 by default. Binding beyond loopback needs TLS
    (--ssl-certfile and --ssl-keyfile) and a credential (GCS_API_TOKEN or one in the
    database), or --accept-exposure-risk; reads then need a credential too.
    """
    import uvicorn
    from pydantic import ValidationError

    from gcs.api.main import create_app
    from gcs.settings import load_settings

    overrides: dict[str, object] = {"host": host, "port": port}
    if db_url is not None:
        overrides["db_url"] = db_url
    if data_dir is not None:
        overrides["data_dir"] = data_dir
    if plan_executor is not None:
        overrides["plan_executor"] = plan_executor
    try:
        settings = load_settings(**overrides)
    except ValidationError as exc:
        raise click.ClickException(f"invalid settings: {exc}") from None
    if (ssl_certfile is None) != (ssl_keyfile is None):
        raise click.BadParameter("--ssl-certfile and --ssl-keyfile go together: give both or neither",
                                 param_hint="--ssl-certfile")
    if ssl_certfile is not None:
        _check_tls(ssl_certfile, str(ssl_keyfile))
    revision = _prepare_database(settings.db_url)
    click.echo(f"database {_shown(settings.db_url)} at schema revision {revision}", err=True)
    refusal = exposure_refusal(settings.host, tls=ssl_certfile is not None,
                               credentials=settings.token is not None or _has_credentials(settings.db_url))
    if refusal is not None:
        if not accept_exposure_risk:
            raise click.ClickException(f"{refusal}; or pass --accept-exposure-risk")
        click.echo(f"warning: {refusal} (--accept-exposure-risk)", err=True)
    # Keep idle connections longer than clients do (httpx and browsers drop theirs after 5 s or
    # more): with uvicorn's default of 5 s, a client reusing a connection as the server closes it
    # gets a reset (seen in benchmarks/bench_load.py as ReadError).
    # httptools parses a request in a few microseconds where h11 takes a few hundred: a burst of
    # 200 GETs on new connections is mostly parsing and connection set-up (docs/replicas.md#bursts-of-reads).
    uvicorn.run(create_app(settings), host=host, port=port, log_level=log_level, timeout_keep_alive=75,
                http=http_impl, access_log=access_log, backlog=backlog,
                ssl_certfile=ssl_certfile, ssl_keyfile=ssl_keyfile)


def exposure_refusal(host: str, *, tls: bool, credentials: bool) -> str | None:
    """Why binding ``host`` is refused (None when it is loopback, or beyond it with TLS and a credential)."""
    from gcs.settings import is_loopback

    if is_loopback(host):
        return None
    missing = [what for what, ok in (("TLS (--ssl-certfile and --ssl-keyfile)", tls),
                                     ("a credential (GCS_API_TOKEN or 'gcs credentials create')", credentials))
               if not ok]
    if not missing:
        return None
    return f"binding {host} exposes the service beyond this machine: it needs {' and '.join(missing)}"


def _check_tls(certfile: str, keyfile: str) -> None:
    """Load the pair as uvicorn will, so a bad file is a clear message, not a traceback at start-up."""
    import ssl

    context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    try:
        context.load_cert_chain(certfile, keyfile)
    except (ssl.SSLError, OSError) as exc:
        raise click.BadParameter(f"cannot use {certfile} with {keyfile} for TLS: {exc}",
                                 param_hint="--ssl-certfile") from None


def _has_credentials(url: str) -> bool:
    """True when the database holds a credential that is not revoked."""
    from sqlalchemy import func, select

    from gcs.db.engine import make_engine
    from gcs.db.models import Credential

    engine = make_engine(url)
    try:
        with engine.connect() as conn:
            count = conn.execute(select(func.count()).select_from(Credential)
                                 .where(Credential.revoked_at.is_(None))).scalar_one()
        return bool(count)
    finally:
        engine.dispose()


def _shown(url: str) -> str:
    from sqlalchemy.engine import make_url

    try:
        return make_url(url).render_as_string(hide_password=True)
    except Exception:  # a malformed URL is reported by check_database_url; show it as given
        return url


def _prepare_database(url: str) -> str:
    """Check the driver, reach the database and migrate it (the lifespan's upgrade is then a
    no-op): a clear message instead of a traceback when any of that fails."""
    from sqlalchemy.exc import SQLAlchemyError

    from gcs.db import migrate
    from gcs.db.engine import DatabaseConfigError, make_engine

    try:
        engine = make_engine(url)
    except DatabaseConfigError as exc:
        raise click.ClickException(str(exc)) from None
    try:
        return migrate.upgrade(engine)
    except SQLAlchemyError as exc:
        reason = str(getattr(exc, "orig", None) or exc).strip().splitlines()[0]
        raise click.ClickException(f"cannot open the database {_shown(url)}: {reason}") from None
    except RuntimeError as exc:
        raise click.ClickException(f"database {_shown(url)}: {exc}") from None
    finally:
        engine.dispose()
