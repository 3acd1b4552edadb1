"""Versioned plans: a replan is stored as a replan for its vehicle, never as the mission's
plan; a flight names the plan it flies, by default the mission's own (issue: a replan made
for vehicle 1 was flown by a later flight of the mission on vehicle 2)."""

from __future__ import annotations

import time

from service_helpers import (
    AUTH,
    M100_SPEED,
    FakeProcess,
    planned_mission,
    register_vehicle,
    small_mission,
    wait_job,
)

API = "/api/v1"
TIME_SCALE = 4.0


def _stop(client, fid):
    assert client.post(f"{API}/flights/{fid}/abort", headers=AUTH).status_code == 200
    deadline = time.monotonic() + 30
    while client.get(f"{API}/flights/{fid}").json()["status"] in ("starting", "running", "holding"):
        assert time.monotonic() < deadline, "the flight did not end after abort"
        time.sleep(0.05)


def test_replan_for_vehicle_1_then_a_flight_on_vehicle_2_flies_the_missions_own_plan(client):
    mid = planned_mission(client, small_mission())
    own = client.get(f"{API}/missions/{mid}").json()["plan_id"]
    other = planned_mission(client, small_mission())
    with (FakeProcess(flavor="px4", time_scale=TIME_SCALE, seed=4, params=M100_SPEED["px4"]) as one,
          FakeProcess(flavor="px4", time_scale=TIME_SCALE, seed=5, params=M100_SPEED["px4"]) as two):
        v1, v2 = register_vehicle(client, one.url), register_vehicle(client, two.url)
        job = client.post(f"{API}/missions/{mid}/replan", json={"vehicle_id": v1, "duration_s": 30})
        assert job.status_code == 202, job.text
        replanned = wait_job(client, job.json()["id"])
        assert replanned["status"] == "succeeded", (replanned["message"], client.get(f"{API}/vehicles/{v1}/state").json())
        replan_id = replanned["plan_id"]

        listed = client.get(f"{API}/missions/{mid}/plans").json()
        assert listed["current_plan_id"] == own
        assert [(p["id"], p["origin"], p["vehicle_id"]) for p in listed["items"]] == [
            (own, "plan", None), (replan_id, "replan", v1)]
        assert listed["items"][1]["job_id"] == replanned["id"] and listed["items"][1]["feasible"] is True
        assert client.get(f"{API}/missions/{mid}").json()["plan_id"] == own
        assert client.get(f"{API}/missions/{mid}/plan").json() == client.get(f"{API}/plans/{own}").json()

        # A replan flies only on its own vehicle; a plan of another mission is refused.
        wrong_vehicle = client.post(f"{API}/flights", headers=AUTH, json={
            "mission_id": mid, "vehicle_id": v2, "plan_id": replan_id, "time_scale": TIME_SCALE})
        assert wrong_vehicle.status_code == 409, wrong_vehicle.text
        assert f"vehicle {v1}" in wrong_vehicle.json()["detail"]
        foreign = client.post(f"{API}/flights", headers=AUTH, json={
            "mission_id": mid, "vehicle_id": v2, "plan_id": other, "time_scale": TIME_SCALE})
        assert foreign.status_code == 422 and foreign.json()["errors"][0]["field"] == "body.plan_id"
        missing = client.post(f"{API}/flights", headers=AUTH, json={
            "mission_id": mid, "vehicle_id": v2, "plan_id": 999_999, "time_scale": TIME_SCALE})
        assert missing.status_code == 404
        assert client.get(f"{API}/flights").json()["items"] == []

        started = client.post(f"{API}/flights", headers=AUTH,
                              json={"mission_id": mid, "vehicle_id": v2, "time_scale": TIME_SCALE})
        assert started.status_code == 201, started.text
        assert started.json()["plan_id"] == own
        _stop(client, started.json()["id"])

        chosen = client.post(f"{API}/flights", headers=AUTH, json={
            "mission_id": mid, "vehicle_id": v1, "plan_id": replan_id, "time_scale": TIME_SCALE})
        assert chosen.status_code == 201, chosen.text
        assert chosen.json()["plan_id"] == replan_id
        assert client.get(f"{API}/flights/{chosen.json()['id']}").json()["plan_id"] == replan_id
        _stop(client, chosen.json()["id"])


def test_plans_of_an_unknown_or_unplanned_mission(client):
    assert client.get(f"{API}/missions/424242/plans").status_code == 404
    mid = client.post(f"{API}/missions", json=small_mission()).json()["id"]
    assert client.get(f"{API}/missions/{mid}/plans").json() == {
        "mission_id": mid, "current_plan_id": None, "items": [], "total": 0, "limit": 100, "offset": 0}
