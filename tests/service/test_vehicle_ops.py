"""Operator commands and resume-after-hold through a real ``gcs serve`` (uvicorn on 127.0.0.1):
the commands block their request until the effect is seen, so they run on the server's threads
while other requests are served; input errors and the token are checked in process."""

from __future__ import annotations

import httpx
import pytest
from service_helpers import (
    AUTH,
    M100_SPEED,
    FakeProcess,
    hop_mission,
    ok,
    register_vehicle,
    served,
)

from gcs.api.server import wait_until

API = "/api/v1"
TIME_SCALE = 4.0
HOLD = {"px4": "AUTO.LOITER", "ardupilot": "BRAKE"}
# the return altitude below the take-off's 8 m: RTL returns at the height it is at and lands from
# there (the stock 30 m / 15 m climb, and the descent from it at the landing speed, is 35 s of
# simulated time that nothing here checks)
RTL_LOW = {"px4": {"RTL_RETURN_ALT": 5.0}, "ardupilot": {"RTL_ALT": 500.0}}


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """One service for the module: each test registers its own vehicle and mission and reads only those."""
    with served(tmp_path_factory.mktemp("vehicle-ops")) as client:
        yield client


def _command(c: httpx.Client, vid: int, **body) -> dict:
    return ok(c.post(f"{API}/vehicles/{vid}/commands", json={"time_scale": TIME_SCALE, **body}))


# the API path is the same for both; tests/link/test_link_operator flies both flavours' commands
@pytest.mark.parametrize("flavor", ["px4", pytest.param("ardupilot", marks=pytest.mark.slow)])
def test_takeoff_hold_land_arm_disarm_rtl_through_the_api(flavor, server):
    c = server
    with FakeProcess(flavor=flavor, time_scale=TIME_SCALE, seed=4, params=RTL_LOW[flavor]) as fake:
        vid = register_vehicle(c, fake.url)
        up = _command(c, vid, action="takeoff", altitude_m=8)
        # done once either of the vehicle's two heights (ours above home, its relative altitude) is within
        # the operator's 0.5 m; the status shows one of them, a report apart while it still climbs
        assert up["status"]["armed"] and abs(up["status"]["altitude_m"] - 8) <= 0.5 + 0.1, up
        assert "takeoff done" in up["message"]
        again = c.post(f"{API}/vehicles/{vid}/commands", json={"action": "takeoff", "altitude_m": 8})
        assert again.status_code == 409 and "already flying" in again.json()["detail"]
        assert _command(c, vid, action="hold")["status"]["mode"] == HOLD[flavor]
        in_air = c.post(f"{API}/vehicles/{vid}/commands", json={"action": "disarm"})
        assert in_air.status_code == 409 and "disarm failed" in in_air.json()["detail"]
        rtl = _command(c, vid, action="rtl", wait_landed=True)
        assert rtl["status"]["armed"] is False
        assert _command(c, vid, action="arm")["status"]["armed"] is True
        assert _command(c, vid, action="disarm")["status"]["armed"] is False
        state = ok(c.get(f"{API}/vehicles/{vid}/state"))
        assert state["armed"] is False and state["altitude_m"] < 0.5


def test_resume_after_hold_flies_the_rest_of_the_plan_from_the_air(server):
    c = server
    with FakeProcess(flavor="px4", time_scale=TIME_SCALE, seed=5, params=M100_SPEED["px4"]) as fake:
        mid = ok(c.post(f"{API}/missions", json=hop_mission()), 201)["id"]
        job = ok(c.post(f"{API}/missions/{mid}/plan"), 202)
        assert wait_until(lambda: c.get(f"{API}/jobs/{job['id']}").json()["status"] == "succeeded", timeout_s=60)
        plan = ok(c.get(f"{API}/missions/{mid}/plan"))
        vid = register_vehicle(c, fake.url)
        fid = ok(c.post(f"{API}/flights", json={"mission_id": mid, "vehicle_id": vid, "time_scale": TIME_SCALE}),
                  201)["id"]
        assert wait_until(lambda: c.get(f"{API}/flights/{fid}").json()["progress"] > 0.25, timeout_s=60)
        busy = c.post(f"{API}/vehicles/{vid}/commands", json={"action": "land"})
        assert busy.status_code == 409 and f"flying flight {fid}" in busy.json()["detail"]
        not_held = c.post(f"{API}/flights/{fid}/resume")
        assert not_held.status_code == 409 and "not held" in not_held.json()["detail"]
        ok(c.post(f"{API}/flights/{fid}/hold"))
        assert wait_until(lambda: c.get(f"{API}/flights/{fid}").json()["status"] == "held", timeout_s=30)
        held = ok(c.get(f"{API}/flights/{fid}"))
        held_at = held["progress"] * plan["duration_s"]
        assert 0.2 * plan["duration_s"] < held_at < plan["duration_s"]
        resumed = ok(c.post(f"{API}/flights/{fid}/resume"), 201)
        assert f"resumes flight {fid} from plan time" in resumed["message"]
        rid = resumed["id"]
        assert wait_until(lambda: c.get(f"{API}/flights/{rid}").json()["status"] not in ("starting", "running"),
                          timeout_s=90)
        done = ok(c.get(f"{API}/flights/{rid}"))
        assert done["status"] == "succeeded", done["message"]
        report = done["report"]
        assert report["options"]["airborne_handover"] is True
        assert report["plan_offset_s"] == pytest.approx(held_at, abs=1e-6)
        assert any(e["kind"] == "handover" for e in report["events"])  # taken over in the air, no take-off
        assert not any(e["kind"] == "armed" for e in report["events"])
        goal = plan["control_points_m"][-1]
        state = ok(c.get(f"{API}/vehicles/{vid}/state"))
        assert abs(state["position_m"][0] - goal[0]) < 2.0 and abs(state["position_m"][1] - goal[1]) < 2.0


def test_command_input_errors_and_the_token(client):
    del client.headers["Authorization"]  # the fixture's default operator token
    bad = [
        ({"action": "takeoff"}, "altitude_m is required"),
        ({"action": "land", "altitude_m": 5}, "altitude_m is only for action 'takeoff'"),
        ({"action": "takeoff", "altitude_m": 0.2}, "altitude_m"),
        ({"action": "barrel-roll"}, "action"),
        ({"action": "hold", "wait_landed": True}, "wait_landed is only for action 'rtl'"),
    ]
    for body, expected in bad:
        res = client.post(f"{API}/vehicles/1/commands", json=body, headers=AUTH)
        assert res.status_code == 422 and expected in res.text, (body, res.text)
    assert client.post(f"{API}/vehicles/1/commands", json={"action": "hold"}).status_code == 401
    assert client.post(f"{API}/flights/1/resume").status_code == 401
    missing = client.post(f"{API}/vehicles/99/commands", json={"action": "hold"}, headers=AUTH)
    assert missing.status_code == 404
    assert client.post(f"{API}/flights/99/resume", headers=AUTH).status_code == 404
    assert client.get(f"{API}/vehicles/99/limits").status_code == 404
