"""The planning seam: what runs inside a worker (process or thread) for a plan job.

The worker validates the mission dict again (it crosses a process boundary as
plain JSON), calls ``planner.planning.ladder.plan_mission`` with a progress callback and a
stop flag, and returns plain JSON data: the parent process owns the database.

Progress goes through a queue installed by :func:`init_worker` (a
``multiprocessing`` queue for the process pool, a ``queue.Queue`` for the
thread pool) as ``(job_id, fraction, message)`` tuples.
"""

from __future__ import annotations

import contextlib
import math
import os
import threading
import time
from typing import Any, Protocol

from gcs.api.processes import process_gone


class _Queue(Protocol):
    def put_nowait(self, item: tuple[int, float, str], /) -> None: ...


class _Event(Protocol):
    def is_set(self) -> bool: ...


_progress_queue: _Queue | None = None
_stop_event: _Event | None = None


def init_worker(progress_queue: _Queue, stop_event: _Event, service_pid: int | None = None) -> None:
    """Executor initializer: remember where progress goes and which flag stops planning.

    ``service_pid`` (a planning process): exit as soon as that process, the service, is gone,
    so a crashed (SIGKILLed) service does not leave a planner computing for nobody. The
    service's pid, not this process's parent: the parent is the service's forkserver, which
    outlives the service as long as this process runs (:mod:`gcs.api.processes`).
    """
    global _progress_queue, _stop_event
    _progress_queue = progress_queue
    _stop_event = stop_event
    if service_pid is not None:
        threading.Thread(target=_exit_with_service, args=(service_pid,), name="parent-watch",
                         daemon=True).start()


def _exit_with_service(service_pid: int) -> None:
    while not process_gone(service_pid):
        time.sleep(PARENT_POLL_S)
    os._exit(1)  # orphaned: the service died; nothing here to clean up


def _report(job_id: int, fraction: float, message: str, to: _Queue | None = None) -> None:
    sink = to if to is not None else _progress_queue
    if sink is not None:
        sink.put_nowait((job_id, fraction, message))


def _fraction(args: tuple[Any, ...], kwargs: dict[str, Any]) -> tuple[float, str]:
    """Read ``(fraction, message)`` from whatever the planner passes its progress callback:
    a number in [0, 1], optionally a message, or an object with ``fraction``/``message``."""
    value: Any = args[0] if args else kwargs.get("fraction", kwargs.get("progress", 0.0))
    message = str(args[1]) if len(args) > 1 else str(kwargs.get("message", ""))
    if hasattr(value, "fraction"):
        message = str(getattr(value, "message", message))
        value = value.fraction
    try:
        fraction = float(value)
    except (TypeError, ValueError):
        return 0.0, message
    if not math.isfinite(fraction):
        return 0.0, message
    return min(max(fraction, 0.0), 1.0), message


PARENT_POLL_S = 0.5  # a planning process outlives a killed service by at most this (plus its exit)

# Plan workers run at this nice value above the service's: on a 2-core machine, 20 queued plan
# jobs otherwise take a core from uvicorn and double the p99 of GETs (benchmarks/bench_load.py).
WORKER_NICENESS = 10


def worker_main(conn: Any, progress_queue: _Queue, stop_event: _Event, cancel_event: _Event,
                service_pid: int) -> None:
    """Body of one planning process: plan each ``(job_id, mission_dict)`` received on
    ``conn`` and send back ``("done", result)`` or ``("error", text)``; ``None`` ends it.

    ``cancel_event`` is this worker's own flag (set by the parent to cancel the job it
    runs); ``stop_event`` is the service-wide one (shutdown); ``service_pid`` the service
    process, whose death ends this one.
    """
    init_worker(progress_queue, stop_event, service_pid=service_pid)
    with contextlib.suppress(OSError):
        os.nice(WORKER_NICENESS)  # planning is background work: the web and the flights come first
    from planner import plan_mission  # noqa: F401  (import the planner now, not on the first job)

    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return
        if task is None:
            return
        job_id, mission_dict = task
        try:
            reply: tuple[str, Any] = ("done", plan_job(job_id, mission_dict, cancel_event))
        except Exception as exc:  # noqa: BLE001 - reported to the parent, which records it
            reply = ("error", f"{type(exc).__name__}: {exc}")
        try:
            conn.send(reply)
        except (EOFError, OSError):
            return


def plan_job(job_id: int, mission_dict: dict[str, Any], cancel: _Event | None = None,
             progress_to: _Queue | None = None, stop: _Event | None = None) -> dict[str, Any]:
    """Plan ``mission_dict`` (mission file v1); returns ``{"success", "message", "plan",
    "objective", "stopped"}`` with ``plan`` the plan file v1 dict (or None). A mission with a
    ``team`` is planned jointly (``planner.plan_team``): ``plan`` is then the team plan file
    (every vehicle's plan and the separation certificate) and ``success`` means certified
    feasible. Planning stops early when ``cancel`` or the service-wide stop flag (``stop``, else
    the one of :func:`init_worker`) is set. Progress goes to ``progress_to`` when given (a thread
    or Dask worker), else to the queue of :func:`init_worker`. A thread worker passes both: the
    module's globals belong to a planning process, and two services in one process (tests,
    replicas) would otherwise stop and report each other's jobs."""
    from planner import (
        PlanCancelled,
        parse_mission,
        plan_mission,
        plan_team,
        plan_to_dict,
        team_plan_to_dict,
    )

    _report(job_id, 0.0, "planning", progress_to)
    mission = parse_mission(mission_dict)

    def progress(*args: Any, **kwargs: Any) -> None:
        fraction, message = _fraction(args, kwargs)
        _report(job_id, fraction, message or "planning", progress_to)

    service_stop = stop if stop is not None else _stop_event

    def should_stop() -> bool:
        return (service_stop is not None and service_stop.is_set()) or (cancel is not None and cancel.is_set())

    if mission.team is not None:
        try:
            team = plan_team(mission, progress=progress, should_stop=should_stop)
        except PlanCancelled as exc:
            return {"success": False, "message": str(exc), "plan": None, "objective": None, "stopped": True}
        return {"success": bool(team.success), "message": team.message, "plan": team_plan_to_dict(team.plan),
                "objective": None if team.objective is None else float(team.objective), "stopped": should_stop()}
    result = plan_mission(mission, progress=progress, should_stop=should_stop)
    plan = getattr(result, "plan", None)
    objective = getattr(result, "objective", None)
    return {
        "success": bool(result.success) and plan is not None,
        "message": str(getattr(result, "message", "")),
        "plan": plan_to_dict(plan) if plan is not None else None,
        "objective": None if objective is None else float(objective),
        "stopped": should_stop(),
    }
