"""An adaptive team member's replan, made in flight by its own replanner, is spliced in only when
the team certified it against the member's mission and the others' committed plans
(gcs.adaptive.team.TeamSplices), and only while its plan clock is before the switch; every
pair is checked again by dense sampling of what the vehicles would fly."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from team_support import small_team

from gcs.adaptive import SplicedPlan, TeamSplices, live_replanner
from gcs.api.schemas import ReplanSettingsIn
from planner import CompositeTrajectory, build_context, mission_map, parse_mission, plan_team

DENSE = 10_000


@pytest.fixture(scope="module")
def planned():
    d = small_team(2, budget_s=120.0)  # ends on convergence, about 4 s
    # limits with room (the scenario's 17 m/s, 150 deg/s airframe flies its plans at its bounds, where a
    # replan cut short by its budget is often not certified): the replans below end on their evaluation
    # cap, certified, the same on a busy machine
    d["vehicle"] = {"v_min_m_s": 0.0, "v_max_m_s": 10.0, "turn_rate_max_deg_s": 45.0}
    mission = parse_mission(d)
    result = plan_team(mission)
    assert result.success, result.message
    return mission, result.plan


def _splices(mission, team) -> TeamSplices:
    names = [v.name for v in team.vehicles]
    return TeamSplices(team, {n: mission.member(i) for i, n in enumerate(names)})


def _scanned_map(mission, team, name: str) -> np.ndarray:
    """The map after scans that put the target 25 m off ``name``'s path at 14 s, away from the
    teammate: a replan of ``name`` that goes there gains J by far (so a replan is proposed)."""
    ctx = build_context(mission.member(0))
    t = np.array([14.0])
    own = team.plan_of(name).trajectory().position(t)[0]
    other = next(v for v in team.vehicles if v.name != name).plan.trajectory().position(t)[0]
    away = (own - other) / np.linalg.norm(own - other)
    where = own + 25.0 * away
    bump = np.exp(-np.sum((ctx.grid.cells_xy - where) ** 2, axis=1) / (2 * 15.0 ** 2))
    flat = mission_map(mission).flat * (0.05 + bump)
    return flat / flat.sum()


def _replanner(mission, team, name: str, splices: TeamSplices, *, apply_ok: bool = True):
    """``name``'s replanner as its vehicle process runs it, its gate the team's splices (in-process:
    the service's round trip is :meth:`TeamSplices.propose` with ``apply``)."""
    index = [v.name for v in team.vehicles].index(name)
    own = team.plan_of(name)
    flown = SplicedPlan(own.trajectory())
    request = {**ReplanSettingsIn(time_budget_s=2.0, max_evaluations=60).request(), "map": _scanned_map(mission, team, name).tolist()}

    def gate(switch_s, curve, apply):
        return splices.propose(name, switch_s, pickle.loads(pickle.dumps(curve)),
                               lambda message: apply() if apply_ok else False)

    return flown, live_replanner(mission.member(index), own, flown, request, state=lambda: None, gate=gate)


def _dense_min(a, b, t0: float, t1: float) -> float:
    t = np.linspace(t0, t1, DENSE)
    return float(np.linalg.norm(a.position(t) - b.position(t), axis=1).min())


def test_an_in_flight_replan_certified_apart_is_spliced_and_committed(planned):
    mission, team = planned
    splices = _splices(mission, team)
    flown, replanner = _replanner(mission, team, "bravo", splices)
    record = replanner.step(8.0)
    assert record is not None and record["accepted"], record
    switch = record["join_time_s"]
    assert f"bravo replanned from team plan time {switch:.3f} s: certified feasible" in record["team"]
    assert record["stream_step_m"] < 1e-6
    assert [(s.member, s.switch_s) for s in splices.splices] == [("bravo", switch)]
    origin, committed = splices.committed()
    assert origin == switch and committed.feasible
    # the committed bravo is what its vehicle now flies from the switch on, alpha is unchanged
    t = np.linspace(switch, team.duration_s, 500)
    np.testing.assert_allclose(committed.plan_of("bravo").trajectory().position(t - switch), flown.position(t),
                               atol=1e-9)
    alpha = team.plan_of("alpha").trajectory()
    np.testing.assert_allclose(committed.plan_of("alpha").trajectory().position(t - switch), alpha.position(t),
                               atol=1e-9)
    pair = committed.certificate.pairs[0]
    dense = _dense_min(alpha, flown, switch, team.duration_s)
    assert mission.team.separation_m <= pair.min_separation_lower_bound_m <= dense + 1e-9


def test_a_replan_onto_a_teammates_path_is_refused_and_the_member_flies_on(planned):
    mission, team = planned
    splices = _splices(mission, team)
    at_s = 12.0
    onto = team.plan_of("alpha").remainder(at_s).trajectory()  # bravo "replanned" to fly where alpha will be
    applied = []
    spliced, message = splices.propose("bravo", at_s, onto, lambda m: applied.append(m) or True)
    assert not spliced and not applied and splices.splices == []
    assert "bravo and alpha" in message or "alpha and bravo" in message, message
    assert "closer than separation_m 10" in message
    assert splices.committed() == (0.0, team)


def test_a_replan_breaking_the_members_own_limits_is_refused_by_its_certificate(planned):
    mission, team = planned
    splices = _splices(mission, team)
    at_s = 12.0
    rest = team.plan_of("bravo").remainder(at_s)
    pieces = rest.pieces()
    # the same path flown in half the time, then hovering: twice the speed the mission allows
    fast = CompositeTrajectory.from_pieces([(c, t / 2.0) for c, t in pieces]
                                           + [(np.array([pieces[-1][0][-1]] * 2), rest.duration_s / 2.0)])
    spliced, message = splices.propose("bravo", at_s, fast, lambda m: True)
    assert not spliced and "bravo's replan is not certified" in message and "speed" in message, message


def test_a_replan_certified_too_late_is_not_committed(planned):
    mission, team = planned
    splices = _splices(mission, team)
    flown, replanner = _replanner(mission, team, "bravo", splices, apply_ok=False)
    record = replanner.step(8.0)
    assert record is not None and not record["accepted"]
    assert "not spliced: certified" in record["message"] and "plan clock passed the switch" in record["message"]
    assert splices.splices == [] and splices.committed() == (0.0, team)
    assert len(flown.pieces) == 1


def test_once_a_member_stops_flying_its_plan_no_replan_is_accepted(planned):
    mission, team = planned
    splices = _splices(mission, team)
    splices.stop("alpha", "held by the operator")
    flown, replanner = _replanner(mission, team, "bravo", splices)
    record = replanner.step(8.0)
    assert record is not None and not record["accepted"]
    assert "alpha held by the operator" in record["message"], record["message"]
    assert len(flown.pieces) == 1 and splices.splices == []


def test_a_replan_switching_before_the_last_splice_is_refused(planned):
    mission, team = planned
    splices = _splices(mission, team)
    _, bravo = _replanner(mission, team, "bravo", splices)
    first = bravo.step(8.0)
    assert first is not None and first["accepted"], first
    earlier = team.plan_of("alpha").remainder(first["join_time_s"] - 1.0).trajectory()
    spliced, message = splices.propose("alpha", first["join_time_s"] - 1.0, earlier, lambda m: True)
    assert not spliced and "before the last splice" in message


def test_a_member_searches_what_the_others_committed_plans_leave(planned):
    mission, team = planned
    splices = _splices(mission, team)
    cells = build_context(mission.member(0)).grid.cells_xy
    flat = np.full(len(cells), 1.0 / len(cells))  # a map with no likely place: where the others fly tells
    at_s = 8.0
    bravo_map = splices.search_map("bravo", flat, at_s=at_s)
    assert bravo_map.sum() == pytest.approx(1.0) and (bravo_map >= 0).all()
    alpha_rest = team.plan_of("alpha").trajectory().position(np.linspace(at_s, team.duration_s, 200))
    gap = np.linalg.norm(cells[:, None, :] - alpha_rest[None, :, :], axis=2).min(axis=1)
    left = bravo_map / flat
    near, far = left[gap < 5.0], left[gap > 60.0]
    print(f"bravo's map against the uniform one: {near.mean():.3f} on alpha's rest of path ({near.size} nodes), "
          f"{far.mean():.3f} 60 m off it ({far.size} nodes)")
    assert near.size and far.size and near.mean() < 0.5 * far.mean()
    # once bravo's replan is spliced, alpha searches what bravo's new plan leaves
    before = splices.search_map("alpha", flat, at_s=12.0)
    _, replanner = _replanner(mission, team, "bravo", splices)
    record = replanner.step(8.0)
    assert record is not None and record["accepted"], record
    after = splices.search_map("alpha", flat, at_s=12.0)
    assert float(np.abs(after - before).max()) > 1e-4 / len(cells)
