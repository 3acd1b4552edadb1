"""Helpers of the service tests (imported by the test modules; fixtures live in conftest)."""

from __future__ import annotations

import copy
import time
from typing import Any

from gcs.cli.demo_cmd import scenario_mission

TOKEN = "test-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def small_mission(**planner: Any) -> dict[str, Any]:
    """Scenario 2 on a 21 x 21 grid with 21 time samples: plans in well under a second."""
    mission = copy.deepcopy(scenario_mission())
    mission["planner"].update({"grid_points": 21, "time_samples": 21, "elevation_degree": 20, **planner})
    return mission


def wait_job(client: Any, job_id: int, *, timeout_s: float = 60.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while True:
        job = client.get(f"/api/v1/jobs/{job_id}").json()
        if job["status"] not in ("queued", "running"):
            return job
        if time.monotonic() > deadline:
            raise AssertionError(f"job {job_id} still {job['status']} after {timeout_s} s")
        time.sleep(0.05)


def planned_mission(client: Any, mission: dict[str, Any]) -> int:
    mid = client.post("/api/v1/missions", json=mission).json()["id"]
    job = wait_job(client, client.post(f"/api/v1/missions/{mid}/plan").json()["id"])
    assert job["status"] == "succeeded", job
    return mid
