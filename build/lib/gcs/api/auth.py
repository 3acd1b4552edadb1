"""Scoped credentials: tokens, their hashes, and who a request is.

A token is ``gcs_`` + 43 URL-safe characters (32 random bytes); only its sha256 is stored
(``credentials.token_hash``). ``GCS_API_TOKEN``, when set, is the operator's credential with
every scope. Scopes: ``read`` (GETs, the console, the websocket), ``camera`` (scans),
``plan`` (missions, plans, jobs), ``pilot`` (vehicles, flights, commands), ``admin``
(credentials, the audit trail).
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
from dataclasses import dataclass
from typing import Literal

from sqlalchemy import select
from sqlalchemy.orm import Session

from gcs.db.models import Credential, utcnow

Scope = Literal["read", "camera", "plan", "pilot", "admin"]
SCOPES: tuple[Scope, ...] = ("read", "camera", "plan", "pilot", "admin")
TOKEN_PREFIX = "gcs_"
MAX_TOKEN_CHARS = 256  # a longer Authorization value is refused before anything is looked up


@dataclass(frozen=True)
class Principal:
    """Who sent a request: a stored credential (``id``) or the operator token (``id`` None)."""

    id: int | None
    name: str
    scopes: frozenset[str]
    mission_id: int | None = None


OPERATOR = Principal(id=None, name="operator (GCS_API_TOKEN)", scopes=frozenset(SCOPES))


def new_token() -> str:
    """A fresh token: the prefix and 32 random bytes, URL-safe base64."""
    return TOKEN_PREFIX + secrets.token_urlsafe(32)


def token_hash(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def check_scopes(scopes: list[str]) -> list[str]:
    """The scopes, deduplicated in canonical order; ValueError naming an unknown one."""
    unknown = [s for s in scopes if s not in SCOPES]
    if unknown:
        raise ValueError(f"unknown scope {unknown[0]!r}: choose from {', '.join(SCOPES)}")
    if not scopes:
        raise ValueError(f"give at least one scope ({', '.join(SCOPES)})")
    return [s for s in SCOPES if s in scopes]


def create_credential(session: Session, *, name: str, scopes: list[str],
                      mission_id: int | None = None) -> tuple[Credential, str]:
    """Store a new credential (committed) and return it with its token, which is not kept."""
    token = new_token()
    row = Credential(name=name, token_hash=token_hash(token), scopes=check_scopes(scopes),
                     mission_id=mission_id)
    session.add(row)
    session.commit()
    return row, token


def revoke_credential(session: Session, credential_id: int) -> Credential | None:
    """Mark the credential revoked (committed; revoking twice keeps the first time)."""
    row = session.get(Credential, credential_id)
    if row is None:
        return None
    if row.revoked_at is None:
        row.revoked_at = utcnow()
        session.commit()
    return row


def lookup(session: Session, token: str, operator_token: str | None) -> Principal | None:
    """The principal a token belongs to, or None (unknown or revoked). Compared in constant time."""
    if operator_token is not None and hmac.compare_digest(token.encode(), operator_token.encode()):
        return OPERATOR
    if not token.startswith(TOKEN_PREFIX):
        return None
    digest = token_hash(token)
    row = session.scalar(select(Credential).where(Credential.token_hash == digest))
    if row is None or not hmac.compare_digest(row.token_hash, digest) or row.revoked_at is not None:
        return None
    return Principal(id=row.id, name=row.name, scopes=frozenset(row.scopes), mission_id=row.mission_id)


def any_credential(session: Session) -> bool:
    """Whether a live (unrevoked) stored credential exists."""
    return session.scalar(select(Credential.id).where(Credential.revoked_at.is_(None)).limit(1)) is not None
