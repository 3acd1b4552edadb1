"""Answer repeated GETs of the hot read routes from memory, exactly as the route would.

Without it, a burst of 200 concurrent ``GET /missions/1`` runs the route 200 times: a
database session, an ORM load and a pydantic validation each, 1.5-2.5 ms of the
service's CPU apiece. This ASGI middleware keeps each route's last ``200`` response
(status, headers, body) with the *version* of what it was built from, and answers a
request whose version is unchanged without running the route:

- database rows: the generation of each table the view reads (:mod:`gcs.db.changes`),
  raised after every commit that writes the table, by any part of the service;
- live state: for vehicle views, each vehicle's ``(connected, flavor, flight_id)``
  from the vehicle processes' snapshots.

The version is read *before* the route runs, so a write that commits while the route
reads makes the stored answer stale at once: an answer is never older than the last
commit the request could have seen. Concurrent misses of one route wait for the first
one's answer instead of each running the route. ``Settings.read_cache_ttl_s`` bounds
an entry's age (a safety net only; 0 switches the cache off). Requests with a query
string, other methods and errors always go to the route (``/health`` keeps its 503
too: it is reused for ``Settings.health_cache_s`` in any case).
(docs/api.md#read-cache)
"""

from __future__ import annotations

import asyncio
import math
import re
import time
from collections import OrderedDict
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send

Version = Callable[[Any, re.Match[str]], Hashable]


@dataclass(frozen=True)
class CachedRoute:
    pattern: re.Pattern[str]
    version: Version
    statuses: frozenset[int] = frozenset({200})  # the answers that may be kept


@dataclass(frozen=True)
class _Answer:
    version: Hashable
    at: float
    start: Message
    body: bytes


def tables(*names: str) -> Version:
    """The version of a view built from these tables only."""
    return lambda services, _match: services.generations.of(*names)


def tables_and_vehicles(*names: str) -> Version:
    """The version of a view built from these tables and the vehicles' live link state."""
    return lambda services, _match: (services.generations.of(*names), services.fleet.view_key())


def health_period(services: Any, _match: re.Match[str]) -> Hashable:
    """``/health`` is reused for ``Settings.health_cache_s`` anyway (its checks run once per period)."""
    period = services.settings.health_cache_s
    return object() if period <= 0 else math.floor(time.monotonic() / period)


def hot_routes(api: str) -> list[CachedRoute]:
    """The read routes whose answer depends only on the tables (and live state) named."""
    prefix = re.escape(api)
    missions = tables("missions", "plans")
    table = [
        (r"/missions", missions), (r"/missions/\d+", missions),
        (r"/flights", tables("flights")), (r"/flights/\d+", tables("flights", "replans")),
        (r"/jobs/\d+", tables("jobs")), (r"/plans/\d+", tables("plans")),
        (r"/vehicles", tables_and_vehicles("vehicles")), (r"/vehicles/\d+", tables_and_vehicles("vehicles")),
    ]
    routes = [CachedRoute(re.compile(prefix + path + r"/?"), version) for path, version in table]
    return [*routes, CachedRoute(re.compile(prefix + r"/health/?"), health_period, frozenset({200, 503}))]


class ReadCache:
    """The middleware (``app.add_middleware(ReadCache, routes=..., ttl_s=...)``)."""

    def __init__(self, app: ASGIApp, *, routes: list[CachedRoute], ttl_s: Callable[[Any], float],
                 max_entries: int = 1024, max_body_bytes: int = 1 << 20) -> None:
        self.app = app
        self.routes = routes
        self.ttl_s = ttl_s
        self.max_entries, self.max_body_bytes = max_entries, max_body_bytes
        self._answers: OrderedDict[str, _Answer] = OrderedDict()
        self._pending: dict[tuple[str, Hashable], asyncio.Future[_Answer | None]] = {}
        self.hits = self.misses = 0

    def stats(self) -> dict[str, int]:
        return {"entries": len(self._answers), "hits": self.hits, "misses": self.misses}

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] != "GET" or scope.get("query_string"):
            await self.app(scope, receive, send)
            return
        path: str = scope["path"]
        route = next((r for r in self.routes if r.pattern.fullmatch(path)), None)
        services = getattr(scope["app"].state, "services", None) if "app" in scope else None
        ttl = self.ttl_s(services) if route is not None and services is not None else 0.0
        if route is None or ttl <= 0:
            await self.app(scope, receive, send)
            return
        match = route.pattern.fullmatch(path)
        assert match is not None
        version = route.version(services, match)
        answer = self._answers.get(path)
        if answer is not None and answer.version == version and time.monotonic() - answer.at <= ttl:
            self.hits += 1
            self._answers.move_to_end(path)
            await self._replay(answer, send)
            return
        pending = self._pending.get((path, version))
        if pending is not None:
            answer = await asyncio.shield(pending)
            if answer is not None:
                self.hits += 1
                await self._replay(answer, send)
                return
            await self.app(scope, receive, send)
            return
        self.misses += 1
        future: asyncio.Future[_Answer | None] = asyncio.get_running_loop().create_future()
        self._pending[(path, version)] = future
        answer = None
        try:
            answer = await self._run(scope, receive, send, version, route.statuses)
        finally:
            del self._pending[(path, version)]
            future.set_result(answer)
        if answer is not None:
            self._answers[path] = answer
            self._answers.move_to_end(path)
            while len(self._answers) > self.max_entries:
                self._answers.popitem(last=False)

    async def _run(self, scope: Scope, receive: Receive, send: Send, version: Hashable,
                   statuses: frozenset[int]) -> _Answer | None:
        """Run the route, passing its messages on as they come; its answer if it can be kept."""
        start: Message | None = None
        chunks: list[bytes] = []
        size = 0
        keep = True

        async def capture(message: Message) -> None:
            nonlocal start, size, keep
            if message["type"] == "http.response.start":
                start = message
                keep = message["status"] in statuses
            elif message["type"] == "http.response.body" and keep:
                body = message.get("body", b"")
                size += len(body)
                keep = size <= self.max_body_bytes
                if keep:
                    chunks.append(body)
            await send(message)

        at = time.monotonic()
        await self.app(scope, receive, capture)
        if start is None or not keep:
            return None
        return _Answer(version=version, at=at, start=start, body=b"".join(chunks))

    @staticmethod
    async def _replay(answer: _Answer, send: Send) -> None:
        await send(dict(answer.start))
        await send({"type": "http.response.body", "body": answer.body, "more_body": False})
