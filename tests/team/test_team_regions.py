"""Separated by construction: regions that cut the area between a team, the flown split-area lawnmowers, and
Koopman's bound on a team's J."""

from __future__ import annotations

import numpy as np
import pytest
from shapely.geometry import Point, Polygon
from shapely.ops import unary_union
from team_support import small_team, team_data

from planner.curves import CompositeTrajectory
from planner.evaluation import team_effort_bound, water_filling
from planner.formats import parse_mission
from planner.patterns import split_lawnmowers, team_regions
from planner.planning import plan_team, split_pattern_team
from planner.program import build_context

DENSE = 10_000


def dense_pair_minima(plans, duration_s):
    t = np.linspace(0.0, duration_s, DENSE)
    pos = [CompositeTrajectory.from_pieces(p.pieces()).position(t) for p in plans]
    return [float(np.linalg.norm(pos[i] - pos[j], axis=1).min()) for i in range(len(pos)) for j in range(i + 1, len(pos))]


@pytest.mark.parametrize("name", ["team-3-detection-2", "team-3-wide-1km-beta-10min"])
def test_regions_hold_every_start_and_strip_and_their_fences_keep_half_the_separation(name):
    mission = parse_mission(team_data(name))
    sep = mission.team.separation_m
    ref = split_lawnmowers(mission)
    clearance = sep / 2 + 3.0
    regions = team_regions(mission, ref.split, clearance_m=clearance)
    assert regions is not None  # the wide mission's starts tie along both axes: an order that fits is found
    starts = [build_context(m).start for m in mission.members()]
    x0, x1, y0, y1 = build_context(mission.members()[0]).area
    polys = regions.polygons
    assert unary_union(polys).area == pytest.approx((x1 - x0) * (y1 - y0), rel=1e-9)  # a partition of the area ...
    assert sum(p.area for p in polys) == pytest.approx((x1 - x0) * (y1 - y0), rel=1e-9)  # ... without overlaps
    for v, poly in enumerate(polys):
        assert poly.covers(Point(*starts[v]))
        bx0, bx1, by0, by1 = regions.split.strip_of(v)
        assert poly.covers(Point(0.5 * (bx0 + bx1), 0.5 * (by0 + by1)))
        assert min(q.distance(Point(*starts[v])) for u, q in enumerate(polys) if u != v) >= clearance
    # a point that keeps out of vehicle v's fences (grown g) is at least g from every other region
    rng = np.random.default_rng(7)
    pts = np.column_stack([rng.uniform(x0, x1, 600), rng.uniform(y0, y1, 600)])
    grow = sep / 2
    for v in range(len(polys)):
        fences = unary_union([Polygon(o.vertices_m) for o in regions.fences(v, grow)])
        free = [Point(*p) for p in pts if not fences.covers(Point(*p))]
        assert free, "some of the area is left to every vehicle"
        gaps = [min(q.distance(p) for u, q in enumerate(polys) if u != v) for p in free]
        assert min(gaps) >= grow - 1e-6


@pytest.mark.slow
def test_the_flown_split_lawnmowers_are_a_certified_separated_team():
    mission = parse_mission(team_data("team-3-wide-1km-beta-10min"))
    ref = split_lawnmowers(mission)
    flown = split_pattern_team(mission, ref, tries=2)
    assert flown is not None
    sep = mission.team.separation_m
    assert all(p.feasible for p in flown.plans) and len(flown.plans) == 3
    assert min(dense_pair_minima(flown.plans, mission.nominal_duration_s)) >= sep
    assert 0.0 < flown.objective < 1.0
    # real turns and the transits from the starts cost detection: the idealised reference is no worse
    assert flown.objective >= ref.objective - 1e-9


def test_scenario_2_strips_are_too_narrow_for_patterns():
    mission = parse_mission(team_data("team-3-detection-2"))
    assert split_pattern_team(mission, split_lawnmowers(mission), tries=3) is None


def test_water_filling_spreads_the_effort_optimally():
    rng = np.random.default_rng(3)
    f = rng.gamma(0.5, size=200)
    f[:20] = 0.0
    f /= f.sum()
    effort = 25.0
    s = water_filling(f, effort)
    assert s.sum() == pytest.approx(effort, rel=1e-9)
    assert (s >= 0).all() and (s[f == 0] == 0).all()
    # optimality (KKT): every searched cell is left at one level lambda, every unsearched one at or below it
    level = f[s > 0] * np.exp(-s[s > 0])
    assert np.ptp(level) <= 1e-9 * level.max()
    assert (f[s == 0] <= level.max() * (1 + 1e-9)).all()
    j = f @ np.exp(-s)
    for _ in range(50):  # no other spread of the same effort does better
        other = rng.dirichlet(np.ones(len(f))) * effort
        assert f @ np.exp(-other) >= j - 1e-12
    assert water_filling(f, 0.0).sum() == 0.0
    with pytest.raises(ValueError, match="effort must be"):
        water_filling(f, -1.0)


def test_the_team_bound_is_below_the_team_plan_and_the_split_lawnmowers():
    mission = parse_mission(small_team(2, budget_s=3.0))
    bound = team_effort_bound(mission)
    assert len(bound.efforts) == 2 and all(e > 0 for e in bound.efforts)
    result = plan_team(mission, rounds=0)
    assert 0.0 < bound.j_lower <= result.objective
    assert bound.j_lower <= split_lawnmowers(mission).objective
    one = parse_mission(small_team(1))
    assert team_effort_bound(one).j_lower > bound.j_lower  # a second camera's effort lowers the bound
