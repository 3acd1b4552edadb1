"""POST /missions/import: GeoJSON and KML in WGS-84 to a stored mission file v2; bad files are a
422 naming the field and store nothing. POST /flights refuses a plan that outlasts the battery."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
from service_helpers import AUTH, planned_mission, small_mission

pytestmark = pytest.mark.both_backends  # persistence: nothing half-stored

API = "/api/v1"
DATA = Path(__file__).resolve().parents[1] / "data" / "areas"


def _file(name: str, fmt: str | None = None) -> dict:
    return {"format": fmt or ("kml" if name.endswith(".kml") else "geojson"), "content": (DATA / name).read_text(),
            "name": name}


def _request() -> dict:
    import json

    return {"area": _file("area.kml"), "no_fly": [_file("nofly-tower.geojson"), _file("nofly-quarry.kml")],
            "template": json.loads((DATA / "template.json").read_text())}


def test_import_stores_a_polygon_mission_with_its_origin_and_no_fly_zones(client):
    created = client.post(f"{API}/missions/import", json=_request())
    assert created.status_code == 201, created.text
    body = created.json()
    assert created.headers["location"] == f"{API}/missions/{body['id']}"
    mission = body["mission"]
    assert mission["version"] == 2 and mission["area"]["kind"] == "polygon"
    assert len(mission["area"]["holes_m"]) == 1 and len(mission["obstacles"]) == 2
    assert mission["frame"]["origin"]["lat_deg"] == pytest.approx(45.00106, abs=1e-4)
    assert client.get(f"{API}/missions/{body['id']}").json()["mission"] == mission


@pytest.mark.parametrize(
    ("edit", "field", "words"),
    [
        (lambda r: r["area"].update(content=""), "body.area", "the file is empty"),
        (lambda r: r["area"].update(content="<kml"), "body.area", "not a readable KML file"),
        (lambda r: r["no_fly"][0].update(content='{"type": "Point", "coordinates": [7.0, 45.0]}'),
         "body.no_fly.0", "is a point; a no-fly file holds polygons"),
        (lambda r: r.update(start={"lat_deg": 45.00054, "lon_deg": 7.002922}), "body.no_fly.0",
         "no-fly zone 'radio tower' covers the start"),
        (lambda r: r.update(start={"lat_deg": 45.003, "lon_deg": 7.001}), "body.start", "outside the search area"),
        (lambda r: r["template"].update(duration_s=900), "body.mission.duration_s",
         "longer than the vehicle's endurance"),
    ],
)
def test_bad_import_is_422_naming_the_field_and_stores_nothing(client, edit, field, words):
    request = _request()
    edit(request)
    response = client.post(f"{API}/missions/import", json=request)
    assert response.status_code == 422, response.text
    errors = response.json()["errors"]
    assert any(e["field"] == field and words in e["reason"] for e in errors), errors
    assert client.get(f"{API}/missions").json()["missions"] == []


def test_a_flight_whose_plan_and_way_home_outlast_the_battery_is_refused_naming_both(client):
    mission = copy.deepcopy(small_mission())
    mission["version"] = 2
    mission["vehicle"] = {"preset": "dji-matrice-100", "endurance_s": 36, "reserve_s": 4}
    mid = planned_mission(client, mission)
    vehicle = client.post(f"{API}/vehicles", json={"url": "udpin:127.0.0.1:0"}, headers=AUTH)
    assert vehicle.status_code == 201, vehicle.text
    refused = client.post(f"{API}/flights", headers=AUTH, json={"mission_id": mid, "vehicle_id": vehicle.json()["id"]})
    assert refused.status_code == 409, refused.text
    detail = refused.json()["detail"]
    assert "does not fit the vehicle's endurance: the plan needs" in detail
    assert "but the vehicle has 32.0 s (vehicle.endurance_s 36 s less vehicle.reserve_s 4 s)" in detail
    assert client.get(f"{API}/flights").json() == []
