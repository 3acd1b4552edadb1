"""Plan jobs on a real Dask cluster (a LocalCluster of worker processes on 127.0.0.1).

The service is the real app (its lifespan opens the one asynchronous Dask client from
``dask_scheduler``) on a real SQLite file and, for the test marked ``both_backends``, a real
PostgreSQL. A worker is SIGKILLed mid-job: the job runs once more on the other worker, or
fails naming the deaths; it is never lost and never stored twice.
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from cluster_support import cluster_client, local_cluster
from fastapi.testclient import TestClient
from service_helpers import AUTH, alive, cpu_s, small_mission, until, wait_job

from gcs.api.main import create_app
from gcs.db.models import Plan
from gcs.settings import Settings

API = "/api/v1"
# about 2 x 2 s of planning (the budget, then the fallback stage), long enough to be killed in
MEDIUM = {"grid_points": 61, "time_samples": 121, "degree": "auto", "time_budget_s": 2, "max_evaluations": 20000}
LONG = {**MEDIUM, "time_budget_s": 30}  # the same problem, planning for up to a minute


@pytest.fixture(scope="module")
def cluster() -> Iterator[Any]:
    with local_cluster(2) as c:
        yield c


@pytest.fixture
def dask_client(settings: Settings, cluster: Any) -> Iterator[TestClient]:
    cfg = settings.model_copy(update={"dask_scheduler": cluster.scheduler_address, "plan_executor": "process"})
    with TestClient(create_app(cfg), headers=AUTH) as c:
        yield c


def runner(client: TestClient) -> Any:
    return client.app.state.services.runner


def submit(client: TestClient, mission: dict[str, Any]) -> tuple[int, int]:
    mid = client.post(f"{API}/missions", json=mission).json()["id"]
    r = client.post(f"{API}/missions/{mid}/plan")
    assert r.status_code in (200, 201, 202), r.text
    return mid, r.json()["id"]


def running_pid(client: TestClient) -> int:
    """The pid of the Dask worker process running the survey job (once it started there)."""
    pids: list[int] = []

    def started() -> bool:
        pids[:] = runner(client).worker_pids()["survey"]
        return bool(pids)

    until(started, 30, "the job started on a Dask worker")
    return pids[0]


@pytest.mark.both_backends
def test_a_plan_job_runs_on_the_cluster_and_equals_the_local_one(dask_client: TestClient, settings: Settings,
                                                                 tmp_path: Path) -> None:
    health = dask_client.get(f"{API}/health").json()
    assert health["checks"]["plan_workers"]["dask"]["workers"] == 2, health["checks"]
    mission = small_mission()
    _, jid = submit(dask_client, mission)
    job = wait_job(dask_client, jid)
    assert job["status"] == "succeeded", job
    on_cluster = dask_client.get(f"{API}/plans/{job['plan_id']}").json()
    # a service of its own, on its own database: a second service on the same SQLite file is a
    # restart of the first, which would interrupt the other's work
    local_settings = settings.model_copy(update={"plan_executor": "thread",
                                                 "db_url": f"sqlite:///{tmp_path / 'local.db'}"})
    with TestClient(create_app(local_settings), headers=AUTH) as local:
        _, jid2 = submit(local, mission)
        job2 = wait_job(local, jid2)
        assert job2["status"] == "succeeded", job2
        here = local.get(f"{API}/plans/{job2['plan_id']}").json()
    assert on_cluster["control_points_m"] == here["control_points_m"]


@pytest.mark.slow
def test_a_cancelled_job_stops_on_its_dask_worker(dask_client: TestClient) -> None:
    _, jid = submit(dask_client, small_mission(**LONG))
    pid = running_pid(dask_client)
    # progress comes back from the worker: the planner is at its first degree
    until(lambda: "degree" in dask_client.get(f"{API}/jobs/{jid}").json()["message"], 30, "progress from the worker")
    assert dask_client.post(f"{API}/jobs/{jid}/cancel").json()["status"] == "cancelled"
    until(lambda: runner(dask_client).health()["running"] == 0, 2, "the Dask slot free again")
    try:  # the planner stopped, or its worker process was ended
        c0 = cpu_s(pid)
        time.sleep(0.5)
        assert cpu_s(pid) - c0 < 0.05, "the Dask worker is still planning"
    except FileNotFoundError:
        pass
    job = dask_client.get(f"{API}/jobs/{jid}").json()
    assert job["status"] == "cancelled" and job["plan_id"] is None


def test_a_worker_killed_mid_job_the_job_is_retried_on_the_other(dask_client: TestClient) -> None:
    _, jid = submit(dask_client, small_mission(**MEDIUM))
    first = running_pid(dask_client)
    # the job's progress comes back from its worker: the planner is at its first degree
    until(lambda: "degree" in dask_client.get(f"{API}/jobs/{jid}").json()["message"], 30, "progress from the worker")
    os.kill(first, signal.SIGKILL)
    job = wait_job(dask_client, jid, timeout_s=90)
    assert job["status"] == "succeeded", job
    assert "retried once" in job["message"] and "died" in job["message"], job["message"]
    with dask_client.app.state.services.sessions() as session:
        assert session.query(Plan).filter(Plan.job_id == jid).count() == 1  # stored once


@pytest.mark.slow
def test_a_job_whose_worker_dies_twice_fails_naming_it(dask_client: TestClient) -> None:
    _, jid = submit(dask_client, small_mission(**LONG))
    first = running_pid(dask_client)
    os.kill(first, signal.SIGKILL)
    until(lambda: running_pid(dask_client) != first, 60, "the retry started on another worker")
    os.kill(running_pid(dask_client), signal.SIGKILL)
    job = wait_job(dask_client, jid, timeout_s=60)
    assert job["status"] == "failed" and "died" in job["message"], job
    assert job["plan_id"] is None


@contextmanager
def _runner_on(tmp_path, cluster: Any, caps: Any) -> Iterator[tuple[Any, Any, Any]]:
    """A job runner whose survey lane is on ``cluster``, on its own SQLite file; yields
    (runner, sessions, bridge)."""
    from cluster_support import bridge_to

    from gcs.api.jobs import JobRunner
    from gcs.db.engine import make_engine, make_session_factory
    from gcs.db.models import Base

    engine = make_engine(f"sqlite:///{tmp_path / 'gcs.db'}")
    Base.metadata.create_all(engine)
    sessions = make_session_factory(engine)
    with bridge_to(cluster.scheduler_address) as bridge:
        jobs = JobRunner(sessions, kind="thread", caps=caps, dask=bridge)
        jobs.start()
        try:
            yield jobs, sessions, bridge
        finally:
            jobs.shutdown()
            engine.dispose()


def _queue(sessions: Any, mission: dict[str, Any]) -> int:
    from gcs.db.models import Job, Mission

    with sessions.begin() as session:
        row = Mission(name="m", body=mission)
        session.add(row)
        session.flush()
        job = Job(mission_id=row.id, kind="plan", status="queued", request=mission, message="queued")
        session.add(job)
        session.flush()
        return job.id


def _job(sessions: Any, job_id: int) -> Any:
    from gcs.db.models import Job

    with sessions() as session:
        return session.get(Job, job_id)


@contextlib.contextmanager
def _frozen_worker(jobs: Any, sessions: Any, mission: dict[str, Any]) -> Iterator[tuple[int, int]]:
    """Submit ``mission``, then freeze (SIGSTOP) the worker process it started on: ``(job id, pid)``;
    the process is let go (SIGCONT) at the end, if it still exists."""
    jid = _queue(sessions, mission)
    jobs.submit(jid, mission)
    until(lambda: bool(jobs.worker_pids()["survey"]), 30, "the job started on a worker")
    (pid,) = jobs.worker_pids()["survey"]
    os.kill(pid, signal.SIGSTOP)
    try:
        yield jid, pid
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGCONT)


def test_a_dask_job_past_its_wall_time_limit_is_dropped_and_fails(tmp_path, cluster: Any) -> None:
    """A worker frozen mid-job (SIGSTOP: it cannot see its flag) is dropped at the job's wall-time
    limit, and the job fails saying so, as a local process would."""
    from gcs.api.jobs import JobCaps

    with _runner_on(tmp_path, cluster, JobCaps(wall_margin_s=1.0)) as (jobs, sessions, _):
        mission = small_mission(**{**LONG, "time_budget_s": 1})  # a 3 s wall-time limit
        with _frozen_worker(jobs, sessions, mission) as (jid, pid):
            until(lambda: jobs.health()["running"] == 0, 15, "the job dropped")
            until(lambda: not alive(pid), 5, "the frozen worker process ended (by its nanny)")
        done = _job(sessions, jid)
        assert done.status == "failed" and "stopped after 3 s of wall time" in done.message, done.message


def test_a_dask_job_above_its_memory_cap_fails_naming_the_setting(tmp_path, cluster: Any) -> None:
    """The cap is the worker process's resident memory: set 5 MB above what the leaner worker
    holds idle, the long problem (some 60 MB more) goes over it on either worker (with 30 MB, a
    worker that had already loaded the planner stayed under it on a quiet machine)."""
    from gcs.api.jobs import JobCaps

    def resident_mb() -> float:
        with open(f"/proc/{os.getpid()}/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20

    # every worker's answer: a worker the test before had frozen is restarted by its nanny, and a broadcast that
    # reaches the old one fails (CommClosedError, seen in CI); asked again until both answer
    answers: dict[str, Any] = {}
    with cluster_client(cluster) as client:
        client.wait_for_workers(2, timeout=30)

        def both_answer() -> bool:
            answers.update(client.run(resident_mb, on_error="return"))
            return sum(isinstance(v, float) for v in answers.values()) >= 2
        until(both_answer, 30, "both workers report their resident memory")
    idle = min(v for v in answers.values() if isinstance(v, float))
    cap = idle + 5.0
    with _runner_on(tmp_path, cluster, JobCaps(memory_max_mb=cap)) as (jobs, sessions, _):
        mission = small_mission(**{**LONG, "grid_points": 81, "time_samples": 201})
        jid = _queue(sessions, mission)
        jobs.submit(jid, mission)
        until(lambda: _job(sessions, jid).status not in ("queued", "running"), 90, "the job ended")
        done = _job(sessions, jid)
        assert done.status == "failed" and f"above GCS_JOB_MEMORY_MAX_MB = {cap:g} MB" in done.message, done.message


def test_the_scheduler_address_is_checked() -> None:
    from pydantic import ValidationError

    assert Settings(dask_scheduler="tcp://10.0.0.2:8786").dask_scheduler == "tcp://10.0.0.2:8786"
    assert Settings(dask_scheduler="").dask_scheduler is None  # an empty variable is unset
    with pytest.raises(ValidationError, match="tcp://host:8786"):
        Settings(dask_scheduler="10.0.0.2:8786")


@pytest.mark.slow
def test_cancelling_a_job_on_a_frozen_worker_kills_that_worker(tmp_path, cluster: Any) -> None:
    """The worker cannot see its flag (SIGSTOP): the cancel still ends the job within a second
    and the worker process is killed by its nanny, as a frozen local process is terminated."""
    from gcs.api.jobs import JobCaps

    with _runner_on(tmp_path, cluster, JobCaps()) as (jobs, sessions, _):
        with _frozen_worker(jobs, sessions, small_mission(**LONG)) as (jid, pid):
            t0 = time.monotonic()
            assert jobs.cancel(jid)
            until(lambda: jobs.health()["running"] == 0, 5, "the slot free again")
            assert time.monotonic() - t0 < 2.0
            until(lambda: not alive(pid), 5, "the frozen worker process ended")
        assert _job(sessions, jid).status == "cancelled"
