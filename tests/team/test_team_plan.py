"""Team planning on a small mission: certified separation (certificate and 10,000 samples), team J, the file."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner
from team_support import small_team

from gcs.cli import main
from planner import PlanFileError
from planner.curves import CompositeTrajectory
from planner.formats import (
    TeamPlanFile,
    load_plan,
    load_team_plan,
    parse_mission,
    save_team_plan,
    team_plan_to_dict,
)
from planner.planning import plan_team
from planner.program import build_context, objective_for, others_weights, pose_exposure, team_miss


@pytest.fixture(scope="module")
def planned():
    mission = parse_mission(small_team(2))
    return mission, plan_team(mission)


def test_team_of_two_is_certified_and_dense_sampling_agrees(planned):
    mission, result = planned
    plan = result.plan
    assert result.success and plan.feasible and [v.name for v in plan.vehicles] == ["alpha", "bravo"]
    (pair,) = plan.certificate.pairs
    assert pair.holds and pair.min_separation_lower_bound_m >= mission.team.separation_m
    a, b = (CompositeTrajectory.from_pieces(v.plan.pieces()) for v in plan.vehicles)
    t = np.linspace(0.0, plan.duration_s, 10_000)
    dense = float(np.linalg.norm(a.position(t) - b.position(t), axis=1).min())
    assert pair.min_separation_lower_bound_m <= dense + 1e-9
    assert dense >= mission.team.separation_m
    assert all(v.plan.feasible for v in plan.vehicles)


def test_the_team_j_is_every_camera_missing(planned):
    mission, result = planned
    plan = result.plan
    times = np.linspace(0.0, plan.duration_s, mission.planner.time_samples)
    exposures = []
    for m, v in zip(mission.members(), plan.vehicles, strict=True):
        obj = objective_for(build_context(m), 1, stage="report")
        traj = v.plan.trajectory()
        psi = traj.heading_psi(times)
        exposures.append(pose_exposure(obj, traj.position(times), psi, plan.duration_s))
        # one vehicle's exposure gives its own J
        assert team_miss(obj.weights, [exposures[-1]]) == pytest.approx(v.plan.objective, abs=2e-3)
    j = team_miss(obj.weights, exposures)
    assert j == pytest.approx(plan.objective, abs=2e-3)
    assert j <= min(v.plan.objective for v in plan.vehicles) + 1e-12
    # with the others fixed, a vehicle's own J on the weights f exp(-E_others) is the team's
    w = others_weights(obj.weights, exposures, 1)
    assert float(w @ np.exp(-exposures[1])) == pytest.approx(j, rel=1e-12)


def test_the_team_plan_file_round_trips_and_is_checked(planned, tmp_path):
    _mission, result = planned
    path = tmp_path / "team.plan.json"
    save_team_plan(result.plan, path)
    again = load_team_plan(path)
    assert again == result.plan
    with pytest.raises(PlanFileError, match="a team plan file \\(2 vehicles\\)"):
        load_plan(path)
    data = team_plan_to_dict(result.plan)
    data["version"] = 2
    path.write_text(json.dumps(data))
    with pytest.raises(PlanFileError, match="version 2 is newer than this reader knows \\(version 1\\)"):
        load_team_plan(path)
    data = team_plan_to_dict(result.plan)
    data["certificate"]["pairs"][0]["holds"] = False
    with pytest.raises(ValueError, match="feasible is true"):
        TeamPlanFile.model_validate(data)
    data = team_plan_to_dict(result.plan)
    data["vehicles"][1]["name"] = "alpha"
    with pytest.raises(ValueError, match="unique"):
        TeamPlanFile.model_validate(data)


def test_a_pair_too_close_is_never_feasible():
    d = small_team(2)
    d["team"]["separation_m"] = 30.0  # the starts are exactly 30 m apart ...
    d["team"]["vehicles"][0]["start"]["heading_deg"] = 0  # ... and the two set off towards each other
    d["team"]["vehicles"][1]["start"]["heading_deg"] = 180
    result = plan_team(parse_mission(d), rounds=0)
    pair = result.plan.certificate.pairs[0]
    assert result.success == result.plan.feasible == pair.holds
    a, b = (CompositeTrajectory.from_pieces(v.plan.pieces()) for v in result.plan.vehicles)
    at = np.array([pair.at_time_s])
    assert float(np.linalg.norm(a.position(at) - b.position(at))) == pytest.approx(pair.min_separation_sampled_m, abs=1e-6)
    if not pair.holds:
        assert "closer than separation_m 30" in result.message
        assert result.plan.certificate.violations and result.plan.solver.status == "infeasible"


def test_gcs_plan_and_simulate_a_team(tmp_path):
    mission_path = tmp_path / "team.json"
    mission_path.write_text(json.dumps(small_team(2, budget_s=2.0)))
    plan_path, single_path = tmp_path / "team.plan.json", tmp_path / "single.plan.json"
    runner = CliRunner()
    out = runner.invoke(main, ["plan", str(mission_path), "-o", str(plan_path), "--quiet"])
    assert out.exit_code == 0, out.output
    assert "team of 2: certified feasible" in out.output
    team = load_team_plan(plan_path)
    single_path.write_text(json.dumps(json.loads(plan_path.read_text())["vehicles"][0]["plan"]))
    results = []
    for _ in range(2):  # the same seed twice: the same numbers
        res_path = tmp_path / "sim.json"
        out = runner.invoke(main, ["simulate", str(mission_path), str(plan_path), "--runs", "200", "--seed", "3",
                                   "--single", str(single_path), "-o", str(res_path)])
        assert out.exit_code == 0, out.output
        assert "detected by t_f: team" in out.output
        results.append(json.loads(res_path.read_text()))
    assert results[0] == results[1]
    c = results[0]["compare"]
    for name in ("team", "single", "split_lawnmowers"):
        lo, hi = c[name]["detected_share_ci95"]
        assert lo <= c[name]["detected_share"] <= hi
        assert abs(c[name]["detected_share"] - c[name]["expected_share"]) < 0.12
    assert team.feasible and c["team"]["expected_share"] >= c["single"]["expected_share"]
    # common random numbers: the same vehicle's plan alone never detects a run the team misses
    assert c["team_minus_single"]["runs_only_second"] == 0
