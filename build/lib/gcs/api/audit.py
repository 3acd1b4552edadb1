"""The audit trail: every write request (POST, PUT, PATCH, DELETE under the API) is one committed
row of ``audit``, written before its answer is sent: when, which credential, the route, the
ids in its path and what it made (its ``Location``), and the status code. Refused requests (401, 403, 422, ...) are recorded too.
A request forwarded to the replica that holds its vehicle (:mod:`gcs.api.forward`) is recorded once, by
that replica, which checked its credential. What a signed vehicle link refuses is in the same
table, as rows of method ``MAVLINK`` (:mod:`gcs.api.fleet.refusals`)."""

from __future__ import annotations

import logging
from typing import Any

import anyio
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from gcs.api.auth import Principal
from gcs.db.models import AuditEntry

log = logging.getLogger(__name__)

READ_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})


class AuditTrail:
    """ASGI middleware writing one ``audit`` row per write request under ``prefix``."""

    def __init__(self, app: ASGIApp, *, prefix: str) -> None:
        self.app = app
        self.prefix = prefix

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if (scope["type"] != "http" or scope["method"] in READ_METHODS
                or not scope["path"].startswith(self.prefix)):
            await self.app(scope, receive, send)
            return
        recorded = False

        async def recording_send(message: Message) -> None:
            nonlocal recorded
            if message["type"] == "http.response.start" and not recorded:
                recorded = True
                if any(k == b"x-gcs-served-by" for k, _ in message.get("headers") or []):
                    await send(message)  # answered (and recorded) by the replica it was forwarded to
                    return
                location = dict(message.get("headers") or []).get(b"location", b"").decode("latin-1")
                await anyio.to_thread.run_sync(self._record, scope, int(message["status"]), location)
            await send(message)

        try:
            await self.app(scope, receive, recording_send)
        except Exception:
            if not recorded:
                await anyio.to_thread.run_sync(self._record, scope, 500)
            raise

    def _record(self, scope: Scope, status: int, location: str = "") -> None:
        state: dict[str, Any] = scope.get("state") or {}
        principal: Principal | None = state.get("principal")
        template = getattr(scope.get("route"), "path", None)
        if template is None:  # no route matched (404, 405): the path as asked
            template = scope["path"]
        elif not template.startswith(self.prefix):  # a route of a router included under the prefix
            template = self.prefix + template
        targets: dict[str, Any] = {k: int(v) if isinstance(v, str) and v.isascii() and v.isdigit() and len(v) < 12 else v
                                   for k, v in (scope.get("path_params") or {}).items()}
        if location:  # what the request made (a mission, a job, a flight)
            targets["created"] = location[:500]
        row = AuditEntry(
            credential_id=principal.id if principal else None,
            credential_name=principal.name if principal else None,
            method=scope["method"],
            route=template[:200],
            path=scope["path"][:500],
            targets=targets,
            status=status,
        )
        try:
            with scope["app"].state.services.sessions() as session:
                session.add(row)
                session.commit()
        except Exception:  # the request was answered; a lost row is logged, never silent
            log.exception("audit row of %s %s (status %d) not written", row.method, row.path, status)
