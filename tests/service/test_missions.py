"""Missions and plan jobs through the API: create/list/read/delete, validation, plans,
pictures and the GeoJSON export."""

from __future__ import annotations

import numpy as np
import pytest
from pyproj import Geod
from service_helpers import planned_mission, small_mission, wait_job

from planner import PlanFile

pytestmark = pytest.mark.both_backends  # persistence: the database matters

API = "/api/v1"


def test_create_list_read_delete(client):
    mission = small_mission()
    created = client.post(f"{API}/missions", json=mission)
    assert created.status_code == 201
    body = created.json()
    assert created.headers["location"] == f"{API}/missions/{body['id']}"
    assert body["mission"] == mission and body["plan_id"] is None
    assert [m["id"] for m in client.get(f"{API}/missions").json()["items"]] == [body["id"]]
    assert client.get(f"{API}/missions/{body['id']}").json()["name"] == mission["name"]
    assert client.delete(f"{API}/missions/{body['id']}").status_code == 204
    gone = client.get(f"{API}/missions/{body['id']}")
    assert gone.status_code == 404 and gone.json()["detail"] == f"no mission with id {body['id']}"


@pytest.mark.parametrize(
    ("edit", "field", "words"),
    [
        (lambda m: m["start"].update(position_m=[100, 110]), "body.start.position_m", "inside an obstacle"),
        (lambda m: m.update(duration_s="thirty"), "body.duration_s", "valid number"),
        (lambda m: m.update(colour="red"), "body.colour", "unknown key"),
        (lambda m: m["planner"].update(grid_points=2), "body.planner.grid_points", "greater than or equal"),
        (lambda m: m.update(target={"kind": "grid", "values": [1.0] * 5}), "body.target.values",
         "needs 441 values"),
        (lambda m: m.pop("area"), "body.area", "Field required"),
    ],
)
def test_bad_mission_is_422_naming_the_field_and_stores_nothing(client, edit, field, words):
    mission = small_mission()
    edit(mission)
    response = client.post(f"{API}/missions", json=mission)
    assert response.status_code == 422, response.text
    body = response.json()
    assert any(e["field"] == field and words in e["reason"] for e in body["errors"]), body
    assert field.removeprefix("body.") in body["detail"]
    assert client.get(f"{API}/missions").json()["items"] == []


def test_malformed_json_and_wrong_body_type_are_422(client):
    bad = client.post(f"{API}/missions", content=b'{"name": ', headers={"content-type": "application/json"})
    assert bad.status_code == 422 and "JSON" in bad.json()["detail"]
    not_object = client.post(f"{API}/missions", json=[1, 2, 3])
    assert not_object.status_code == 422 and "dictionary" in not_object.json()["detail"]
    assert client.get(f"{API}/missions").json()["items"] == []


def test_unknown_ids_are_404(client):
    for path in ("/missions/99", "/missions/99/plan", "/missions/99/map", "/jobs/99", "/plans/99",
                 "/vehicles/99", "/flights/99", "/vehicles/99/state"):
        response = client.get(API + path)
        assert response.status_code == 404, path
        assert "99" in response.json()["detail"]
    assert client.post(f"{API}/missions/99/plan").status_code == 404
    assert client.get(f"{API}/jobs").json()["items"] == []


def test_plan_job_lifecycle_and_plan_file(client):
    mission = small_mission()
    mid = client.post(f"{API}/missions", json=mission).json()["id"]
    unplanned = client.get(f"{API}/missions/{mid}/plan")
    assert unplanned.status_code == 409 and "no plan yet" in unplanned.json()["detail"]
    started = client.post(f"{API}/missions/{mid}/plan")
    assert started.status_code == 202
    job = started.json()
    assert job["status"] in ("queued", "running") and job["result"] is None
    assert started.headers["location"] == f"{API}/jobs/{job['id']}"
    done = wait_job(client, job["id"])
    assert done["status"] == "succeeded" and done["progress"] == 1.0
    assert done["result"] == f"{API}/plans/{done['plan_id']}"
    plan = PlanFile.model_validate(client.get(done["result"]).json())
    assert plan.feasible and plan.mission == mission["name"]
    assert plan.control_points_m[0] == tuple(mission["start"]["position_m"])
    assert client.get(f"{API}/missions/{mid}/plan").json() == client.get(done["result"]).json()
    assert client.get(f"{API}/missions/{mid}").json()["plan_id"] == done["plan_id"]
    png = client.get(f"{API}/missions/{mid}/plan/picture.png")
    assert png.status_code == 200 and png.headers["content-type"] == "image/png"
    assert png.content[:8] == b"\x89PNG\r\n\x1a\n"


def test_geojson_needs_an_origin_and_is_wgs84(client):
    plain = planned_mission(client, small_mission())
    refused = client.get(f"{API}/missions/{plain}/plan/geojson")
    assert refused.status_code == 409 and "frame.origin" in refused.json()["detail"]

    mission = small_mission()
    mission["frame"] = {"origin": {"lat_deg": 45.0, "lon_deg": 7.0, "alt_m": 100.0}}
    mid = planned_mission(client, mission)
    doc = client.get(f"{API}/missions/{mid}/plan/geojson")
    assert doc.status_code == 200 and doc.headers["content-type"] == "application/geo+json"
    line = doc.json()["features"][0]["geometry"]["coordinates"]
    lon, lat, alt = np.array(line).T
    assert np.all(alt == 120.0)  # origin altitude + flight altitude
    # The start (5, 100) m east/north of the origin: check with an independent geodesic.
    geod = Geod(ellps="WGS84")
    azimuth, _, dist = geod.inv(7.0, 45.0, lon[0], lat[0])
    assert dist == pytest.approx(np.hypot(5.0, 100.0), abs=0.01)
    assert azimuth == pytest.approx(np.degrees(np.arctan2(5.0, 100.0)), abs=0.01)


def test_delete_removes_plans_and_jobs(client):
    mid = planned_mission(client, small_mission())
    plan_id = client.get(f"{API}/missions/{mid}").json()["plan_id"]
    assert client.delete(f"{API}/missions/{mid}").status_code == 204
    assert client.get(f"{API}/plans/{plan_id}").status_code == 404
    assert client.get(f"{API}/jobs", params={"mission_id": mid}).json()["items"] == []


def test_a_team_mission_is_stored_and_planned_as_a_team(client):
    mission = small_mission()
    start = mission.pop("start")
    mission.pop("goal", None)
    mission["version"] = 3
    mission["name"] = "team-of-two"
    mission["team"] = {"separation_m": 10, "vehicles": [
        {"name": "alpha", "start": start},
        {"name": "bravo", "start": {"position_m": [start["position_m"][0], start["position_m"][1] + 30]}}]}
    created = client.post(f"{API}/missions", json=mission)
    assert created.status_code == 201, created.text
    mid = created.json()["id"]
    replan = client.post(f"{API}/missions/{mid}/replan", json={"vehicle_id": 1})  # tests/service/test_service_team_replan.py
    assert replan.status_code == 404 and "no vehicle with id 1" in replan.json()["detail"], replan.text
    job = client.post(f"{API}/missions/{mid}/plan")  # tests/service/test_team_flights.py plans and flies one
    assert job.status_code == 202 and job.json()["kind"] == "plan", job.text
    done = wait_job(client, job.json()["id"])
    assert done["plan_id"] is not None, done
    plan = client.get(f"{API}/missions/{mid}/plan").json()
    assert plan["kind"] == "team" and [v["name"] for v in plan["vehicles"]] == ["alpha", "bravo"]
    assert plan["feasible"] is (done["status"] == "succeeded")
