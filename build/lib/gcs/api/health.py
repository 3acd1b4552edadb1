"""``/health``: a registry of named checks, each answering for its part of the service.

A check is a callable with no arguments that returns a JSON-able dict whose
``"status"`` is ``"ok"`` when that part is healthy and otherwise says what is wrong
(other keys are free: counts, latencies, per-vehicle details)::

    services.health.register("plan_workers", runner.health)            # degraded when not ok
    services.health.register("database", probe.check, critical=True)    # 503 when not ok

Checks run on a small thread pool of their own (never the API's, which a load burst
may fill), each with its timeout; one that raises or overruns reports that as its
status. The report's ``status`` is ``ok`` (every check ok), ``degraded`` (a non-critical
check not ok) or ``unavailable`` (a critical one not ok: ``/health`` answers 503).
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Literal

from sqlalchemy import Engine, create_engine, text
from sqlalchemy.engine import make_url

HealthCheck = Callable[[], dict[str, Any]]
HealthStatus = Literal["ok", "degraded", "unavailable"]
Report = tuple[HealthStatus, dict[str, dict[str, Any]]]  # (status, {check name: its part})


@dataclass(frozen=True)
class _Entry:
    check: HealthCheck
    critical: bool
    timeout_s: float


class HealthRegistry:
    """Named health checks; :meth:`report` runs them all concurrently."""

    def __init__(self, *, workers: int = 4) -> None:
        self._entries: dict[str, _Entry] = {}
        self._lock = threading.Lock()
        self._executor = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="health")
        self._last: tuple[float, Report] | None = None
        self._running: asyncio.Future[Report] | None = None
        self._answer: tuple[object, Any] | None = None

    def register(self, name: str, check: HealthCheck, *, critical: bool = False,
                 timeout_s: float = 1.0) -> None:
        """Add (or replace) the check ``name``; ``critical`` checks turn ``/health`` into a 503."""
        with self._lock:
            self._entries[name] = _Entry(check, critical, timeout_s)

    def names(self) -> list[str]:
        with self._lock:
            return list(self._entries)

    async def report(self, *, max_age_s: float = 0.0) -> Report:
        """``(status, {name: part})`` with ``status`` ok, degraded or unavailable.

        A report made less than ``max_age_s`` ago is answered again, and callers that arrive
        while the checks run share that run: a burst of ``/health`` runs them once.
        """
        last = self._last
        if last is not None and time.monotonic() - last[0] <= max_age_s:
            return last[1]
        if self._running is None or self._running.done():
            self._running = asyncio.ensure_future(self._report_now())
        return await asyncio.shield(self._running)

    async def answer(self, build: Callable[[HealthStatus, dict[str, dict[str, Any]]], Any], *,
                     max_age_s: float = 0.0) -> Any:
        """``build(status, checks)`` of :meth:`report`, built once per report (an HTTP body, say)."""
        report = await self.report(max_age_s=max_age_s)
        memo = self._answer
        if memo is None or memo[0] is not report:
            memo = (report, build(*report))
            self._answer = memo
        return memo[1]

    async def _report_now(self) -> Report:
        started = time.monotonic()
        result = await self._checks()
        self._last = (started, result)
        return result

    async def _checks(self) -> Report:
        with self._lock:
            entries = dict(self._entries)
        loop = asyncio.get_running_loop()
        parts = await asyncio.gather(*(self._run(loop, entry) for entry in entries.values()))
        checks = dict(zip(entries, parts, strict=True))
        failed = [name for name, part in checks.items() if part.get("status") != "ok"]
        if any(entries[name].critical for name in failed):
            return "unavailable", checks
        return ("degraded" if failed else "ok"), checks

    async def _run(self, loop: asyncio.AbstractEventLoop, entry: _Entry) -> dict[str, Any]:
        try:
            part = await asyncio.wait_for(loop.run_in_executor(self._executor, entry.check),
                                          timeout=entry.timeout_s)
        except TimeoutError:
            return {"status": f"no answer within {entry.timeout_s:g} s"}
        except Exception as exc:  # a failing check reports, it does not fail /health
            return {"status": f"check failed: {type(exc).__name__}: {exc}"}
        if not isinstance(part, dict) or "status" not in part:
            return {"status": f"check returned {part!r}, not a dict with a 'status'"}
        return part

    def close(self) -> None:
        self._executor.shutdown(wait=False, cancel_futures=True)


class DatabaseProbe:
    """A real round-trip (``SELECT 1``) on a connection of its own, outside the service's pool,
    so a saturated pool does not hide a healthy database, nor a dead one stay ``ok``."""

    def __init__(self, url: str, *, timeout_s: float) -> None:
        parsed = make_url(url)
        self.backend = parsed.get_backend_name()
        self.timeout_s = timeout_s
        connect_args: dict[str, Any] = {}
        if self.backend == "sqlite":
            connect_args = {"check_same_thread": False, "timeout": timeout_s}
        elif self.backend == "postgresql":
            connect_args = {"connect_timeout": max(1, round(timeout_s)),
                            "options": f"-c statement_timeout={int(timeout_s * 1000)}"}
        self._engine: Engine = create_engine(url, connect_args=connect_args, pool_size=1, max_overflow=0,
                                             pool_timeout=timeout_s, pool_pre_ping=False)

    def check(self) -> dict[str, Any]:
        started = time.perf_counter()
        try:
            with self._engine.connect() as conn:
                conn.execute(text("SELECT 1")).scalar_one()
        except Exception as exc:  # any failure is the answer, named
            self._engine.dispose()  # a broken connection is not reused
            reason = str(getattr(exc, "orig", None) or exc).strip().splitlines()
            return {"status": f"unavailable: {reason[0] if reason else type(exc).__name__}",
                    "backend": self.backend}
        return {"status": "ok", "backend": self.backend,
                "latency_ms": round((time.perf_counter() - started) * 1000, 2)}

    def close(self) -> None:
        self._engine.dispose()
