"""Requests for a vehicle another replica holds go to that replica (docs/replicas.md).

A vehicle's link lives in the replica that holds its lease (:mod:`gcs.api.replicas`). This
ASGI middleware sends the requests that need the link there, over HTTP to the address the
holder recorded in ``replicas``, and answers with the holder's answer (status, body,
``content-type``, ``location``, ``retry-after``); the request's own ``Authorization`` goes
along and the holder checks it. Forwarded requests carry ``x-gcs-forwarded-by`` and are never
forwarded again. The routes, and where the vehicle id comes from:

- ``POST /vehicles/{id}/commands`` and ``GET /vehicles/{id}/limits``: the path;
- ``POST /flights`` and ``POST /missions/{id}/replan``: the body's ``vehicle_id``;
- ``POST /flights/{id}/hold|abort|resume``: the flight's vehicle.

A holder that does not answer gives 503 naming it (its lease expires and another replica
takes the vehicle over within ``GCS_LEASE_S``). Without replicas (SQLite) it does nothing.
"""

from __future__ import annotations

import json
import logging
import re
from typing import TYPE_CHECKING, Any

import anyio
from sqlalchemy import select
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from gcs.api.schemas import MAX_ID
from gcs.db.models import Flight

if TYPE_CHECKING:
    import httpx

log = logging.getLogger(__name__)

FORWARDED = "x-gcs-forwarded-by"
FORWARD_TIMEOUT_S = 960.0  # an operator command waits for its effect (COMMAND_TIMEOUT_S) plus margin
_KEEP = ("content-type", "location", "retry-after")
_PASS = ("authorization", "content-type", "accept")


class ForwardToHolder:
    """``app.add_middleware(ForwardToHolder, prefix="/api/v1")``."""

    def __init__(self, app: ASGIApp, *, prefix: str) -> None:
        self.app = app
        p = re.escape(prefix)
        self._by_path = [(re.compile(p + r"/vehicles/(\d+)/commands/?"), "POST"),
                         (re.compile(p + r"/vehicles/(\d+)/limits/?"), "GET")]
        self._by_body = [re.compile(p + r"/flights/?"), re.compile(p + r"/missions/\d+/replan/?")]
        self._by_flight = re.compile(p + r"/flights/(\d+)/(?:hold|abort|resume)/?")
        self._client: httpx.AsyncClient | None = None
        self._limiter = anyio.CapacityLimiter(4)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        services: Any = getattr(scope["app"].state, "services", None) if "app" in scope else None
        replicas = getattr(services, "replicas", None)
        if scope["type"] != "http" or services is None or replicas is None or not replicas.shared or any(
                k.decode().lower() == FORWARDED for k, _ in scope.get("headers", [])):
            await self.app(scope, receive, send)
            return
        path, method = scope["path"], scope["method"]
        body: bytes | None = None
        vehicle_id: int | None = None
        for pattern, wanted in self._by_path:
            match = pattern.fullmatch(path)
            if match and method == wanted:
                vehicle_id = _stored_id(int(match.group(1)))
        if vehicle_id is None and method == "POST" and any(p.fullmatch(path) for p in self._by_body):
            body = await _read_body(receive)
            vehicle_id = _body_vehicle(body)
        if (vehicle_id is None and method == "POST" and (match := self._by_flight.fullmatch(path))
                and (flight_id := _stored_id(int(match.group(1)))) is not None):
            vehicle_id = await anyio.to_thread.run_sync(_flight_vehicle, services, flight_id,
                                                        limiter=self._limiter)
        holder = None
        if vehicle_id is not None and vehicle_id not in services.fleet.vehicle_ids():
            holder = await anyio.to_thread.run_sync(replicas.holder, vehicle_id, limiter=self._limiter)
        if holder is None or holder[0] == replicas.id:
            await self.app(scope, _replay(body, receive) if body is not None else receive, send)
            return
        if body is None:
            body = await _read_body(receive)
        await self._forward(scope, send, body, holder, replicas.id, vehicle_id)

    async def _forward(self, scope: Scope, send: Send, body: bytes, holder: tuple[str, str | None],
                       me: str, vehicle_id: int | None) -> None:
        replica, address = holder
        if address is None:
            await _error(send, 503, f"vehicle {vehicle_id} is held by replica {replica}, whose address is not "
                                    "known yet; retry in a moment", retry_after=1)
            return
        # imported on use: only a replica that forwards needs it (with its command line's rich and pygments,
        # 0.15 s at import, which every service start would pay)
        import httpx

        if self._client is None:
            self._client = httpx.AsyncClient(timeout=FORWARD_TIMEOUT_S)
        headers = {k.decode(): v.decode() for k, v in scope.get("headers", []) if k.decode().lower() in _PASS}
        headers[FORWARDED] = me
        query = scope.get("query_string", b"").decode()
        url = address + scope["path"] + (f"?{query}" if query else "")
        try:
            response = await self._client.request(scope["method"], url, content=body, headers=headers)
        except httpx.HTTPError as exc:
            log.warning("forwarding %s %s to replica %s at %s failed: %s", scope["method"], scope["path"],
                        replica, address, exc)
            await _error(send, 503, f"vehicle {vehicle_id} is held by replica {replica} at {address}, which did "
                                    f"not answer ({type(exc).__name__}); another replica takes the vehicle over "
                                    "when its lease expires", retry_after=5)
            return
        out = [(k.encode(), v.encode()) for k, v in response.headers.items() if k.lower() in _KEEP]
        out.append((b"x-gcs-served-by", replica.encode()))
        await send({"type": "http.response.start", "status": response.status_code, "headers": out})
        await send({"type": "http.response.body", "body": response.content, "more_body": False})


async def _read_body(receive: Receive) -> bytes:
    chunks = []
    while True:
        message = await receive()
        if message["type"] != "http.request":
            break
        chunks.append(message.get("body", b""))
        if not message.get("more_body"):
            break
    return b"".join(chunks)


def _replay(body: bytes, receive: Receive) -> Receive:
    sent = False

    async def again() -> Message:
        nonlocal sent
        if not sent:
            sent = True
            return {"type": "http.request", "body": body, "more_body": False}
        return await receive()

    return again


def _body_vehicle(body: bytes) -> int | None:
    try:
        value = json.loads(body).get("vehicle_id")
    except (ValueError, AttributeError):
        return None  # the route answers 422 naming what is wrong
    return _stored_id(value) if isinstance(value, int) and not isinstance(value, bool) else None


def _stored_id(value: int) -> int | None:
    """``value`` when a row could have it as its id, else None (the route answers 404 or 422)."""
    return value if 0 < value <= MAX_ID else None


def _flight_vehicle(services: Any, flight_id: int) -> int | None:
    with services.sessions() as session:
        return session.scalar(select(Flight.vehicle_id).where(Flight.id == flight_id))


async def _error(send: Send, status: int, detail: str, *, retry_after: int) -> None:
    body = json.dumps({"detail": detail, "code": "vehicle_elsewhere"}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"retry-after", str(retry_after).encode())]})
    await send({"type": "http.response.body", "body": body, "more_body": False})
