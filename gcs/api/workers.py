"""The parent side of one planning worker: a process of its own (or, for tests, a thread),
or a slot on a Dask cluster (:class:`DaskPlanWorker`, with ``GCS_DASK_SCHEDULER``).

A :class:`PlanWorker` runs one job at a time and owns its own cancel flag, so one
job can be cancelled without touching the others. A process worker that does not
stop within ``CANCEL_GRACE_S`` of being asked (the planner checks its flag between
function evaluations, but not while it builds a problem), that runs past its job's
wall-time limit, or whose resident memory grows above its limit, is terminated; a
fresh process replaces it.
"""

from __future__ import annotations

import asyncio
import contextlib
import multiprocessing
import os
import threading
import time
import uuid
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal, Protocol

from gcs.api import planning

if TYPE_CHECKING:
    from gcs.cluster import DaskBridge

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


class Executor(Protocol):
    """What a job lane needs of a worker: :class:`PlanWorker` (a local process or thread) or
    :class:`DaskPlanWorker` (a slot on a Dask cluster)."""

    name: str
    cancel_flag: Any

    @property
    def pid(self) -> int | None: ...

    def alive(self) -> bool: ...

    def warm(self) -> None: ...

    def cancel(self) -> None: ...

    def run(self, job_id: int, mission: dict[str, Any], *, limit_s: float,
            memory_max_mb: float | None = None) -> Outcome: ...

    def close(self) -> None: ...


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
                return Outcome("done", planning.plan_job(job_id, mission, self.cancel_flag,
                                                          progress_to=self._progress, stop=self._stop))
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
            args=(child_end, self._progress, self._stop, self.cancel_flag, os.getpid()),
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


MAX_ATTEMPTS = 2  # a job whose Dask worker dies is run once more elsewhere, never a third time
_KILL_TIMEOUT_S = 5.0


