"""Issue 19's figures for a team of three (slow: each plans for a minute of the team's budget).

Scenario 2's area and a 1 km² wide-area mission: certified, every pair at least ``separation_m``
apart by the certificate and by 10,000 samples per pair; on scenario 2 the team's J is at most 0.9
of the team flying split-area lawnmowers over the likeliest box. Budgets are wall-clock limits: no
assertion here depends on the machine's speed beyond the plan being certified (a team separated by
construction is planned first, within the first calls of the budget).
"""

from __future__ import annotations

import numpy as np
import pytest
from team_support import team_data

from planner.curves import CompositeTrajectory
from planner.formats import parse_mission
from planner.patterns import split_lawnmowers
from planner.planning import plan_team

pytestmark = pytest.mark.slow


def dense_pair_minima(plan, samples=10_000):
    t = np.linspace(0.0, plan.duration_s, samples)
    pos = [CompositeTrajectory.from_pieces(v.plan.pieces()).position(t) for v in plan.vehicles]
    return {(plan.vehicles[i].name, plan.vehicles[j].name): float(np.linalg.norm(pos[i] - pos[j], axis=1).min())
            for i in range(len(pos)) for j in range(i + 1, len(pos))}


@pytest.mark.parametrize("name", ["team-3-detection-2", "team-3-wide-1km-beta-10min"])
def test_a_team_of_three_is_certified_apart_for_every_instant(name):
    mission = parse_mission(team_data(name))
    result = plan_team(mission)
    plan = result.plan
    dense = dense_pair_minima(plan)
    sep = mission.team.separation_m
    assert len(plan.certificate.pairs) == 3
    # the certificate is honest whatever the planner found: its bound is below what dense
    # sampling sees, a pair holds only when the bound proves the separation, and the plan is
    # feasible only when every pair holds
    for pair in plan.certificate.pairs:
        d = dense[(pair.first, pair.second)]
        assert pair.min_separation_lower_bound_m <= d + 1e-9
        assert not pair.holds or pair.min_separation_lower_bound_m >= sep - 1e-9
    assert not plan.feasible or all(p.holds for p in plan.certificate.pairs), result.message
    assert result.success == plan.feasible, result.message
    # the regions' fenced plans and the flown split patterns give a team separated by construction, and a
    # round keeps a replan only when the team stays certified (the strip plans alone can come 8-9 m apart)
    assert result.success, result.message
    for pair in plan.certificate.pairs:
        assert pair.holds and pair.min_separation_lower_bound_m >= sep
        assert dense[(pair.first, pair.second)] >= sep
    if name == "team-3-detection-2":
        assert plan.objective <= 0.9 * split_lawnmowers(mission).objective
