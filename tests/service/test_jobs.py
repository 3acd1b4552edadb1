"""Plan jobs are bounded and cancellable.

The runner here uses real planning processes (``plan_executor="process"``), as the
service does, on a real SQLite file; a worker's CPU time is read from /proc.
"""

from __future__ import annotations

import os
import signal
import time
from typing import Any

import pytest
from fastapi.testclient import TestClient
from service_helpers import AUTH, TOKEN, alive, cpu_s, small_mission, until, wait_job

from gcs.api.main import create_app
from gcs.db.models import Base, Job
from gcs.settings import Settings

API = "/api/v1"
# Plans for minutes if left alone (fine grid, many samples, every degree), within the caps.
HEAVY = {"grid_points": 81, "time_samples": 201, "degree": "auto", "time_budget_s": 60, "max_evaluations": 20000}


@pytest.fixture
def proc_client(settings: Settings) -> Any:
    with TestClient(create_app(settings.model_copy(update={"plan_executor": "process"})), headers=AUTH) as c:
        yield c


def runner(client: TestClient) -> Any:
    return client.app.state.services.runner


def start_heavy(client: TestClient) -> tuple[int, int, int]:
    """A heavy plan job, running; returns (mission id, job id, worker pid)."""
    mid = client.post(f"{API}/missions", json=small_mission(**HEAVY)).json()["id"]
    jid = client.post(f"{API}/missions/{mid}/plan").json()["id"]
    until(lambda: client.get(f"{API}/jobs/{jid}").json()["status"] == "running", 30, "heavy job running")
    (pid,) = runner(client).worker_pids()["survey"]
    c0 = cpu_s(pid)
    until(lambda: cpu_s(pid) - c0 > 0.3, 30, "the worker computing")
    return mid, jid, pid


def assert_idle(pid: int) -> None:
    """Process ``pid`` is gone or uses no CPU over half a second."""
    if not alive(pid):
        return
    c0 = cpu_s(pid)
    time.sleep(0.5)
    assert cpu_s(pid) - c0 < 0.05, "the worker is still computing"


def test_cancel_stops_the_worker_within_a_second(proc_client: TestClient) -> None:
    c = proc_client
    _, jid, pid = start_heavy(c)
    t0 = time.monotonic()
    r = c.post(f"{API}/jobs/{jid}/cancel")
    assert r.status_code == 200, r.text
    assert r.json()["status"] == "cancelled"
    until(lambda: runner(c).health()["running"] == 0, 1.0, "the worker released")
    assert time.monotonic() - t0 < 1.0
    assert_idle(pid)
    job = c.get(f"{API}/jobs/{jid}").json()
    assert job["status"] == "cancelled" and job["plan_id"] is None
    assert c.post(f"{API}/jobs/{jid}/cancel").json()["status"] == "cancelled"  # harmless again
    # The worker serves the next job.
    mid = c.post(f"{API}/missions", json=small_mission()).json()["id"]
    done = wait_job(c, c.post(f"{API}/missions/{mid}/plan").json()["id"])
    assert done["status"] == "succeeded"
    r = c.delete(f"{API}/jobs/{done['id']}")
    assert r.status_code == 409 and "already ended (succeeded)" in r.json()["detail"]
    assert c.post(f"{API}/jobs/999/cancel").status_code == 404


def test_delete_cancels_a_queued_job_before_it_starts_and_a_running_one(proc_client: TestClient) -> None:
    c = proc_client
    mid, running, pid = start_heavy(c)
    queued = c.post(f"{API}/missions/{mid}/plan").json()["id"]
    assert c.get(f"{API}/jobs/{queued}").json()["status"] == "queued"
    assert c.delete(f"{API}/jobs/{queued}").json()["status"] == "cancelled"
    assert c.get(f"{API}/jobs/{running}").json()["status"] == "running"  # the other one runs on
    assert c.delete(f"{API}/jobs/{running}").json()["status"] == "cancelled"
    until(lambda: runner(c).health()["running"] == 0, 1.0, "the worker released")
    assert_idle(pid)
    time.sleep(0.3)  # the queued job was dropped, not started
    assert c.get(f"{API}/jobs/{queued}").json()["status"] == "cancelled"
    assert runner(c).health()["queued"] == 0


def test_deleting_the_mission_stops_its_worker(proc_client: TestClient) -> None:
    c = proc_client
    mid, jid, pid = start_heavy(c)
    assert c.delete(f"{API}/missions/{mid}").status_code == 204
    until(lambda: runner(c).health()["running"] == 0, 1.0, "the worker released")
    assert_idle(pid)
    assert c.get(f"{API}/jobs/{jid}").status_code == 404


