"""The parent side of one planning worker: a process of its own (or, for tests, a thread).

A :class:`PlanWorker` runs one job at a time and owns its own cancel flag, so one
job can be cancelled without touching the others. A process worker that does not
stop within ``CANCEL_GRACE_S`` of being asked (the planner checks its flag between
function evaluations, but not while it builds a problem), that runs past its job's
wall-time limit, or whose resident memory grows above its limit, is terminated; a
fresh process replaces it.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from dataclasses import dataclass
from typing import Any, Literal

from gcs.api import planning

CANCEL_GRACE_S = 0.3  # then SIGTERM, and SIGKILL 0.1 s later
_POLL_S = 0.05
_MEMORY_PERIOD_S = 0.2
_PAGE_MB = os.sysconf("SC_PAGE_SIZE") / 2**20

OutcomeKind = Literal["done", "error", "cancelled", "overrun", "memory", "died", "stopped"]


@dataclass(frozen=True)
class Outcome:
    """How a job left its worker: ``done`` carries the planner's result dict in ``out``."""

    kind: OutcomeKind
    out: dict[str, Any] | None = None
    message: str = ""


class PlanWorker:
    """One planning worker. ``run`` blocks the calling thread (the lane's thread for this worker)."""

    def __init__(self, *, kind: Literal["process", "thread"], ctx: Any, progress: Any, stop: Any,
                 name: str) -> None:
        self._kind = kind
        self._ctx = ctx
        self._progress = progress
        self._stop = stop  # service-wide: shutdown
        self.name = name
        self.cancel_flag: Any = ctx.Event() if kind == "process" else threading.Event()
        self._proc: Any = None
        self._conn: Any = None

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None and self._proc.is_alive() else None

    def alive(self) -> bool:
        """A thread worker is always ready; a process worker is alive or starts on the next job."""
        return self._kind == "thread" or (self._proc is not None and self._proc.is_alive())

    def warm(self) -> None:
        """Start the process now (it imports the planner while the service starts up)."""
        if self._kind == "process":
            self._ensure_process()

    def cancel(self) -> None:
        self.cancel_flag.set()

    def run(self, job_id: int, mission: dict[str, Any], *, limit_s: float,
            memory_max_mb: float | None = None) -> Outcome:
        """Plan ``mission`` for job ``job_id``; process workers get at most ``limit_s`` of wall
        time and ``memory_max_mb`` of resident memory.

        The caller clears ``cancel_flag`` when it hands the job over (under its own lock,
        so a cancel that comes meanwhile is not lost)."""
        if self._kind == "thread":
            try:
                return Outcome("done", planning.plan_job(job_id, mission, self.cancel_flag))
            except Exception as exc:  # noqa: BLE001 - recorded as the job's failure
                return Outcome("error", message=f"{type(exc).__name__}: {exc}")
        return self._run_in_process(job_id, mission, limit_s, memory_max_mb)

    def close(self) -> None:
        """End the process: ask it to exit, then terminate it."""
        proc, conn = self._proc, self._conn
        self._proc = self._conn = None
        if proc is None:
            return
        try:
            conn.send(None)
        except (OSError, ValueError):
            pass
        proc.join(timeout=2.0)
        if proc.is_alive():
            _terminate(proc)
        conn.close()

    # internals ------------------------------------------------------------------

    def _ensure_process(self) -> None:
        if self._proc is not None and self._proc.is_alive():
            return
        if self._conn is not None:
            self._conn.close()
        parent_end, child_end = self._ctx.Pipe()
        self._proc = self._ctx.Process(
            target=planning.worker_main, name=self.name, daemon=True,
            args=(child_end, self._progress, self._stop, self.cancel_flag),
        )
        self._proc.start()
        child_end.close()
        self._conn = parent_end

    def _run_in_process(self, job_id: int, mission: dict[str, Any], limit_s: float,
                        memory_max_mb: float | None) -> Outcome:
        self._ensure_process()
        try:
            self._conn.send((job_id, mission))
        except (OSError, ValueError) as exc:
            self._kill()
            return Outcome("died", message=f"the planning process could not take the job: {exc}")
        started = time.monotonic()
        asked_at: float | None = None
        memory_checked = 0.0
        while True:
            if self._conn.poll(_POLL_S):
                try:
                    tag, payload = self._conn.recv()
                except (EOFError, OSError):
                    return self._died()
                if tag == "done":
                    return Outcome("done", payload)
                return Outcome("error", message=str(payload))
            if not self._proc.is_alive():
                return self._died()
            now = time.monotonic()
            if self.cancel_flag.is_set() or self._stop.is_set():
                asked_at = now if asked_at is None else asked_at
                if now - asked_at > CANCEL_GRACE_S:
                    self._kill()
                    return Outcome("cancelled" if self.cancel_flag.is_set() else "stopped",
                                   message="the planning process was terminated")
            elif now - started > limit_s:
                self._kill()
                return Outcome("overrun", message=f"stopped after {limit_s:.0f} s of wall time")
            elif memory_max_mb is not None and now - memory_checked > _MEMORY_PERIOD_S:
                memory_checked = now
                used = _resident_mb(self._proc.pid)
                if used is not None and used > memory_max_mb:
                    self._kill()
                    return Outcome("memory", message=f"stopped at {used:.0f} MB of memory, above "
                                                     f"GCS_JOB_MEMORY_MAX_MB = {memory_max_mb:g} MB")

    def _died(self) -> Outcome:
        code = self._proc.exitcode if self._proc is not None else None
        self._kill()
        reason = "out of memory?" if code == -9 else f"exit code {code}"
        return Outcome("died", message=f"the planning process died ({reason})")

    def _kill(self) -> None:
        proc, conn = self._proc, self._conn
        self._proc = self._conn = None
        if proc is not None:
            _terminate(proc)
        if conn is not None:
            conn.close()


def _resident_mb(pid: int) -> float | None:
    """Resident memory of ``pid`` in MB (Linux /proc), None where it cannot be read."""
    try:
        with open(f"/proc/{pid}/statm") as f:
            return int(f.read().split()[1]) * _PAGE_MB
    except (OSError, ValueError, IndexError):
        return None


def _terminate(proc: multiprocessing.process.BaseProcess) -> None:
    proc.terminate()
    proc.join(timeout=0.1)
    if proc.is_alive():
        proc.kill()
        proc.join(timeout=2.0)
