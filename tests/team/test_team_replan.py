"""A team member's replan is certified against the plans the others are committed to before it
is flown: planned on what the others leave of the map, fenced off their paths where it can be
(planner.team_replan_mission), then the rest of the team plan from the replan's instant with
every pair certified again for every instant (planner.splice_member_replan; checked here by
dense sampling)."""

from __future__ import annotations

import numpy as np
import pytest
from team_support import small_team

from gcs.api.replan import replan_mission
from planner import (
    fence_off_team,
    mission_map,
    parse_mission,
    plan_mission,
    plan_team,
    splice_member_replan,
    team_replan_mission,
)
from planner.curves import CompositeTrajectory, compass_heading_deg


@pytest.fixture(scope="module")
def planned():
    # a budget it does not reach and no rounds (their replans, fenced inside the vehicles' regions, cost 20 s of
    # CPU and keep nothing here): the team's best start, the same on a busy machine, so the replans below start
    # from the same places
    mission = parse_mission(small_team(2, budget_s=120.0))
    result = plan_team(mission, rounds=0)
    assert result.success, result.message
    return mission, result.plan


def _member_mission(mission, team, name: str, at_s: float):
    """``name``'s own mission from where its plan is at ``at_s``, on the map (as the service builds it)."""
    index = [v.name for v in team.vehicles].index(name)
    traj = team.plan_of(name).trajectory()
    t = np.array([at_s])
    heading = float(compass_heading_deg(traj.heading_psi(t))[0])
    member = mission.member(index).model_dump(mode="json", exclude_none=True)
    return parse_mission(replan_mission(member, position_m=tuple(traj.position(t)[0]), heading_deg=heading,
                                        duration_s=team.duration_s - at_s, values=mission_map(mission).flat.tolist()))


def _planned(mission):
    result = plan_mission(mission)
    assert result.success, result.message
    return result.plan


def test_a_members_replan_is_certified_against_the_others_for_the_rest_of_the_plan(planned):
    mission, team = planned
    at_s = 10.0  # fenced replans from 6, 8 and 10 s all certify; from 10 s it solves in 1.5 s, from 8 s in 16
    alone = _member_mission(mission, team, "alpha", at_s)
    searching, note = team_replan_mission(mission, team, "alpha", alone, at_s=at_s)
    assert note == "searching what the others (bravo) leave, fenced off their paths (10 m)"
    assert len(searching.obstacles) > len(alone.obstacles) and searching.target.kind == "grid"
    replan = _planned(searching)
    spliced = splice_member_replan(team, "alpha", replan, at_s=at_s)
    assert spliced.feasible, spliced.message
    assert spliced.duration_s == pytest.approx(team.duration_s - at_s)
    assert spliced.plan_of("alpha") == replan
    bravo = CompositeTrajectory.from_pieces(spliced.plan_of("bravo").pieces())
    t = np.linspace(0.0, spliced.duration_s, 10_000)
    np.testing.assert_allclose(bravo.position(t), team.plan_of("bravo").trajectory().position(at_s + t),
                               atol=1e-6)  # bravo flies on as committed
    (pair,) = spliced.certificate.pairs
    alpha = CompositeTrajectory.from_pieces(replan.pieces())
    dense = float(np.linalg.norm(alpha.position(t) - bravo.position(t), axis=1).min())
    assert pair.holds and mission.team.separation_m <= pair.min_separation_lower_bound_m <= dense + 1e-9
    assert spliced.message.startswith("alpha replanned from team plan time 10.000 s: certified feasible")


def test_a_replan_onto_another_members_path_is_refused_naming_the_pair(planned):
    mission, team = planned
    at_s = 12.0
    onto = team.plan_of("alpha").remainder(at_s)  # bravo "replanned" to fly where alpha will be
    spliced = splice_member_replan(team, "bravo", onto, at_s=at_s)
    assert not spliced.feasible and spliced.solver.status == "infeasible"
    (pair,) = spliced.certificate.pairs
    assert not pair.holds and pair.min_separation_sampled_m < 1e-6
    assert "alpha and bravo may come 0.000 m apart" in spliced.message
    assert f"closer than separation_m {mission.team.separation_m:g}" in spliced.message


def test_a_vehicle_too_near_anothers_path_is_not_fenced_and_its_replan_is_still_checked(planned):
    mission, team = planned
    at_s = 12.0  # alpha is then 4.1 m from where bravo will fly: no fence keeps it 10 m off
    alone = _member_mission(mission, team, "alpha", at_s)
    searching, note = team_replan_mission(mission, team, "alpha", alone, at_s=at_s)
    assert "not fenced off their paths (alpha at" in note and "from where bravo will fly" in note
    assert len(searching.obstacles) == len(alone.obstacles)
    spliced = splice_member_replan(team, "alpha", _planned(searching), at_s=at_s)
    (pair,) = spliced.certificate.pairs  # unfenced, it comes 4.1 m from bravo (measured): refused, the pair named
    assert not pair.holds and not spliced.feasible and spliced.solver.status == "infeasible"
    assert "alpha and bravo may come" in spliced.message and "of the team plan" in spliced.message


def test_a_vehicle_already_on_anothers_path_gets_no_fence_naming_the_distance(planned):
    mission, team = planned
    on_alpha = _member_mission(mission, team, "alpha", 12.0)  # bravo's mission started where alpha will be
    bravo = _member_mission(mission, team, "bravo", 12.0).model_copy(update={"start": on_alpha.start})
    with pytest.raises(ValueError, match=r"bravo at .* is 0\.0 m from where alpha will fly"):
        fence_off_team(team, "bravo", bravo, at_s=12.0)


def test_a_replan_that_does_not_fit_the_team_plan_is_named(planned):
    mission, team = planned
    rest = team.plan_of("bravo").remainder(12.0)
    with pytest.raises(ValueError, match="no vehicle 'charlie'"):
        splice_member_replan(team, "charlie", rest, at_s=12.0)
    with pytest.raises(ValueError, match="no vehicle 'charlie'"):
        team_replan_mission(mission, team, "charlie", mission.member(0), at_s=12.0)
    with pytest.raises(ValueError, match="at_s must be within"):
        splice_member_replan(team, "bravo", rest, at_s=team.duration_s + 1.0)
    with pytest.raises(ValueError, match="must last the rest of the team plan"):
        splice_member_replan(team, "bravo", team.plan_of("bravo").remainder(10.0), at_s=12.0)