def test_a_worker_that_does_not_answer_is_terminated(proc_client: TestClient) -> None:
    c = proc_client
    _, jid, pid = start_heavy(c)
    os.kill(pid, signal.SIGSTOP)  # it cannot see its cancel flag any more
    try:
        t0 = time.monotonic()
        assert c.post(f"{API}/jobs/{jid}/cancel").json()["status"] == "cancelled"
        until(lambda: not alive(pid), 1.0, "the stopped worker terminated")
        assert time.monotonic() - t0 < 1.0
    finally:
        if alive(pid):
            os.kill(pid, signal.SIGKILL)
    mid = c.post(f"{API}/missions", json=small_mission()).json()["id"]
    assert wait_job(c, c.post(f"{API}/missions/{mid}/plan").json()["id"])["status"] == "succeeded"
    assert runner(c).worker_pids()["survey"] != [pid]  # a fresh process
    assert runner(c).health()["status"] == "ok"


def test_a_replan_finishes_while_a_survey_plan_runs(proc_client: TestClient) -> None:
    c = proc_client
    mid, survey, _ = start_heavy(c)
    services = c.app.state.services
    replan = small_mission()
    with services.sessions.begin() as session:  # as the replan endpoint stores its job
        job = Job(mission_id=mid, kind="replan", status="queued", request=replan, message="queued")
        session.add(job)
    services.runner.submit(job.id, replan)
    assert wait_job(c, job.id, timeout_s=60)["status"] == "succeeded"
    assert c.get(f"{API}/jobs/{survey}").json()["status"] == "running"
    health = services.runner.health()
    assert health["lanes"]["survey"] == {"workers": 1, "alive": 1, "running": 1, "queued": 0}
    assert health["lanes"]["replan"]["running"] == 0 and health["status"] == "ok"
    c.post(f"{API}/jobs/{survey}/cancel")


@pytest.mark.parametrize("option, value, cap", [
    ("time_budget_s", 120, "GCS_JOB_TIME_BUDGET_MAX_S = 60 s"),
    ("max_evaluations", 50_000, "GCS_JOB_EVALUATIONS_MAX = 20000"),
])
def test_a_job_above_the_caps_is_refused_naming_the_cap(client: TestClient, option: str, value: Any,
                                                        cap: str) -> None:
    mid = client.post(f"{API}/missions", json=small_mission(**{option: value})).json()["id"]
    r = client.post(f"{API}/missions/{mid}/plan")
    assert r.status_code == 422, r.text
    (error,) = r.json()["errors"]
    assert error["field"] == f"mission.planner.{option}" and cap in error["reason"]
    assert client.get(f"{API}/jobs", params={"mission_id": mid}).json()["items"] == []  # nothing left behind


def test_the_caps_are_settings(settings: Settings) -> None:
    raised = settings.model_copy(update={"job_time_budget_max_s": 200.0})
    with TestClient(create_app(raised), headers=AUTH) as c:
        mid = c.post(f"{API}/missions", json=small_mission(time_budget_s=120)).json()["id"]
        assert wait_job(c, c.post(f"{API}/missions/{mid}/plan").json()["id"])["status"] == "succeeded"


@pytest.mark.parametrize("where, key, value, field", [
    ("planner", "degree", True, "body.planner.degree"),
    ("start", "heading_deg", False, "body.start.heading_deg"),
    (None, "duration_s", 1e9, "body.duration_s"),
    ("planner", "max_evaluations", 2147483648, "body.planner.max_evaluations"),
    ("planner", "max_evaluations", 1e12, "body.planner.max_evaluations"),
    ("planner", "time_budget_s", 1e9, "body.planner.time_budget_s"),
])
def test_bad_numbers_are_refused_naming_the_field(client: TestClient, where: str | None, key: str,
                                                  value: Any, field: str) -> None:
    mission = small_mission()
    (mission[where] if where else mission)[key] = value
    r = client.post(f"{API}/missions", json=mission)
    assert r.status_code == 422, r.text
    assert [e["field"] for e in r.json()["errors"]] == [field]
    assert client.get(f"{API}/missions").json()["items"] == []


