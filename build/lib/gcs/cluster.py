"""The Dask side of the service: what runs on a Dask worker, and the service's one client.

With ``GCS_DASK_SCHEDULER=tcp://host:8786`` the service's lifespan opens one asynchronous
:class:`distributed.Client` (:class:`DaskBridge`); the survey lane of the job runner then
hands its plan jobs to the cluster (:class:`gcs.api.workers.DaskPlanWorker`) and campaigns
fan their simulation batches out over it (:mod:`gcs.campaigns`). Without the setting
nothing here is imported and the local process pool is used, as before.

Worker side (this module must import on a Dask worker: install the project there too):

- :func:`plan_task` plans one job. Its progress, its start (which worker, which attempt)
  and a memory-cap breach go to the client as Dask events on the topic :data:`TOPIC`
  (``Worker.log_event``). Its cancel flag lives in the worker process
  (:data:`_FLAGS`), set by the client with ``Client.run(stop_job, task_key)`` on every
  worker, so a job stops between two function evaluations as in a local process. A
  watcher thread reads the worker process's resident memory; above the job's cap the job
  is stopped and fails naming ``GCS_JOB_MEMORY_MAX_MB``.
- BLAS pools are pinned to one thread for the duration of a task (``threadpoolctl``):
  the cluster's parallelism is its worker processes, and results do not depend on how
  many threads a BLAS call had.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import threading
import time
from collections.abc import Callable, Coroutine
from typing import Any

TOPIC = "gcs-jobs"
_MEMORY_PERIOD_S = 0.2
_PAGE_MB = os.sysconf("SC_PAGE_SIZE") / 2**20
_FLAG_KEEP_S = 600.0  # a stop flag for a job this worker never ran is forgotten after this

# keyed by the job's Dask task key (unique per submission: two services with their own databases
# may share a cluster, and their job ids may be the same)
_FLAGS: dict[str, tuple[threading.Event, float]] = {}
_FLAGS_LOCK = threading.Lock()


def _flag(token: str) -> threading.Event:
    now = time.monotonic()
    with _FLAGS_LOCK:
        for old in [j for j, (_, t) in _FLAGS.items() if now - t > _FLAG_KEEP_S]:
            del _FLAGS[old]
        if token not in _FLAGS:
            _FLAGS[token] = (threading.Event(), now)
        return _FLAGS[token][0]


def stop_job(token: str) -> bool:
    """Run on every worker by the client (``Client.run``): ask the job submitted as ``token``
    (its task key) to stop.

    A flag set before the job starts here is kept, so a job cancelled while it travels to
    this worker stops at once. Returns whether the job is running in this process."""
    flag = _flag(token)
    flag.set()
    with _FLAGS_LOCK:
        return _RUNNING.get(token, False)


_RUNNING: dict[str, bool] = {}


def kill_worker_process(dask_worker: Any) -> int | None:
    """Run on a worker's nanny by the client (``Client.run(..., nanny=True)``): SIGKILL the worker
    process, whose job would not stop (even a frozen one). The nanny then starts a fresh
    worker, as the service replaces a terminated planning process. Returns the pid killed."""
    import signal

    process = getattr(getattr(dask_worker, "process", None), "process", None)
    pid = getattr(process, "pid", None)
    if isinstance(pid, int) and pid > 0:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
        return pid
    return None


def _resident_mb() -> float | None:
    try:
        with open(f"/proc/{os.getpid()}/statm") as f:
            return int(f.read().split()[1]) * _PAGE_MB
    except (OSError, ValueError, IndexError):
        return None


def _emit(msg: dict[str, Any]) -> None:
    from distributed import get_worker

    with contextlib.suppress(ValueError):  # not on a worker (a test calling the task directly)
        get_worker().log_event(TOPIC, msg)


def plan_task(job_id: int, mission: dict[str, Any], memory_max_mb: float | None, token: str) -> tuple[str, Any]:
    """Plan job ``job_id`` (submitted as task ``token``) on this Dask worker: ``("done", result)`` (as
    :func:`gcs.api.planning.plan_job`), ``("memory", message)`` or ``("error", message)``."""
    from threadpoolctl import threadpool_limits

    from gcs.api import planning

    worker = _worker_address()
    _emit({"job": token, "event": "start", "worker": worker, "pid": os.getpid()})
    flag = _flag(token)
    memory: list[str] = []
    done = threading.Event()

    def watch_memory() -> None:
        while memory_max_mb is not None and not done.wait(_MEMORY_PERIOD_S):
            used = _resident_mb()
            if used is not None and used > memory_max_mb:
                memory.append(f"stopped at {used:.0f} MB of memory, above GCS_JOB_MEMORY_MAX_MB = "
                              f"{memory_max_mb:g} MB (Dask worker {worker})")
                _emit({"job": token, "event": "memory", "message": memory[0]})
                flag.set()
                return

    class _Progress:
        def put_nowait(self, item: tuple[int, float, str], /) -> None:
            _emit({"job": token, "event": "progress", "fraction": item[1], "message": item[2]})

    with _FLAGS_LOCK:
        _RUNNING[token] = True
    watcher = threading.Thread(target=watch_memory, name=f"gcs-memory-{job_id}", daemon=True)
    watcher.start()
    try:
        with threadpool_limits(limits=1):
            reply: tuple[str, Any] = ("done", planning.plan_job(job_id, mission, flag, _Progress()))
    except Exception as exc:  # noqa: BLE001 - reported to the service, which records it
        reply = ("error", f"{type(exc).__name__}: {exc}")
    finally:
        done.set()
        watcher.join(timeout=1.0)
        with _FLAGS_LOCK:
            _RUNNING.pop(token, None)
            _FLAGS.pop(token, None)
    if memory:
        return ("memory", memory[0])
    return reply


def _worker_address() -> str:
    from distributed import get_worker

    try:
        return str(get_worker().address)
    except ValueError:
        return "local"


class DaskBridge:
    """The service's one asynchronous Dask client, and a way for threads to use it.

    Built inside the lifespan (``await DaskBridge.connect(address)``); lane threads run
    coroutines on the lifespan's event loop with :meth:`call`. Job events from the workers
    (topic :data:`TOPIC`, seen by every client of the cluster) are dispatched to the handler
    registered for their task key."""

    def __init__(self, client: Any, loop: asyncio.AbstractEventLoop, address: str) -> None:
        self.client = client
        self.loop = loop
        self.address = address
        self._handlers: dict[str, Callable[[dict[str, Any]], None]] = {}
        self._lock = threading.Lock()
        client.subscribe_topic(TOPIC, self._on_event)

    @classmethod
    async def connect(cls, address: str, *, timeout_s: float = 30.0) -> DaskBridge:
        """Connect to the scheduler at ``address``; a clear error when it cannot be reached."""
        from distributed import Client

        try:
            client = await Client(address, asynchronous=True, timeout=timeout_s)
        except (OSError, TimeoutError) as exc:
            raise RuntimeError(f"GCS_DASK_SCHEDULER={address}: cannot reach the Dask scheduler ({exc})") from exc
        return cls(client, asyncio.get_running_loop(), address)

    def call(self, make: Callable[[], Coroutine[Any, Any, Any]], *, timeout_s: float | None = None) -> Any:
        """Run ``make()`` on the client's loop from another thread and wait for its result."""
        if self.loop.is_closed():
            raise RuntimeError("the Dask client's event loop is closed")
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        if running is self.loop:
            raise RuntimeError("DaskBridge.call from the client's own event loop would wait for itself")
        return asyncio.run_coroutine_threadsafe(make(), self.loop).result(timeout_s)

    def listen(self, token: str, handler: Callable[[dict[str, Any]], None]) -> None:
        """Send the events of the task submitted as ``token`` to ``handler`` (on the client's loop)."""
        with self._lock:
            self._handlers[token] = handler

    def forget(self, token: str) -> None:
        with self._lock:
            self._handlers.pop(token, None)

    def _on_event(self, event: tuple[float, Any]) -> None:
        msg = event[1] if isinstance(event, tuple) and len(event) == 2 else event
        if not isinstance(msg, dict) or "job" not in msg:
            return
        with self._lock:
            handler = self._handlers.get(str(msg["job"]))
        if handler is not None:
            handler(msg)

    def workers(self, *, timeout_s: float = 2.0) -> int:
        """Workers the scheduler knows now (asked from a thread; 0 when it cannot be reached)."""
        async def identity() -> Any:
            return await self.client.scheduler.identity(n_workers=-1)

        try:
            info = self.call(identity, timeout_s=timeout_s)
        except Exception:  # noqa: BLE001 - health: unreachable counts as none
            return 0
        return len(info.get("workers", {}))

    async def close(self) -> None:
        with contextlib.suppress(Exception):
            self.client.unsubscribe_topic(TOPIC)
        await self.client.close()
