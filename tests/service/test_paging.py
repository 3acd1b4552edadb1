"""Every list endpoint answers one shape: a page ``{"items", "total", "limit", "offset"}`` of
its list, oldest first, chosen with ``?limit=`` (1 to 1000, default 100) and ``?offset=``."""

from __future__ import annotations

from typing import Any

import pytest
from service_helpers import AUTH, small_mission, wait_job

from gcs.api.schemas import PAGE_LIMIT_DEFAULT, PAGE_LIMIT_MAX
from gcs.db.models import Flight

API = "/api/v1"
LISTS = {"/missions", "/jobs", "/flights", "/vehicles", "/scenarios",
         "/missions/{mission_id}/plans", "/missions/{mission_id}/scans", "/credentials", "/audit", "/campaigns",
         "/team-flights"}


def _get(client: Any, path: str, **params: Any) -> dict[str, Any]:
    response = client.get(f"{API}{path}", params=params)
    assert response.status_code == 200, response.text
    body = response.json()
    assert {"items", "total", "limit", "offset"} <= set(body), body
    return body


def test_every_list_route_answers_a_page(client: Any) -> None:
    """From the OpenAPI schema: the list routes answer a page, and no route answers a bare list."""
    spec = client.app.openapi()
    schemas = spec["components"]["schemas"]
    pages, bare, named = set(), [], []
    for path, item in spec["paths"].items():
        get = item.get("get")
        if get is None:
            continue
        body = get["responses"]["200"].get("content", {}).get("application/json", {}).get("schema", {})
        ref = body.get("$ref", "").rsplit("/", 1)[-1]
        if {"items", "total", "limit", "offset"} <= set(schemas.get(ref, {}).get("properties", {})):
            pages.add(path.removeprefix(API))
            assert {p["name"] for p in get["parameters"]} >= {"limit", "offset"}, path
        elif body.get("type") == "array":
            bare.append(path)
        elif get["operationId"].startswith("list_"):
            named.append(path)
    assert pages == LISTS
    assert not bare and not named, (bare, named)


@pytest.mark.both_backends
def test_pages_of_every_list_and_bad_paging_refused_by_name(client: Any) -> None:
    mids = [client.post(f"{API}/missions", json=small_mission()).json()["id"] for _ in range(5)]
    jobs = [client.post(f"{API}/missions/{mids[0]}/plan").json()["id"] for _ in range(3)]
    jobs.append(client.post(f"{API}/missions/{mids[1]}/plan").json()["id"])
    for job in jobs:
        done = wait_job(client, job)
        assert done["status"] == "succeeded", f"job {job}: {done['status']}: {done.get('message')}"
    for t in (1.0, 2.0, 3.0):
        scan = {"time_s": t, "vehicle": {"position_m": [100.0, 100.0], "heading_deg": 0.0}, "detections": []}
        assert client.post(f"{API}/missions/{mids[0]}/scans", json=scan).status_code == 201
    vids = [client.post(f"{API}/vehicles", headers=AUTH, json={"url": f"udpout:127.0.0.1:{port}"}).json()["id"]
            for port in (9, 10)]
    services = client.app.state.services
    with services.sessions.begin() as session:
        for mid in (mids[0], mids[1], mids[0]):
            session.add(Flight(mission_id=mid, plan_id=1, vehicle_id=vids[0], status="succeeded",
                               message="", progress=1.0, time_scale=1.0))

    whole = _get(client, "/missions")
    assert [m["id"] for m in whole["items"]] == mids
    assert (whole["total"], whole["limit"], whole["offset"]) == (5, PAGE_LIMIT_DEFAULT, 0)
    assert [m["id"] for m in _get(client, "/missions", limit=2)["items"]] == mids[:2]
    assert [m["id"] for m in _get(client, "/missions", limit=2, offset=2)["items"]] == mids[2:4]
    last = _get(client, "/missions", limit=2, offset=4)
    assert [m["id"] for m in last["items"]] == mids[4:] and last["total"] == 5
    beyond = _get(client, "/missions", offset=10)
    assert beyond["items"] == [] and beyond["total"] == 5 and beyond["offset"] == 10

    assert [j["id"] for j in _get(client, "/jobs")["items"]] == jobs
    own = _get(client, "/jobs", mission_id=mids[0], limit=2, offset=1)
    assert [j["id"] for j in own["items"]] == jobs[1:3] and own["total"] == 3
    flights = _get(client, "/flights", mission_id=mids[0])
    assert flights["total"] == 2 and {f["mission_id"] for f in flights["items"]} == {mids[0]}
    assert _get(client, "/flights", limit=1, offset=2)["items"][0]["mission_id"] == mids[0]
    plans = _get(client, f"/missions/{mids[0]}/plans", limit=1)
    assert plans["total"] == 3 and len(plans["items"]) == 1
    assert plans["current_plan_id"] == max(p["id"] for p in _get(client, f"/missions/{mids[0]}/plans")["items"])
    scans = _get(client, f"/missions/{mids[0]}/scans", offset=1)
    assert [s["time_s"] for s in scans["items"]] == [2.0, 3.0] and scans["total"] == 3
    assert [v["id"] for v in _get(client, "/vehicles", offset=1)["items"]] == vids[1:]
    scenarios = _get(client, "/scenarios", limit=3)
    assert len(scenarios["items"]) == 3 and scenarios["total"] >= 20
    audit = _get(client, "/audit", limit=2, offset=1)  # one row per write above: 5 + 4 + 3 + 2
    assert audit["total"] == 14 and [a["id"] for a in audit["items"]] == [2, 3]

    for path in sorted(LISTS):
        path = path.replace("{mission_id}", str(mids[0]))
        for params, field in [({"limit": 0}, "query.limit"), ({"limit": PAGE_LIMIT_MAX + 1}, "query.limit"),
                              ({"limit": "ten"}, "query.limit"), ({"offset": -1}, "query.offset")]:
            response = client.get(f"{API}{path}", params=params)
            assert response.status_code == 422, (path, params, response.text)
            assert [e["field"] for e in response.json()["errors"]] == [field], (path, response.text)
        assert _get(client, path, limit=PAGE_LIMIT_MAX)["limit"] == PAGE_LIMIT_MAX
