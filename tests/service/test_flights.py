"""Flights on the fake autopilot (real MAVLink over UDP on 127.0.0.1) through the API:
one flight per vehicle, unplanned missions refused, telemetry, scans from telemetry,
replanning from the current state, hold and abort, the live stream.

The fake runs as a child process: in this process its 50 Hz physics (times the time
scale) would compete for the GIL with the setpoint streamer, and PX4's offboard-loss
failsafe (0.5 s simulated) is only 250 ms of wall time at time scale 2, on a machine other jobs share."""

from __future__ import annotations

import json
import math
import time

import pytest
from service_helpers import (
    AUTH,
    M100_SPEED,
    FakeProcess,
    hop_mission,
    planned_mission,
    register_vehicle,
    small_mission,
    wait_job,
)

from planner import parse_mission

API = "/api/v1"
TIME_SCALE = 2.0


def _wait_flight(client, fid, statuses, timeout_s=40.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        flight = client.get(f"{API}/flights/{fid}").json()
        if flight["status"] in statuses:
            return flight
        time.sleep(0.05)
    raise AssertionError(f"flight {fid} never reached {statuses}: {flight}")


def test_px4_flight_busy_vehicle_telemetry_scan_replan_stream_and_hold(client):
    # near the fake's home: 11 m of transit, 100 m for scenario 2's start (10 s of wall time at time scale 2)
    mid = planned_mission(client, hop_mission())
    unplanned = client.post(f"{API}/missions", json=small_mission()).json()["id"]
    with FakeProcess(flavor="px4", time_scale=TIME_SCALE, seed=1, params=M100_SPEED["px4"]) as fake:
        vid = register_vehicle(client, fake.url)
        state = client.get(f"{API}/vehicles/{vid}/state").json()
        assert state["flavor"] == "px4" and state["armed"] is False

        refused = client.post(f"{API}/flights", json={"mission_id": unplanned, "vehicle_id": vid}, headers=AUTH)
        assert refused.status_code == 409 and "no plan yet" in refused.json()["detail"]
        assert client.get(f"{API}/flights").json()["items"] == []

        started = client.post(f"{API}/flights", headers=AUTH,
                              json={"mission_id": mid, "vehicle_id": vid, "time_scale": TIME_SCALE})
        assert started.status_code == 201, started.text
        fid = started.json()["id"]
        busy = client.post(f"{API}/flights", headers=AUTH,
                           json={"mission_id": mid, "vehicle_id": vid, "time_scale": TIME_SCALE})
        assert busy.status_code == 409 and "one flight per vehicle" in busy.json()["detail"]
        assert [f["id"] for f in client.get(f"{API}/flights").json()["items"]] == [fid]
        assert client.delete(f"{API}/missions/{mid}").status_code == 409

        _wait_flight(client, fid, {"running"})
        time.sleep(1.0)
        state = client.get(f"{API}/vehicles/{vid}/state").json()
        assert state["mode"] == "OFFBOARD" and state["armed"] is True
        assert state["altitude_m"] == pytest.approx(20.0, abs=1.0)
        assert 0 <= state["position_m"][0] <= 200 and 0 <= state["position_m"][1] <= 200

        scan = client.post(f"{API}/missions/{mid}/scans", json={"time_s": 1.0, "use_telemetry": True})
        assert scan.status_code == 201, scan.text
        assert math.dist(scan.json()["position_m"], state["position_m"]) < 15.0

        with client.websocket_connect(f"{API}/stream?mission_id={mid}") as ws:
            message = ws.receive_json()
        assert message["type"] == "snapshot"
        assert message["flights"][0]["flight_id"] == fid and message["flights"][0]["phase"] == "plan"
        assert message["vehicles"][0]["vehicle_id"] == vid and message["vehicles"][0]["mode"] == "OFFBOARD"
        assert message["maps"][0]["mission_id"] == mid

        job = client.post(f"{API}/missions/{mid}/replan", json={"vehicle_id": vid})
        assert job.status_code == 202, job.text
        replanned = wait_job(client, job.json()["id"])
        assert replanned["kind"] == "replan" and replanned["status"] in ("succeeded", "failed"), replanned
        request = next(j for j in client.get(f"{API}/jobs", params={"mission_id": mid}).json()["items"]
                       if j["id"] == replanned["id"])
        assert request["plan_id"] is not None
        plan = client.get(request["result"]).json()
        new_mission = parse_mission(_job_request(client, replanned["id"]))
        assert new_mission.target.kind == "grid"
        assert 0 < plan["duration_s"] < 30.0
        assert plan["control_points_m"][0] == list(new_mission.start.position_m)

        # Replan-and-fly while airborne: the current flight holds and ends, and a new flight
        # of the replanned mission takes the vehicle over in the air (no landing, no re-arming).
        planner = client.post(f"{API}/credentials", json={"name": "planner", "scopes": ["plan"]}).json()["token"]
        plan_only = client.post(f"{API}/missions/{mid}/replan", json={"vehicle_id": vid, "fly": True},
                                headers={"Authorization": f"Bearer {planner}"})
        assert plan_only.status_code == 403 and "scope 'pilot'" in plan_only.json()["detail"], plan_only.text
        fly_job = client.post(f"{API}/missions/{mid}/replan", json={"vehicle_id": vid, "fly": True}, headers=AUTH)
        assert fly_job.status_code == 202 and fly_job.json()["fly_vehicle_id"] == vid
        finished = wait_job(client, fly_job.json()["id"])
        deadline = time.monotonic() + 20
        while "flown" not in finished["message"] and time.monotonic() < deadline:
            time.sleep(0.05)
            finished = client.get(f"{API}/jobs/{finished['id']}").json()
        assert "planned and flown" in finished["message"], finished
        assert _wait_flight(client, fid, {"held", "failed", "succeeded", "aborted"})["status"] == "held"
        flights = client.get(f"{API}/flights").json()["items"]
        new_fid = max(f["id"] for f in flights)
        assert new_fid != fid and f"flight {new_fid}" in finished["message"]
        _wait_flight(client, new_fid, {"running"})
        state = client.get(f"{API}/vehicles/{vid}/state").json()
        assert state["armed"] is True and state["altitude_m"] > 5.0  # taken over in the air
        fid = new_fid

        held = client.post(f"{API}/flights/{fid}/hold", headers=AUTH)
        assert held.status_code == 200, held.text
        done = _wait_flight(client, fid, {"held", "failed", "succeeded", "aborted"})
        assert done["status"] == "held", done
        assert client.get(f"{API}/vehicles/{vid}/state").json()["mode"] == "AUTO.LOITER"
        again = client.post(f"{API}/flights/{fid}/hold", headers=AUTH)
        assert again.status_code == 409 and "not active" in again.json()["detail"]
        assert client.get(f"{API}/vehicles/{vid}").json()["flight_id"] is None


def _job_request(client, job_id):
    """The mission dict a job planned (stored with the plan)."""
    from sqlalchemy import select

    from gcs.db.models import Plan

    services = client.app.state.services
    with services.sessions() as session:
        return session.scalars(select(Plan.planned_mission).where(Plan.job_id == job_id)).one()


def test_ardupilot_flight_abort_with_the_vehicle_limits_raised_and_restored(client):
    # near the fake's home (hop_mission), 180 m in 15 s: 12 m/s, above a stock ArduCopter's 10
    mid = planned_mission(client, {**hop_mission(), "goal": {"position_m": [185, 10]}, "duration_s": 15})
    with FakeProcess(flavor="ardupilot", time_scale=TIME_SCALE, seed=2) as fake:  # WPNAV_SPEED 1000 cm/s
        vid = register_vehicle(client, fake.url)
        before = client.get(f"{API}/vehicles/{vid}/limits").json()
        assert before["setpoints"]["speed_xy"] == {"value": 10.0, "unit": "m/s", "param": "WPNAV_SPEED"}
        assert before["drag_per_s"] is None and before["drag"].startswith("drag: no figure"), before
        need = client.get(f"{API}/missions/{mid}/plan").json()["certificate"]["speed_max_m_s"]
        refused = client.post(f"{API}/flights", headers=AUTH,
                              json={"mission_id": mid, "vehicle_id": vid, "time_scale": TIME_SCALE})
        assert refused.status_code == 409, refused.text
        detail = refused.json()["detail"]
        assert "WPNAV_SPEED" in detail and f"{need:.2f} m/s" in detail and "10.00 m/s" in detail
        assert "set_vehicle_limits" in detail and client.get(f"{API}/flights").json()["items"] == []
        started = client.post(f"{API}/flights", headers=AUTH, json={
            "mission_id": mid, "vehicle_id": vid, "time_scale": TIME_SCALE, "set_vehicle_limits": True})
        assert started.status_code == 201, started.text
        assert "vehicle limits raised for the flight: WPNAV_SPEED 1000 ->" in started.json()["message"]
        raised = started.json()["vehicle_setup"]["limits_raised"]
        assert raised["WPNAV_SPEED"][0] == 1000.0 and raised["WPNAV_SPEED"][1] >= need * 100, raised
        fid = started.json()["id"]
        _wait_flight(client, fid, {"running"})
        assert client.post(f"{API}/flights/{fid}/abort", headers=AUTH).status_code == 200
        done = _wait_flight(client, fid, {"held", "failed", "succeeded", "aborted"})
        assert done["status"] == "aborted", done
        assert done["report"]["outcome"] == "aborted"
        assert client.get(f"{API}/vehicles/{vid}/state").json()["mode"] in ("LOITER", "BRAKE")
        after = client.get(f"{API}/vehicles/{vid}/limits").json()  # read afresh from the vehicle
        assert after["setpoints"]["speed_xy"]["value"] == 10.0 and after["age_s"] < 5


def test_a_stored_plan_edited_to_claim_more_than_it_holds_is_refused_before_take_off(client, settings):
    """The certificate in the database is a claim: the flight start recomputes it (planner.recheck_plan)."""
    import sqlalchemy as sa

    mid = planned_mission(client, small_mission())
    engine = sa.create_engine(settings.db_url)
    with engine.begin() as conn:
        stored = conn.execute(sa.text("SELECT id, body FROM plans WHERE mission_id = :m"), {"m": mid}).one()
        edited = stored.body if isinstance(stored.body, dict) else json.loads(stored.body)
        # the same path in half the time (twice the speed), still claiming the old certificate
        edited["duration_s"] = edited["duration_s"] / 2.0
        conn.execute(sa.text("UPDATE plans SET body = :b WHERE id = :i"), {"b": json.dumps(edited), "i": stored.id})
    engine.dispose()
    with FakeProcess(flavor="px4", time_scale=TIME_SCALE, seed=3, params=M100_SPEED["px4"]) as fake:
        vid = register_vehicle(client, fake.url)
        refused = client.post(f"{API}/flights", json={"mission_id": mid, "vehicle_id": vid}, headers=AUTH)
        assert refused.status_code == 409, refused.text
        detail = refused.json()["detail"]
        assert "does not hold what its certificate claims" in detail and "exceeds v_max" in detail, detail
        assert client.get(f"{API}/flights").json()["items"] == []
        assert client.get(f"{API}/vehicles/{vid}/state").json()["armed"] is False
