"""The plan-job executor, owned by the app's lifespan.

Planning runs in a process pool by default (``Settings.plan_executor``): numpy
releases the GIL only in parts of the planner, so a thread pool would still
steal the event loop's interpreter time (``benchmarks/bench_service.py`` measures
both). The parent keeps the database: a drain thread moves progress from the
workers into the job rows (throttled), and each future's done-callback stores the
plan and finishes the job, then calls ``on_finished(job_id)``.
"""

from __future__ import annotations

import logging
import multiprocessing
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Executor, Future, ProcessPoolExecutor, ThreadPoolExecutor
from typing import Any, Literal

from sqlalchemy import update
from sqlalchemy.orm import Session, sessionmaker

from gcs.api import planning
from gcs.api.errors import Unavailable
from gcs.db.models import Job, Plan, utcnow

log = logging.getLogger(__name__)

_PROGRESS_PERIOD_S = 0.25


class JobRunner:
    """Runs plan jobs in ``workers`` processes (or threads) and records them in the database."""

    def __init__(
        self,
        sessions: sessionmaker[Session],
        *,
        workers: int = 1,
        kind: Literal["process", "thread"] = "process",
        on_finished: Callable[[int], None] | None = None,
    ) -> None:
        self._sessions = sessions
        self._workers = workers
        self._kind = kind
        self._on_finished = on_finished
        self._executor: Executor | None = None
        self._queue: Any = None
        self._stop: Any = None
        self._drain: threading.Thread | None = None
        self._closing = threading.Event()
        self._futures: dict[int, Future[dict[str, Any]]] = {}
        self._lock = threading.Lock()

    def start(self) -> None:
        if self._kind == "process":
            ctx = multiprocessing.get_context("spawn")  # no fork of a threaded server
            self._queue, self._stop = ctx.Queue(), ctx.Event()
            self._executor = ProcessPoolExecutor(
                max_workers=self._workers, mp_context=ctx,
                initializer=planning.init_worker, initargs=(self._queue, self._stop, True),
            )
        else:
            self._queue, self._stop = queue.Queue(), threading.Event()
            self._executor = ThreadPoolExecutor(
                max_workers=self._workers, thread_name_prefix="plan",
                initializer=planning.init_worker, initargs=(self._queue, self._stop),
            )
        self._drain = threading.Thread(target=self._drain_progress, name="job-progress", daemon=True)
        self._drain.start()

    def submit(self, job_id: int, mission_dict: dict[str, Any]) -> None:
        """Queue job ``job_id`` (already committed as ``queued``) to plan ``mission_dict``."""
        if self._executor is None or self._closing.is_set():
            self._set_status(job_id, "failed", "not started: the service is shutting down")
            raise Unavailable("the service is shutting down: no new plan jobs")
        future = self._executor.submit(planning.plan_job, job_id, mission_dict)
        with self._lock:
            self._futures[job_id] = future
        future.add_done_callback(lambda f: self._finish(job_id, f))

    def active(self) -> int:
        with self._lock:
            return sum(1 for f in self._futures.values() if not f.done())

    def shutdown(self) -> None:
        """Ask running plans to stop, cancel queued ones, and wait for the workers."""
        self._closing.set()
        if self._stop is not None:
            self._stop.set()
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
        if self._drain is not None:
            self._drain.join(timeout=2.0)
        if self._kind == "process" and self._queue is not None:
            self._queue.close()
            self._queue.join_thread()

    # internals ------------------------------------------------------------------

    def _drain_progress(self) -> None:
        last_write: dict[int, float] = {}
        pending: dict[int, tuple[float, str]] = {}
        while not (self._closing.is_set() and not pending):
            try:
                job_id, fraction, message = self._queue.get(timeout=0.1)
                pending[job_id] = (fraction, message)
            except queue.Empty:
                pass
            except (EOFError, OSError):
                return
            now = time.monotonic()
            due = [j for j in pending if now - last_write.get(j, 0.0) >= _PROGRESS_PERIOD_S]
            for job in due:
                fraction, message = pending.pop(job)
                last_write[job] = now
                self._write_progress(job, fraction, message)

    def _write_progress(self, job_id: int, fraction: float, message: str) -> None:
        # Only a live job moves: a late progress message never reopens a finished one.
        with self._sessions.begin() as session:
            session.execute(
                update(Job)
                .where(Job.id == job_id, Job.status.in_(("queued", "running")))
                .values(status="running", progress=fraction, message=message, updated_at=utcnow())
            )

    def _finish(self, job_id: int, future: Future[dict[str, Any]]) -> None:
        with self._lock:
            self._futures.pop(job_id, None)
        try:
            self._record(job_id, future)
        except Exception:  # a callback must not die silently: log and mark the job failed
            log.exception("recording plan job %s failed", job_id)
            self._set_status(job_id, "failed", "internal error while storing the plan")
            return
        if self._on_finished is not None:
            try:
                self._on_finished(job_id)
            except Exception:
                log.exception("on_finished hook of job %s failed", job_id)

    def _record(self, job_id: int, future: Future[dict[str, Any]]) -> None:
        if future.cancelled():
            self._set_status(job_id, "interrupted", "cancelled: the service stopped before planning")
            return
        exc = future.exception()
        if exc is not None and self._stop is not None and self._stop.is_set():
            self._set_status(job_id, "interrupted", "stopped: the service shut down during planning")
            return
        if exc is not None:
            self._set_status(job_id, "failed", f"planner error: {type(exc).__name__}: {exc}")
            return
        out = future.result()
        if out["stopped"] and not out["success"]:
            self._set_status(job_id, "interrupted", "stopped: the service shut down during planning")
            return
        if out["plan"] is None:
            self._set_status(job_id, "failed", out["message"] or "the planner returned no plan")
            return
        with self._sessions.begin() as session:
            job = session.get(Job, job_id)
            if job is None:  # the mission (and its jobs) were deleted meanwhile
                return
            # a replan is stored as one, for its vehicle: it never becomes the mission's plan
            origin = "replan" if job.kind == "replan" else "plan"
            plan = Plan(
                mission_id=job.mission_id, job_id=job_id, planned_mission=job.request,
                body=out["plan"], objective=out["objective"], feasible=bool(out["plan"].get("feasible")),
                origin=origin, vehicle_id=(job.vehicle_id or job.fly_vehicle_id) if origin == "replan" else None,
            )
            session.add(plan)
            session.flush()
            job.plan_id = plan.id
            job.status = "succeeded" if out["success"] else "failed"
            job.progress = 1.0
            job.message = out["message"] or ("planned" if out["success"] else "no certified plan")
            job.updated_at = utcnow()

    def _set_status(self, job_id: int, status: str, message: str) -> None:
        with self._sessions.begin() as session:
            session.execute(
                update(Job).where(Job.id == job_id)
                .values(status=status, message=message, updated_at=utcnow())
            )
