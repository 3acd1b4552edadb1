"""The plan-job executor, owned by the app's lifespan.

Jobs run in two lanes, each with workers of its own: ``survey`` (plan jobs,
``Settings.plan_workers``) and ``replan`` (replan jobs, ``Settings.replan_workers``),
so a replan asked for mid-flight never waits behind a long survey plan. Each worker
is a process (``Settings.plan_executor``; numpy releases the GIL only in parts of the
planner, so threads would steal the event loop's interpreter time) with its own
cancel flag: :meth:`JobRunner.cancel` stops one job's worker within a second
(terminating it if it does not answer within 0.3 s, see :mod:`gcs.api.workers`).

Caps (:class:`JobCaps`, from the settings ``GCS_JOB_TIME_BUDGET_MAX_S`` and
``GCS_JOB_EVALUATIONS_MAX``): a job asking for more is refused with a 422 naming
the cap, never clamped; and a process worker running past twice its time budget
plus a margin, or above ``GCS_JOB_MEMORY_MAX_MB`` of resident memory, is terminated.

The parent keeps the database: a drain thread moves progress from the workers into
the job rows (throttled); a job is marked ``running`` when a worker takes it (so a
restart can tell what really ran), and its lane thread stores the plan and finishes
the job, then calls ``on_finished(job_id)``.

Replicas on one database (docs/replicas.md): a job is run by the replica that took the
request. :meth:`JobRunner.submit` records that replica in the row (``jobs.replica_id``), and a
worker claims the job with a conditional UPDATE (``queued`` -> ``running`` only for a row of
this replica still queued), so a job runs once whatever the number of replicas. A job
cancelled through another replica (its row made ``cancelled``) is noticed by the drain
thread within ``_CANCEL_POLL_S`` and its worker stopped.

With a Dask client (``dask=``, from ``GCS_DASK_SCHEDULER``), the survey lane's workers
are slots on the cluster (:class:`gcs.api.workers.DaskPlanWorker`: same cancellation,
wall-time limit, memory cap and progress); the replan lane stays on local processes, as
replans are asked for mid-flight and must not wait for a cluster. Claiming a job (the
``queued`` -> ``running`` update) is the same for both.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

from sqlalchemy import select, update
from sqlalchemy.orm import Session, sessionmaker

from gcs.api import processes
from gcs.api.errors import InvalidInput, Unavailable
from gcs.api.workers import DaskPlanWorker, Executor, Outcome, PlanWorker
from gcs.db.engine import ACTIVE_JOB_STATES, NEVER_STARTED, rows_matched
from gcs.db.models import Job, Mission, Plan, utcnow
from gcs.settings import Settings
from planner import PlannerOptions

if TYPE_CHECKING:
    from gcs.cluster import DaskBridge

log = logging.getLogger(__name__)

_PROGRESS_PERIOD_S = 0.25
_CANCEL_POLL_S = 0.5  # how often running jobs are checked for a cancel made by another replica
LANES = ("survey", "replan")
_DEFAULTS = PlannerOptions()
WALL_MARGIN_S = 60.0  # building the problem and the certificate come on top of the solver's budget


@dataclass(frozen=True)
class JobCaps:
    """Service-wide limits on what one plan job may ask for."""

    time_budget_max_s: float = 60.0
    evaluations_max: int = 20_000
    wall_margin_s: float = WALL_MARGIN_S
    memory_max_mb: float | None = 2048.0

    def errors(self, mission: dict[str, Any]) -> list[dict[str, str]]:
        """``(field, reason)`` dicts for each planner option above its cap (the mission is valid)."""
        opts = mission.get("planner") or {}
        out = []
        budget = opts.get("time_budget_s", _DEFAULTS.time_budget_s)
        if budget > self.time_budget_max_s:
            out.append({"field": "mission.planner.time_budget_s",
                        "reason": f"{budget:g} s is above the service cap GCS_JOB_TIME_BUDGET_MAX_S "
                                  f"= {self.time_budget_max_s:g} s"})
        evaluations = opts.get("max_evaluations", _DEFAULTS.max_evaluations)
        if evaluations > self.evaluations_max:
            out.append({"field": "mission.planner.max_evaluations",
                        "reason": f"{evaluations} is above the service cap GCS_JOB_EVALUATIONS_MAX "
                                  f"= {self.evaluations_max}"})
        return out

    def wall_limit_s(self, mission: dict[str, Any]) -> float:
        """How long a worker may run the job before it is terminated (the planner's fallback
        stage may take a second time budget)."""
        budget = (mission.get("planner") or {}).get("time_budget_s", _DEFAULTS.time_budget_s)
        return 2.0 * min(float(budget), self.time_budget_max_s) + self.wall_margin_s


def job_caps(settings: Settings) -> JobCaps:
    """The caps set by ``GCS_JOB_TIME_BUDGET_MAX_S`` and ``GCS_JOB_EVALUATIONS_MAX``."""
    return JobCaps(time_budget_max_s=settings.job_time_budget_max_s, evaluations_max=settings.job_evaluations_max,
                   memory_max_mb=settings.job_memory_max_mb)


@dataclass
class _Entry:
    job_id: int
    mission_id: int
    lane: str
    mission: dict[str, Any]
    limit_s: float
    worker: Executor | None = None
    cancelled: bool = False


@dataclass
class _Lane:
    name: str
    workers: list[Executor]
    pending: queue.Queue[_Entry | None]
    threads: list[threading.Thread]


class JobRunner:
    """Runs plan jobs in worker processes (or threads) and records them in the database."""

    def __init__(
        self,
        sessions: sessionmaker[Session],
        *,
        workers: int = 1,
        replan_workers: int = 1,
        kind: Literal["process", "thread"] = "process",
        caps: JobCaps | None = None,
        on_finished: Callable[[int], None] | None = None,
        replica_id: str | None = None,
        dask: DaskBridge | None = None,
    ) -> None:
        self._sessions = sessions
        self.replica_id = replica_id
        self._dask = dask
        self._sizes = {"survey": workers, "replan": replan_workers}
        self._kind = kind
        self.caps = caps or JobCaps()
        self._on_finished = on_finished
        self._lanes: dict[str, _Lane] = {}
        self._queue: Any = None
        self._stop: Any = None
        self._drain: threading.Thread | None = None
        self._closing = threading.Event()
        self._jobs: dict[int, _Entry] = {}
        self._lock = threading.Lock()

    def start(self) -> None:
        if self._kind == "process":
            ctx: Any = processes.context()  # no fork of a threaded server: forks of the preloaded forkserver
            self._queue, self._stop = ctx.Queue(), ctx.Event()
        else:
            ctx = threading
            self._queue, self._stop = queue.Queue(), threading.Event()  # passed to each job (plan_job)
        for name in LANES:
            workers = [self._executor(name, k, ctx) for k in range(self._sizes[name])]
            lane = _Lane(name, workers, queue.Queue(), [])
            for worker in workers:
                worker.warm()
                thread = threading.Thread(target=self._serve, args=(lane, worker), name=worker.name, daemon=True)
                lane.threads.append(thread)
                thread.start()
            self._lanes[name] = lane
        self._drain = threading.Thread(target=self._drain_progress, name="job-progress", daemon=True)
        self._drain.start()

    def _executor(self, lane: str, k: int, ctx: Any) -> Executor:
        """Worker ``k`` of ``lane``: a Dask slot for survey jobs when a cluster is configured,
        else a local process (or thread)."""
        if self._dask is not None and lane == "survey":
            return DaskPlanWorker(self._dask, progress=self._queue, stop=self._stop, name=f"dask-{lane}-{k}")
        return PlanWorker(kind=self._kind, ctx=ctx, progress=self._queue, stop=self._stop, name=f"plan-{lane}-{k}")

    def submit(self, job_id: int, mission_dict: dict[str, Any]) -> None:
        """Queue job ``job_id`` (already committed as ``queued``) to plan ``mission_dict``.

        A mission above the caps is refused (422 naming the cap) and its job row removed:
        a refused request leaves nothing behind. The job's ``kind`` picks the lane."""
        if not self._lanes or self._closing.is_set():
            self._set_status(job_id, "failed", "not started: the service is shutting down")
            raise Unavailable("the service is shutting down: no new plan jobs")
        errors = self.caps.errors(mission_dict)
        with self._sessions.begin() as session:
            job = session.get(Job, job_id)
            if job is None:
                return  # its mission was deleted meanwhile
            if errors:
                session.delete(job)
            else:
                job.replica_id = self.replica_id  # this replica's runner runs it (and only it)
            lane, mission_id = ("replan" if job.kind == "replan" else "survey"), job.mission_id
        if errors:
            message = "; ".join(f"{e['field']}: {e['reason']}" for e in errors)
            raise InvalidInput(f"plan job refused: {message}", errors=errors)
        entry = _Entry(job_id, mission_id, lane, mission_dict, self.caps.wall_limit_s(mission_dict))
        with self._lock:
            self._jobs[job_id] = entry
        self._lanes[lane].pending.put(entry)

    def cancel(self, job_id: int) -> bool:
        """Cancel job ``job_id``: a queued job never starts, a running one's worker stops
        within a second. The row becomes ``cancelled`` at once; False when it had already ended."""
        with self._lock:
            entry = self._jobs.get(job_id)
            if entry is not None:
                entry.cancelled = True
                if entry.worker is not None:
                    entry.worker.cancel()
        return self._set_status(job_id, "cancelled", "cancelled on request", only_active=True)

    def cancel_mission(self, mission_id: int) -> list[int]:
        """Cancel every unfinished job of mission ``mission_id`` (call it before deleting the
        mission); returns their ids."""
        with self._sessions() as session:
            ids = set(session.scalars(
                select(Job.id).where(Job.mission_id == mission_id, Job.status.in_(ACTIVE_JOB_STATES))
            ).all())
        with self._lock:
            ids |= {e.job_id for e in self._jobs.values() if e.mission_id == mission_id}
        for job_id in sorted(ids):
            self.cancel(job_id)
        return sorted(ids)

    def active(self) -> int:
        with self._lock:
            return len(self._jobs)

    def health(self) -> dict[str, Any]:
        """``plan_workers`` for ``/health``: per lane, workers alive and jobs running/queued."""
        with self._lock:
            entries = list(self._jobs.values())
        lanes = {}
        for name, lane in self._lanes.items():
            mine = [e for e in entries if e.lane == name]
            running = sum(1 for e in mine if e.worker is not None)
            lanes[name] = {
                "workers": len(lane.workers),
                "alive": sum(1 for w, t in zip(lane.workers, lane.threads, strict=True) if t.is_alive() and w.alive()),
                "running": running, "queued": len(mine) - running,
            }
        ok = bool(lanes) and all(v["alive"] == v["workers"] for v in lanes.values())
        extra: dict[str, Any] = {}
        if self._dask is not None:
            extra["dask"] = {"scheduler": self._dask.address, "workers": self._dask.workers(), "lanes": ["survey"]}
            ok = ok and extra["dask"]["workers"] > 0  # queued jobs would wait for a worker
        return {"status": "ok" if ok else "degraded", "kind": self._kind, "lanes": lanes, **extra,
                "running": sum(v["running"] for v in lanes.values()),
                "queued": sum(v["queued"] for v in lanes.values())}

    def worker_pids(self) -> dict[str, list[int]]:
        """Process ids of the live planning processes, per lane (empty for thread workers)."""
        return {name: [w.pid for w in lane.workers if w.pid is not None] for name, lane in self._lanes.items()}

    def shutdown(self) -> None:
        """Stop running plans (``interrupted``), mark queued ones as never started, end the workers."""
        self._closing.set()
        if self._stop is not None:
            self._stop.set()
        for lane in self._lanes.values():
            for _ in lane.threads:
                lane.pending.put(None)
        for lane in self._lanes.values():
            for thread in lane.threads:
                thread.join(timeout=30.0)
            for worker in lane.workers:
                worker.close()
        if self._drain is not None:
            self._drain.join(timeout=2.0)
        if self._kind == "process" and self._queue is not None:
            self._queue.close()
            self._queue.join_thread()

    # internals ------------------------------------------------------------------

    def _serve(self, lane: _Lane, worker: Executor) -> None:
        """A lane thread: hand this lane's jobs, one at a time, to ``worker``."""
        while True:
            entry = lane.pending.get()
            if entry is None:
                return
            with self._lock:
                skip = entry.cancelled or self._closing.is_set()
                if not skip:
                    entry.worker = worker
                    worker.cancel_flag.clear()
            if skip or not self._mark_running(entry.job_id):
                if not entry.cancelled and self._closing.is_set():
                    self._set_status(entry.job_id, "interrupted", NEVER_STARTED, only_active=True)
                self._forget(entry)
                continue
            try:
                outcome = worker.run(entry.job_id, entry.mission, limit_s=entry.limit_s,
                                     memory_max_mb=self.caps.memory_max_mb)
            except Exception as exc:  # the lane must survive whatever one job does
                log.exception("plan job %s: worker error", entry.job_id)
                outcome = Outcome("died", message=f"{type(exc).__name__}: {exc}")
            self._finish(entry, outcome)
            self._forget(entry)
            if not self._closing.is_set():
                worker.warm()  # a terminated process is replaced now, not on the next job

    def _forget(self, entry: _Entry) -> None:
        with self._lock:
            self._jobs.pop(entry.job_id, None)

    def _mark_running(self, job_id: int) -> bool:
        """Claim the job: ``queued`` -> ``running`` for a row of this replica, one UPDATE (run once)."""
        mine = [] if self.replica_id is None else [Job.replica_id == self.replica_id]
        with self._sessions.begin() as session:
            return bool(rows_matched(
                session, update(Job).where(Job.id == job_id, Job.status == "queued", *mine)
                .values(status="running", message="planning", updated_at=utcnow())))

    def _stop_ended_elsewhere(self) -> None:
        """Stop the workers of running jobs whose row another replica ended (cancelled)."""
        with self._lock:
            running = {e.job_id: e for e in self._jobs.values() if e.worker is not None and not e.cancelled}
        if not running:
            return
        with self._sessions() as session:
            ended = session.scalars(select(Job.id).where(Job.id.in_(running),
                                                         Job.status.not_in(ACTIVE_JOB_STATES))).all()
        self._stop_entries(running, ended)

    def _stop_entries(self, running: dict[int, _Entry], ended: Any) -> None:
        """Stop the workers of ``ended`` (ids of ``running``, a snapshot taken before the query), each only
        while it still runs that job: one that ended here meanwhile has its worker on the next job."""
        with self._lock:
            for job_id in ended:
                entry = running[job_id]
                if self._jobs.get(job_id) is not entry:
                    continue  # finished and forgotten: a stop now would cancel the worker's next job
                entry.cancelled = True
                if entry.worker is not None:
                    entry.worker.cancel()

    def _drain_progress(self) -> None:
        last_write: dict[int, float] = {}
        pending: dict[int, tuple[float, str]] = {}
        polled = time.monotonic()
        while not (self._closing.is_set() and not pending):
            if self.replica_id is not None and time.monotonic() - polled >= _CANCEL_POLL_S:
                polled = time.monotonic()
                try:
                    self._stop_ended_elsewhere()
                except Exception:  # a database outage must not end the progress drain
                    log.exception("checking for jobs cancelled elsewhere failed")
            try:
                job_id, fraction, message = self._queue.get(timeout=0.1)
                pending[job_id] = (fraction, message)
            except queue.Empty:
                pass
            except (EOFError, OSError, ValueError):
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
                .where(Job.id == job_id, Job.status.in_(ACTIVE_JOB_STATES))
                .values(status="running", progress=fraction, message=message, updated_at=utcnow())
            )

    def _finish(self, entry: _Entry, outcome: Outcome) -> None:
        try:
            self._record(entry, outcome)
        except Exception:  # a lane thread must not die silently: log and mark the job failed
            log.exception("recording plan job %s failed", entry.job_id)
            self._set_status(entry.job_id, "failed", "internal error while storing the plan", only_active=True)
            return
        if self._on_finished is not None:
            try:
                self._on_finished(entry.job_id)
            except Exception:
                log.exception("on_finished hook of job %s failed", entry.job_id)

    def _record(self, entry: _Entry, outcome: Outcome) -> None:
        job_id = entry.job_id
        if entry.cancelled:  # already ``cancelled`` in the database; whatever came back is dropped
            return
        stopping = self._stop is not None and self._stop.is_set()
        if outcome.kind == "stopped" or (outcome.kind == "error" and stopping):
            self._set_status(job_id, "interrupted", "stopped: the service shut down during planning", only_active=True)
            return
        if outcome.kind == "overrun":
            self._set_status(job_id, "failed", f"planner overran its time budget: {outcome.message}",
                             only_active=True)
            return
        if outcome.kind == "memory":
            self._set_status(job_id, "failed", f"planner used too much memory: {outcome.message}",
                             only_active=True)
            return
        if outcome.kind != "done" or outcome.out is None:
            self._set_status(job_id, "failed", f"planner error: {outcome.message}", only_active=True)
            return
        out = outcome.out
        if out["stopped"] and not out["success"]:
            self._set_status(job_id, "interrupted", "stopped: the service shut down during planning", only_active=True)
            return
        if out["plan"] is None:
            self._set_status(job_id, "failed", out["message"] or "the planner returned no plan",
                             only_active=True)
            return
        with self._sessions.begin() as session:
            job = session.get(Job, job_id)
            if job is None or job.status not in ACTIVE_JOB_STATES:  # deleted, cancelled or interrupted meanwhile
                return
            team = (job.options or {}).get("team")
            if team is not None:  # a team member's replan: the rest of the team plan, every pair certified again
                out = {**out, **_spliced(session, job.mission_id, team, out)}
            # a replan is stored as one, for its vehicle: it never becomes the mission's plan
            origin = "replan" if job.kind == "replan" else "plan"
            plan = Plan(
                mission_id=job.mission_id, job_id=job_id, planned_mission=out.get("planned_mission", job.request),
                body=out["plan"], objective=out["objective"], feasible=bool(out["plan"].get("feasible")),
                origin=origin, vehicle_id=(job.vehicle_id or job.fly_vehicle_id) if origin == "replan" else None,
            )
            session.add(plan)
            session.flush()
            job.plan_id = plan.id
            job.status = "succeeded" if out["success"] else "failed"
            job.progress = 1.0
            job.message = out["message"] or ("planned" if out["success"] else "no certified plan")
            if out["stopped"]:
                job.message = f"the service shut down during planning: best plan so far ({job.message})"
            if outcome.message:  # e.g. a Dask job retried after its worker died
                job.message = f"{job.message}; {outcome.message}"
            job.updated_at = utcnow()

    def _set_status(self, job_id: int, status: str, message: str, *, only_active: bool = False) -> bool:
        query = update(Job).where(Job.id == job_id)
        if only_active:
            query = query.where(Job.status.in_(ACTIVE_JOB_STATES))
        with self._sessions.begin() as session:
            changed = rows_matched(session, query.values(status=status, message=message, updated_at=utcnow()))
        return bool(changed)