def test_a_worker_past_its_wall_time_limit_is_terminated(tmp_path) -> None:
    """The planner keeps its own budget; a worker that does not (here: frozen) is stopped
    after twice the budget plus the margin, and the job fails saying so."""
    from gcs.api.jobs import JobCaps, JobRunner
    from gcs.db.engine import make_engine, make_session_factory
    from gcs.db.models import Mission

    engine = make_engine(f"sqlite:///{tmp_path / 'gcs.db'}")
    Base.metadata.create_all(engine)  # the runner alone: the schema without the app's startup
    sessions = make_session_factory(engine)
    jobs = JobRunner(sessions, kind="process", caps=JobCaps(wall_margin_s=1.0))
    jobs.start()
    try:
        mission = small_mission(**{**HEAVY, "time_budget_s": 1})  # a 3 s wall-time limit
        with sessions.begin() as session:
            row = Mission(name="m", body=mission)
            session.add(row)
            session.flush()
            job = Job(mission_id=row.id, kind="plan", status="queued", request=mission, message="queued")
            session.add(job)
        (pid,) = jobs.worker_pids()["survey"]
        jobs.submit(job.id, mission)
        until(lambda: jobs.health()["running"] == 1, 10, "the job taken")
        os.kill(pid, signal.SIGSTOP)
        took = until(lambda: jobs.health()["running"] == 0, 10, "the frozen worker terminated")
        assert not alive(pid) and took < 5.0
        with sessions() as session:
            done = session.get(Job, job.id)
            assert done.status == "failed" and "stopped after 3 s of wall time" in done.message
    finally:
        jobs.shutdown()
        engine.dispose()


def test_a_worker_above_its_memory_limit_is_terminated(tmp_path) -> None:
    """A problem on a 201 x 201 grid with 801 time samples holds some hundreds of MB (an idle
    worker about 60 MB): with a 100 MB limit its worker is terminated and the job fails naming
    the setting."""
    from gcs.api.jobs import JobCaps, JobRunner
    from gcs.db.engine import make_engine, make_session_factory
    from gcs.db.models import Mission

    engine = make_engine(f"sqlite:///{tmp_path / 'gcs.db'}")
    Base.metadata.create_all(engine)  # the runner alone: the schema without the app's startup
    sessions = make_session_factory(engine)
    jobs = JobRunner(sessions, kind="process", caps=JobCaps(memory_max_mb=100.0))
    jobs.start()
    try:
        mission = small_mission(**{**HEAVY, "grid_points": 201, "time_samples": 801})
        with sessions.begin() as session:
            row = Mission(name="m", body=mission)
            session.add(row)
            session.flush()
            job = Job(mission_id=row.id, kind="plan", status="queued", request=mission, message="queued")
            session.add(job)
        (pid,) = jobs.worker_pids()["survey"]
        jobs.submit(job.id, mission)
        until(lambda: jobs.health()["running"] == 1, 10, "the job taken")
        until(lambda: jobs.health()["running"] == 0, 60, "the worker terminated")
        assert not alive(pid)
        with sessions() as session:
            done = session.get(Job, job.id)
            assert done.status == "failed" and "above GCS_JOB_MEMORY_MAX_MB = 100 MB" in done.message
    finally:
        jobs.shutdown()
        engine.dispose()


def test_two_services_in_one_process_neither_stops_nor_reports_the_others_jobs(tmp_path) -> None:
    """Thread workers carry their own service's stop flag and progress queue: closing one
    service (a test's, a replica's) left the other's next job cancelled before it solved."""
    def app(name: str) -> Any:
        return create_app(Settings(db_url=f"sqlite:///{tmp_path / name}.db", data_dir=tmp_path / name,
                                   api_token=TOKEN, plan_executor="thread"))

    with TestClient(app("a"), headers=AUTH) as a:
        with TestClient(app("b"), headers=AUTH):
            pass  # b started after a, and is closed: its stop flag is set
        mid = a.post(f"{API}/missions", json=small_mission()).json()["id"]
        job = wait_job(a, a.post(f"{API}/missions/{mid}/plan").json()["id"])
        assert job["status"] == "succeeded", job
        assert job["progress"] == 1.0, job


def test_a_stop_for_a_job_that_ended_here_does_not_land_on_the_workers_next_job(client: TestClient) -> None:
    """The runner polls for jobs another replica ended and stops their workers. Its snapshot of running
    jobs is taken before the query: a job that ended here meanwhile has its worker on the next job,
    which such a stop cancelled (a plan job failed "cancelled before the first solve finished")."""
    runner = client.app.state.services.runner
    mid = client.post(f"{API}/missions", json=small_mission()).json()["id"]
    first = client.post(f"{API}/missions/{mid}/plan").json()["id"]
    until(lambda: first in runner._jobs and runner._jobs[first].worker is not None, 10, "the first job running")
    with runner._lock:
        snapshot = {first: runner._jobs[first]}  # what the poll saw
    assert wait_job(client, first)["status"] == "succeeded"
    longer = small_mission(grid_points=41, time_samples=81, elevation_degree=40)
    second = client.post(f"{API}/missions", json=longer).json()["id"]
    job = client.post(f"{API}/missions/{second}/plan").json()["id"]
    until(lambda: job in runner._jobs and runner._jobs[job].worker is snapshot[first].worker, 10,
          "the next job on the same worker")
    runner._stop_entries(snapshot, [first])  # the poll's answer: the first job's row has ended
    done = wait_job(client, job)
    assert done["status"] == "succeeded", done
