"""After a restart only the jobs that really ran are marked as interrupted while running;
jobs that were still queued say they never started."""

from __future__ import annotations

import time
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient
from service_helpers import AUTH, TOKEN, small_mission

from gcs.api.main import create_app
from gcs.api.server import ServiceProcess, wait_until
from gcs.settings import Settings

pytestmark = pytest.mark.both_backends  # restarts: the database matters

API = "/api/v1"
SLOW = {"grid_points": 81, "time_samples": 201, "degree": "auto", "time_budget_s": 60, "max_evaluations": 20000}


def _two_jobs(c: httpx.Client | TestClient) -> tuple[int, int]:
    """A slow job that a worker takes, and one queued behind it (one survey worker)."""
    mid = c.post(f"{API}/missions", json=small_mission(**SLOW)).json()["id"]
    ran = c.post(f"{API}/missions/{mid}/plan").json()["id"]
    assert wait_until(lambda: c.get(f"{API}/jobs/{ran}").json()["status"] == "running", timeout_s=30)
    waiting = c.post(f"{API}/missions/{mid}/plan").json()["id"]
    time.sleep(0.3)
    assert c.get(f"{API}/jobs/{waiting}").json()["status"] == "queued"
    return ran, waiting


def _descendants(pid: int) -> set[int]:
    """The processes under ``pid`` (its children, theirs, ...), from /proc."""
    found, todo = set(), [pid]
    while todo:
        parent = todo.pop()
        for task in Path(f"/proc/{parent}/task").glob("*"):
            try:
                children = {int(c) for c in (task / "children").read_text().split()}
            except OSError:
                continue
            todo.extend(children - found)
            found |= children
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


def test_sigkill_then_restart_tells_running_from_never_started(tmp_path) -> None:
    db = f"sqlite:///{tmp_path / 'gcs.db'}"

    def service() -> ServiceProcess:
        return ServiceProcess(db_url=db, token=TOKEN, data_dir=tmp_path / "data",
                              log_path=tmp_path / "service.log", env={"GCS_PLAN_WORKERS": "1"})

    first = service()
    first.start()
    with httpx.Client(base_url=first.url, headers=AUTH, timeout=30) as c:
        ran, waiting = _two_jobs(c)
    # the service's forkserver and its planning process (busy with the slow job): gone with the
    # service, not left computing the job for nobody (the job's budget is 60 s)
    spawned = _descendants(first.pid)
    assert len(spawned) >= 2, spawned
    first.kill()
    assert wait_until(lambda: not any(_alive(p) for p in spawned), timeout_s=5), \
        [p for p in spawned if _alive(p)]

    with service() as second, httpx.Client(base_url=second.url, headers=AUTH, timeout=30) as c:
        ran_job, waiting_job = c.get(f"{API}/jobs/{ran}").json(), c.get(f"{API}/jobs/{waiting}").json()
    assert ran_job["status"] == "interrupted"
    assert ran_job["message"] == "the service stopped while this job ran"
    assert waiting_job["status"] == "interrupted"
    assert waiting_job["message"].startswith("never started")
    assert waiting_job["progress"] == 0.0


def test_graceful_stop_then_restart_keeps_the_same_story(settings: Settings) -> None:
    with TestClient(create_app(settings), headers=AUTH) as c:
        ran, waiting = _two_jobs(c)
    with TestClient(create_app(settings), headers=AUTH) as c:  # a second lifespan on the same SQLite file
        ran_job, waiting_job = c.get(f"{API}/jobs/{ran}").json(), c.get(f"{API}/jobs/{waiting}").json()
    # Stopped by the shutdown: interrupted, or its best certified plan so far kept as such.
    assert ran_job["status"] in ("interrupted", "succeeded", "failed")
    assert "shut down during planning" in ran_job["message"]
    assert waiting_job["status"] == "interrupted" and waiting_job["message"].startswith("never started")
