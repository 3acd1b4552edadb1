"""Scans and the probability map through the API: correction, prediction, persistence of
rejected scans (none), and the pictures."""

from __future__ import annotations

import numpy as np
import pytest
from service_helpers import small_mission

from estimator.map import Scan
from gcs.api.mapping import new_map
from planner import parse_mission

pytestmark = pytest.mark.both_backends  # persistence of the map and the scans: the database matters

API = "/api/v1"


def _scan(t, pos=(150.0, 160.0), heading=45.0, det=()):
    return {"time_s": t, "vehicle": {"position_m": list(pos), "heading_deg": heading},
            "detections": [list(d) for d in det]}


def test_scans_match_the_estimator_applied_directly(client):
    mission = small_mission()
    mid = client.post(f"{API}/missions", json=mission).json()["id"]
    prior = client.get(f"{API}/missions/{mid}/map").json()
    assert prior["scans"] == 0 and len(prior["values"]) == 21 * 21
    assert abs(sum(prior["values"]) - 1.0) < 1e-12

    scans = [_scan(1.0, det=[(160, 170)]), _scan(2.0, pos=(155, 165)), _scan(3.0, det=[(160, 170), (170, 170)])]
    reference = new_map(parse_mission(mission))
    peaks = []
    for body in scans:
        response = client.post(f"{API}/missions/{mid}/scans", json=body)
        assert response.status_code == 201, response.text
        peaks.append(response.json()["peak"])
        v = body["vehicle"]
        reference.assimilate(Scan(time_s=body["time_s"], vehicle_xy_m=np.array(v["position_m"]),
                                  psi_rad=np.radians(90.0 - v["heading_deg"]),
                                  detections_xy_m=np.array(body["detections"], dtype=float).reshape(-1, 2)))
    got = client.get(f"{API}/missions/{mid}/map").json()
    assert got["scans"] == 3 and got["time_s"] == 3.0
    np.testing.assert_allclose(got["values"], reference.flat, rtol=0, atol=1e-15)
    peak = reference.peak()
    assert got["peak"] == {"position_m": list(peak.position_m), "cell": peak.cell_index,
                           "probability": peak.probability}
    assert got["peak"]["position_m"] == [160.0, 170.0]  # detected twice, in view every time
    listed = client.get(f"{API}/missions/{mid}/scans").json()["items"]
    assert [s["time_s"] for s in listed] == [1.0, 2.0, 3.0] and listed[2]["detections"] == 2
    assert [s["peak"] for s in listed] == peaks  # the peak right after each scan


def test_bad_scans_are_rejected_and_change_nothing(client):
    mid = client.post(f"{API}/missions", json=small_mission()).json()["id"]
    assert client.post(f"{API}/missions/{mid}/scans", json=_scan(5.0)).status_code == 201
    before = client.get(f"{API}/missions/{mid}/map").json()
    cases = [
        (_scan(6.0, det=[(500, 500)]), "outside the grid"),
        (_scan(4.0), "before the mission's last scan"),
        ({"time_s": 7.0, "detections": []}, "exactly one of"),
        ({**_scan(7.0), "use_telemetry": True}, "exactly one of"),
        ({**_scan(7.0), "extra": 1}, "Extra inputs"),
        ({"time_s": "later", "vehicle": {"position_m": [0, 0], "heading_deg": 0}}, "valid number"),
        ({"time_s": -1.0, "vehicle": {"position_m": [0, 0], "heading_deg": 0}}, "greater than or equal"),
        ({"time_s": 7.0, "vehicle": {"position_m": [0], "heading_deg": 0}}, "position_m"),
        ({"time_s": 7.0, "vehicle": {"position_m": [0, 0], "heading_deg": 0}, "detections": [[1, 2, 3]]},
         "detections"),
    ]
    for body, words in cases:
        response = client.post(f"{API}/missions/{mid}/scans", json=body)
        assert response.status_code == 422, (body, response.text)
        assert words in response.json()["detail"], (words, response.json())
    no_pose = client.post(f"{API}/missions/{mid}/scans", json={"time_s": 7.0, "use_telemetry": True})
    assert no_pose.status_code == 409 and "no vehicle is flying" in no_pose.json()["detail"]
    assert client.post(f"{API}/missions/99/scans", json=_scan(7.0)).status_code == 404
    assert client.get(f"{API}/missions/{mid}/map").json() == before
    assert len(client.get(f"{API}/missions/{mid}/scans").json()["items"]) == 1


def test_moving_target_map_is_predicted_between_scans(client):
    mission = small_mission()
    mission["target"] = {"kind": "unknown", "speed_max_m_s": 5.0}
    mid = client.post(f"{API}/missions", json=mission).json()["id"]
    # A detection concentrates mass; a later scan far away (nothing in view there) spreads it.
    client.post(f"{API}/missions/{mid}/scans", json=_scan(0.0, pos=(100, 20), heading=0, det=[(100, 30)]))
    sharp = client.get(f"{API}/missions/{mid}/map").json()["peak"]["probability"]
    client.post(f"{API}/missions/{mid}/scans", json=_scan(20.0, pos=(190, 190), heading=45))
    spread = client.get(f"{API}/missions/{mid}/map").json()
    assert spread["peak"]["probability"] < 0.5 * sharp
    assert abs(sum(spread["values"]) - 1.0) < 1e-12


def test_map_picture(client):
    mid = client.post(f"{API}/missions", json=small_mission()).json()["id"]
    client.post(f"{API}/missions/{mid}/scans", json=_scan(1.0, det=[(160, 170)]))
    png = client.get(f"{API}/missions/{mid}/map/picture.png")
    assert png.status_code == 200 and png.content[:8] == b"\x89PNG\r\n\x1a\n"
