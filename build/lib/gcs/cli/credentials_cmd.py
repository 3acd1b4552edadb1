"""``gcs credentials``: create, list and revoke the service's API credentials, on its database
(``--db``, else ``GCS_DB_URL``, else ``sqlite:///gcs.db``, as ``gcs serve`` finds it)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import click

from gcs.api.auth import SCOPES

_DB = click.option("--db", "db_url", default=None,
                   help="SQLAlchemy URL of the service's database [default: GCS_DB_URL or sqlite:///gcs.db].")


@contextmanager
def _session(db_url: str | None) -> Iterator[Any]:
    """A session on the service's database, migrated to the head (as ``gcs serve`` does)."""
    from pydantic import ValidationError
    from sqlalchemy.orm import Session

    from gcs.cli.serve_cmd import _prepare_database
    from gcs.db.engine import make_engine
    from gcs.settings import load_settings

    try:
        url = db_url or load_settings().db_url
    except ValidationError as exc:
        raise click.ClickException(f"invalid settings: {exc}") from None
    _prepare_database(url)
    engine = make_engine(url)
    try:
        with Session(engine) as session:
            yield session
    finally:
        engine.dispose()


def _audit(session: Any, command: str, credential_id: int, status: int) -> None:
    """The audit row of a credential change made here (the service writes its own)."""
    from gcs.db.models import AuditEntry

    session.add(AuditEntry(credential_id=None, credential_name="gcs credentials (command line)", method="CLI",
                           route=f"gcs credentials {command}", path=f"gcs credentials {command}",
                           targets={"credential_id": credential_id}, status=status))
    session.commit()


@click.group("credentials")
def credentials() -> None:
    """API credentials: each has scopes (read, camera, plan, pilot, admin); only a hash of its
    token is stored. GCS_API_TOKEN stays the operator's credential with every scope."""


@credentials.command("create")
@click.option("--name", required=True, help="Who or what holds it (shown in the audit trail).")
@click.option("--scope", "scopes", multiple=True, required=True, type=click.Choice(SCOPES),
              help="A scope it grants; repeat for several.")
@click.option("--mission", "mission_id", type=click.IntRange(1, 2**31 - 1), default=None,
              help="Camera credentials: post scans for this mission only.")
@_DB
def create(name: str, scopes: tuple[str, ...], mission_id: int | None, db_url: str | None) -> None:
    """Make a credential and print its token once (it cannot be shown again)."""
    from gcs.api.auth import create_credential

    if not name.strip() or len(name) > 200:
        raise click.BadParameter("give 1 to 200 characters", param_hint="--name")
    with _session(db_url) as session:
        row, token = create_credential(session, name=name, scopes=list(scopes), mission_id=mission_id)
        _audit(session, "create", row.id, 201)
        click.echo(f"credential {row.id} ({row.name}): {', '.join(row.scopes)}", err=True)
    click.echo(token)


@credentials.command("list")
@_DB
def list_credentials(db_url: str | None) -> None:
    """Every credential: id, name, scopes, mission, created, revoked (never a token)."""
    from sqlalchemy import select

    from gcs.db.models import Credential

    with _session(db_url) as session:
        for row in session.scalars(select(Credential).order_by(Credential.id)):
            mission = f" mission={row.mission_id}" if row.mission_id is not None else ""
            revoked = f" revoked={row.revoked_at:%Y-%m-%dT%H:%M:%S}" if row.revoked_at else ""
            click.echo(f"{row.id}\t{row.name}\t{','.join(row.scopes)}{mission}\t"
                       f"created={row.created_at:%Y-%m-%dT%H:%M:%S}{revoked}")


@credentials.command("revoke")
@click.argument("credential_id", type=click.IntRange(1, 2**31 - 1))
@_DB
def revoke(credential_id: int, db_url: str | None) -> None:
    """Revoke a credential: the service refuses it (401) from its next request."""
    from gcs.api.auth import revoke_credential

    with _session(db_url) as session:
        row = revoke_credential(session, credential_id)
        _audit(session, "revoke", credential_id, 404 if row is None else 200)
        if row is None:
            raise click.ClickException(f"no credential with id {credential_id}")
        click.echo(f"credential {row.id} ({row.name}) revoked")