def _spliced(session: Session, job_mission_id: int, team: dict[str, Any], out: dict[str, Any]) -> dict[str, Any]:
    """The job's result for a team member's replan (``options.team``: the team plan's id, the member,
    the team plan time ``at_s``): ``plan`` the rest of the team plan with the member's plan replaced
    (``planner.splice_member_replan``), ``success`` only when it is certified feasible, the message
    naming a pair too close; ``planned_mission`` the team mission (the member's fenced mission stays
    the job's request)."""
    from planner import PlanFile, TeamPlanFile, splice_member_replan, team_plan_to_dict

    row = session.get(Plan, int(team["plan_id"]))
    mission = session.get(Mission, job_mission_id)
    if row is None or mission is None:
        return {"success": False, "plan": {**out["plan"], "feasible": False},
                "message": f"the team plan {team['plan_id']} this replan was for is gone"}
    try:
        spliced = splice_member_replan(TeamPlanFile.model_validate(row.body), str(team["member"]),
                                       PlanFile.model_validate(out["plan"]), at_s=float(team["at_s"]))
    except ValueError as exc:
        return {"success": False, "plan": {**out["plan"], "feasible": False},
                "message": f"the replan does not fit the team plan: {exc}"}
    message = f"{spliced.message}; {team.get('note', '')}".rstrip("; ")
    if not out["success"]:
        message = f"{team['member']}'s replan is not certified ({out['message']}); {message}"
    return {"plan": team_plan_to_dict(spliced), "success": bool(out["success"]) and spliced.feasible,
            "message": message, "planned_mission": mission.body, "objective": None}
