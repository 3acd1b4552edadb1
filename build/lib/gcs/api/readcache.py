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

Replicas on one PostgreSQL (docs/replicas.md): another replica's commits do not raise this
process's counters, so there the version also holds the database's own counters of the
view's tables (``table_generations``, raised in each writing transaction). They are read
*after* the request arrived: concurrent requests share one read, but never one that started
before they came (:class:`SharedGenerations`), so an answer is never older than a commit
that any replica had finished when the request arrived. A burst of 200 costs two or three
such reads, not 200 routes. When the read fails the request goes to the route (which then
answers 503 if the database is down).
(docs/api.md#read-cache)
"""

from __future__ import annotations

import asyncio
import logging
import math
import re
import time
from collections import OrderedDict
from collections.abc import Callable, Hashable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send

Version = Callable[[Any, re.Match[str]], Hashable]
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CachedRoute:
    pattern: re.Pattern[str]
    version: Version
    statuses: frozenset[int] = frozenset({200})  # the answers that may be kept
    tables: tuple[str, ...] = ()  # the tables the view reads (their shared counters join the version)
    live: bool = False  # built from in-memory state only: kept per process (``/health``)


class SharedGenerations:
    """The database's table counters, read on a thread of its own; :meth:`current` returns a
    read that started after it was called (joining one queued, never one already running)."""

    def __init__(self, read: Callable[[], dict[str, int]]) -> None:
        self._read = read
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="table-generations")
        self._running: asyncio.Task[dict[str, int] | None] | None = None
        self._next: asyncio.Task[dict[str, int] | None] | None = None
        self.reads = 0

    async def current(self) -> dict[str, int] | None:
        """The counters as committed at some moment after this call; None when the read failed."""
        task = self._next
        if task is None:
            task = self._next = asyncio.get_running_loop().create_task(self._read_after(self._running))
        return await asyncio.shield(task)

    async def _read_after(self, previous: asyncio.Task[dict[str, int] | None] | None) -> dict[str, int] | None:
        if previous is not None:
            await asyncio.wait([previous])
        task = asyncio.current_task()
        if self._next is task:
            self._next = None  # from now on, arrivals wait for a read that starts after this one
        self._running = task
        try:
            self.reads += 1
            return await asyncio.get_running_loop().run_in_executor(self._executor, self._read)
        except Exception as exc:  # noqa: BLE001 - the route answers (503 when the database is down)
            log.debug("reading table_generations failed: %s", exc)
            return None
        finally:
            if self._running is task:
                self._running = None

    def close(self) -> None:
        self._executor.shutdown(wait=False, cancel_futures=True)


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
    table: list[tuple[str, Callable[..., Version], tuple[str, ...]]] = [
        (r"/missions", tables, ("missions", "plans")), (r"/missions/\d+", tables, ("missions", "plans")),
        (r"/flights", tables, ("flights",)), (r"/flights/\d+", tables, ("flights", "replans")),
        (r"/jobs/\d+", tables, ("jobs",)), (r"/plans/\d+", tables, ("plans",)),
        (r"/vehicles", tables_and_vehicles, ("vehicles",)), (r"/vehicles/\d+", tables_and_vehicles, ("vehicles",)),
    ]
    routes = [CachedRoute(re.compile(prefix + path + r"/?"), make(*names), tables=names)
              for path, make, names in table]
    return [*routes, CachedRoute(re.compile(prefix + r"/health/?"), health_period, frozenset({200, 503}),
                                 live=True)]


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
        shared: SharedGenerations | None = getattr(services, "shared_generations", None)
        if shared is not None and not route.live:
            counters = await shared.current()
            if counters is None:
                await self.app(scope, receive, send)
                return
            version = (version, tuple(counters.get(t, 0) for t in ("*", *route.tables)))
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
