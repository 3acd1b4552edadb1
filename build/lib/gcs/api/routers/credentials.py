"""Credentials (create, list, revoke: scope ``admin``; ``me``: any credential) and the audit trail (``admin``)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, status
from sqlalchemy import select

from gcs.api.auth import SCOPES, create_credential, revoke_credential
from gcs.api.deps import AdminScope, PageDep, SessionDep, WhoDep
from gcs.api.errors import NotFound
from gcs.api.records import page_rows
from gcs.api.schemas import (
    MAX_ID,
    AuditOut,
    AuditPage,
    CredentialCreated,
    CredentialIn,
    CredentialOut,
    CredentialPage,
    ErrorOut,
    WhoAmI,
)
from gcs.db.models import AuditEntry, Credential

router = APIRouter(tags=["credentials and audit"])

CredentialId = Annotated[int, Path(ge=1, le=MAX_ID, description="credential id")]
_ERRORS: dict[int | str, dict] = {401: {"model": ErrorOut}, 403: {"model": ErrorOut}, 404: {"model": ErrorOut},
                                  422: {"model": ErrorOut}}


def credential_out(row: Credential) -> CredentialOut:
    return CredentialOut(id=row.id, name=row.name, scopes=row.scopes, mission_id=row.mission_id,
                         created_at=row.created_at, revoked_at=row.revoked_at)


@router.post("/credentials", status_code=status.HTTP_201_CREATED, response_model=CredentialCreated,
             responses=_ERRORS)
def make_credential(_who: AdminScope, body: CredentialIn, session: SessionDep) -> CredentialCreated:
    """A new credential; its token is in this answer only (only its sha256 is stored)."""
    row, token = create_credential(session, name=body.name, scopes=list(body.scopes), mission_id=body.mission_id)
    return CredentialCreated(**credential_out(row).model_dump(), token=token)


@router.get("/credentials", response_model=CredentialPage, responses=_ERRORS)
def list_credentials(_who: AdminScope, session: SessionDep, page: PageDep) -> CredentialPage:
    """Every credential, revoked ones included, oldest first (never a token or its hash)."""
    rows, total = page_rows(session, select(Credential).order_by(Credential.id), limit=page.limit, offset=page.offset)
    return CredentialPage(items=[credential_out(r) for r in rows], total=total, limit=page.limit, offset=page.offset)


@router.get("/credentials/me", response_model=WhoAmI, responses=_ERRORS)
def whoami(who: WhoDep) -> WhoAmI:
    """The credential this request carries: its name and what it allows (any valid credential)."""
    return WhoAmI(id=who.id, name=who.name, scopes=[s for s in SCOPES if s in who.scopes],
                  mission_id=who.mission_id)


@router.delete("/credentials/{credential_id}", response_model=CredentialOut, responses=_ERRORS)
def revoke(credential_id: CredentialId, _who: AdminScope, session: SessionDep) -> CredentialOut:
    """Revoke a credential: it is refused (401) from now on; its row stays, as a record."""
    row = revoke_credential(session, credential_id)
    if row is None:
        raise NotFound(f"no credential with id {credential_id}")
    return credential_out(row)


@router.get("/audit", response_model=AuditPage, responses=_ERRORS)
def list_audit(_who: AdminScope, session: SessionDep, page: PageDep) -> AuditPage:
    """Every write request, oldest first: time, credential, route, ids, status code."""
    rows, total = page_rows(session, select(AuditEntry).order_by(AuditEntry.id), limit=page.limit,
                            offset=page.offset)
    items = [AuditOut(id=r.id, at=r.at, credential_id=r.credential_id, credential_name=r.credential_name,
                      method=r.method, route=r.route, path=r.path, targets=r.targets, status=r.status)
             for r in rows]
    return AuditPage(items=items, total=total, limit=page.limit, offset=page.offset)