class DaskPlanWorker:
    """One job slot on a Dask cluster, with the same behaviour as a local process worker.

    ``run`` submits :func:`gcs.cluster.plan_task` through the service's one client and
    supervises it from the client's event loop: progress events go to the runner's
    progress queue; a cancel (or the service's stop) sets the job's flag on every worker
    (the planner stops between function evaluations), and a job that has not stopped
    ``CANCEL_GRACE_S`` later, or runs past its wall-time limit, is dropped from the cluster
    and its worker process ended (its nanny starts a fresh one), as a local process is
    terminated. The memory cap is watched on the worker. A worker that dies mid-job: the scheduler runs the job
    once more on another worker (``distributed.scheduler.allowed-failures``, set it to 1);
    at a third start, or when the scheduler gives up (``KilledWorker``), the job fails
    naming the workers that died. Only this slot records the result, once.
    """

    def __init__(self, bridge: DaskBridge, *, progress: Any, stop: Any, name: str) -> None:
        self._bridge = bridge
        self._progress = progress
        self._stop = stop
        self.name = name
        self.cancel_flag = threading.Event()
        self._restarts: set[asyncio.Task[Any]] = set()
        self._running_on: tuple[str, int] | None = None

    @property
    def pid(self) -> int | None:
        """Process id of the Dask worker running this slot's job (on its own machine), if any."""
        return self._running_on[1] if self._running_on is not None else None

    @property
    def worker_address(self) -> str | None:
        return self._running_on[0] if self._running_on is not None else None

    def alive(self) -> bool:
        return bool(self._bridge.client.status == "running")

    def warm(self) -> None:
        pass

    def cancel(self) -> None:
        self.cancel_flag.set()

    def close(self) -> None:
        pass

    def run(self, job_id: int, mission: dict[str, Any], *, limit_s: float,
            memory_max_mb: float | None = None) -> Outcome:
        try:
            return self._bridge.call(lambda: self._supervise(job_id, mission, limit_s, memory_max_mb))
        except RuntimeError as exc:
            return Outcome("died", message=f"the Dask client is gone: {exc}")

    async def _supervise(self, job_id: int, mission: dict[str, Any], limit_s: float,
                         memory_max_mb: float | None) -> Outcome:
        from distributed import KilledWorker

        from gcs.cluster import plan_task, stop_job

        client = self._bridge.client
        starts: list[str] = []
        memory: list[str] = []
        started: list[float] = []

        def on_event(msg: dict[str, Any]) -> None:
            event = msg.get("event")
            if event == "start":
                starts.append(str(msg.get("worker")))
                self._running_on = (starts[-1], int(msg.get("pid", 0)))
                started[:] = [time.monotonic()]
                if len(starts) > 1:
                    self._progress.put_nowait((job_id, 0.0, f"retried on Dask worker {starts[-1]}: worker "
                                                            f"{starts[-2]} died during the job"))
            elif event == "progress":
                self._progress.put_nowait((job_id, float(msg.get("fraction", 0.0)), str(msg.get("message", ""))))
            elif event == "memory":
                memory.append(str(msg.get("message")))

        key = f"gcs-plan-{job_id}-{uuid.uuid4().hex}"
        self._bridge.listen(key, on_event)
        future = client.submit(plan_task, job_id, mission, memory_max_mb, key, pure=False, retries=0, key=key)
        try:
            asked_at: float | None = None
            while not future.done():
                now = time.monotonic()
                if len(starts) > MAX_ATTEMPTS:
                    await self._drop(future, starts)
                    return Outcome("died", message=f"the Dask workers running it died twice ({', '.join(starts[:-1])}): "
                                                   "not retried again")
                stopping = self.cancel_flag.is_set() or self._stop.is_set()
                if stopping or memory:
                    if asked_at is None:
                        asked_at = now
                        with contextlib.suppress(Exception):  # a frozen worker never answers: do not wait for it
                            await asyncio.wait_for(client.run(stop_job, key, on_error="ignore"), CANCEL_GRACE_S)
                    elif now - asked_at > CANCEL_GRACE_S:
                        await self._drop(future, starts)
                        if memory and not stopping:
                            return Outcome("memory", message=memory[0])
                        return Outcome("cancelled" if self.cancel_flag.is_set() else "stopped",
                                       message="the job was dropped from the Dask cluster and its worker process killed")
                elif started and now - started[0] > limit_s:
                    await self._drop(future, starts)
                    return Outcome("overrun", message=f"stopped after {limit_s:.0f} s of wall time")
                await asyncio.sleep(_POLL_S)
            try:
                tag, payload = await future
            except KilledWorker as exc:
                return Outcome("died", message=f"the Dask worker running it died, and again on the retry ({exc})")
            except asyncio.CancelledError:
                return Outcome("died", message="the Dask scheduler dropped the job")
            except Exception as exc:  # noqa: BLE001 - recorded as the job's failure
                return Outcome("error", message=f"{type(exc).__name__}: {exc}")
            if tag == "done":
                note = f"retried once: Dask worker {starts[0]} died during the job" if len(starts) > 1 else ""
                return Outcome("done", payload, message=note)
            if tag == "memory":
                return Outcome("memory", message=str(payload))
            return Outcome("error", message=str(payload))
        finally:
            self._running_on = None
            self._bridge.forget(key)
            future.release()

    async def _drop(self, future: Any, starts: list[str]) -> None:
        """Forget the task on the cluster and end the worker process that runs it (its nanny
        starts a fresh one), as a local planning process is terminated."""
        from gcs.cluster import kill_worker_process

        client = self._bridge.client
        with contextlib.suppress(Exception):
            await client.cancel(future, force=True)
        if not starts:
            return
        try:
            await asyncio.wait_for(client.run(kill_worker_process, workers=[starts[-1]], nanny=True), _KILL_TIMEOUT_S)
        except Exception:  # noqa: BLE001 - no nanny answering: ask the scheduler to restart the worker
            task = asyncio.ensure_future(_restart(client, starts[-1]))
            self._restarts.add(task)
            task.add_done_callback(self._restarts.discard)


async def _restart(client: Any, address: str) -> None:
    with contextlib.suppress(Exception):
        await client.restart_workers([address], raise_for_error=False)
