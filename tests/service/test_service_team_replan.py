"""A team member's replan through a real ``gcs serve`` (uvicorn on 127.0.0.1, a real SQLite file),
while two fake PX4 vehicles (real MAVLink over UDP on 127.0.0.1) fly the team plan: the job's plan
is the rest of the team plan with that member replanned, every pair certified again (its stored
certificate agrees with dense sampling), and the refusals name what to do instead."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import pytest
from service_helpers import ok, register_vehicle, served, until, wait_job

from gcs.cli.demo_cmd import scenario_mission
from planner import TeamPlanFile
from planner.curves import CompositeTrajectory

API = "/api/v1"
TIME_SCALE = 4.0
PX4_PARAMS = {"MPC_XY_VEL_MAX": 17.0, "COM_OF_LOSS_T": 1.0 * TIME_SCALE}

pytestmark = pytest.mark.slow  # about 40 s: a team of two takes off, passes its start gate and flies


def _team_of_two() -> dict[str, Any]:
    """Scenario 2's team of two on a coarse grid, one degree-4 curve each; a budget it does not reach
    (every plan ends on convergence), so a busy machine plans the same team."""
    d = copy.deepcopy(scenario_mission("team/team-3-detection-2"))
    d["name"] = "team-2-replan"
    d["team"]["vehicles"] = d["team"]["vehicles"][:2]
    d["planner"] = {"degree": 4, "elevation_degree": 40, "grid_points": 21, "time_samples": 31,
                    "initial_guess": "straight", "time_budget_s": 60}
    return d



@pytest.fixture
def server(tmp_path):
    with served(tmp_path) as client:
        yield client


def test_a_members_replan_is_the_rest_of_the_team_plan_certified_against_the_others(server, make_fake):
    c = server
    mid = ok(c.post(f"{API}/missions", json=_team_of_two()), 201)["id"]
    planned = wait_job(c, ok(c.post(f"{API}/missions/{mid}/plan"), 202)["id"], timeout_s=120)
    assert planned["status"] == "succeeded", planned
    team_plan_id = planned["plan_id"]
    fakes = {name: make_fake("px4", time_scale=TIME_SCALE, seed=seed, ready_after_s=1.0, params=PX4_PARAMS)
             for seed, name in enumerate(("alpha", "bravo"), 21)}
    vids = {name: register_vehicle(c, f"udpout:127.0.0.1:{fake.address[1]}", name=f"quad-{name}")
            for name, fake in fakes.items()}
    early = c.post(f"{API}/missions/{mid}/replan", json={"vehicle_id": vids["bravo"]})
    assert early.status_code == 409 and "is not flying mission" in early.json()["detail"], early.text
    tid = ok(c.post(f"{API}/team-flights", json={"mission_id": mid, "vehicles": vids, "time_scale": TIME_SCALE,
                                                "set_vehicle_limits": True}), 201)["id"]
    until(lambda: ok(c.get(f"{API}/team-flights/{tid}"))["start_gate"].startswith("opened"), 90,
          "the team's start gate opened")
    bravo = next(m for m in ok(c.get(f"{API}/team-flights/{tid}"))["members"] if m["name"] == "bravo")
    until(lambda: ok(c.get(f"{API}/flights/{bravo['flight_id']}"))["progress"] > 0.2, 30, "bravo a fifth in")

    for body, needle in (({"fly": True}, '"adaptive": true (POST /team-flights)'), ({"duration_s": 10}, "leave duration_s out")):
        refused = c.post(f"{API}/missions/{mid}/replan", json={"vehicle_id": vids["bravo"], **body})
        assert refused.status_code == 409 and needle in refused.json()["detail"], refused.text
    job = ok(c.post(f"{API}/missions/{mid}/replan", json={"vehicle_id": vids["bravo"]}), 202)
    assert job["kind"] == "replan" and "bravo from team plan time" in job["message"], job
    done = wait_job(c, job["id"], timeout_s=120)
    c.post(f"{API}/team-flights/{tid}/abort")

    assert done["plan_id"] is not None, done
    stored = ok(c.get(f"{API}/plans/{done['plan_id']}"))
    team = TeamPlanFile.model_validate(stored)  # the rest of the team plan, both vehicles
    whole = TeamPlanFile.model_validate(ok(c.get(f"{API}/plans/{team_plan_id}")))
    at_s = whole.duration_s - team.duration_s
    assert 0.2 * whole.duration_s < at_s < whole.duration_s, (at_s, whole.duration_s)
    assert [v.name for v in team.vehicles] == ["alpha", "bravo"]
    t = np.linspace(0.0, team.duration_s, 10_000)
    alpha = CompositeTrajectory.from_pieces(team.plan_of("alpha").pieces())
    np.testing.assert_allclose(alpha.position(t), whole.plan_of("alpha").trajectory().position(at_s + t), atol=1e-6)
    (pair,) = team.certificate.pairs
    new = CompositeTrajectory.from_pieces(team.plan_of("bravo").pieces())
    dense = float(np.linalg.norm(alpha.position(t) - new.position(t), axis=1).min())
    assert pair.min_separation_lower_bound_m <= dense + 1e-9  # the certificate is a proven lower bound
    assert (done["status"] == "succeeded") == team.feasible == (pair.holds and team.plan_of("bravo").feasible), done
    print(f"team replan of bravo at team plan time {at_s:.2f} s: {done['status']}: {done['message']}")
    assert f"bravo replanned from team plan time {at_s:.3f} s" in done["message"], done["message"]
    if team.feasible:
        assert dense >= team.certificate.separation_m and "certified feasible" in done["message"]
    else:
        assert "alpha and bravo may come" in done["message"] or "not certified" in done["message"], done["message"]
    listed = ok(c.get(f"{API}/missions/{mid}/plans"))["items"]
    mine = next(p for p in listed if p["id"] == done["plan_id"])
    assert (mine["origin"], mine["vehicle_id"], mine["kind"]) == ("replan", vids["bravo"], "team")
    assert ok(c.get(f"{API}/missions/{mid}/plan"))["solver"] == whole.solver.model_dump(mode="json")  # unchanged
    again = c.post(f"{API}/team-flights", json={"mission_id": mid, "vehicles": vids, "plan_id": done["plan_id"]})
    assert again.status_code == 409 and "a team member's replan" in again.json()["detail"], again.text
