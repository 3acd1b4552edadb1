"""The team's last check: judged where the grid resolves the cameras, against the split patterns flown.

On the 1 km² wide team mission (20 m nodes, 20 m between samples under a 40 m camera) the flown
split-area lawnmowers of the idealised ranking's first layout (lanes closer than a turn's
diameter: J 0.54 on the mission's grid) are far worse than the best of the layouts
``split_pattern_team`` flies (0.48): the guard must say so on the resolved grid, both ways round,
and stay out of a mission whose own grid resolves the cameras.
"""

from __future__ import annotations

import dataclasses

import pytest
from team_support import team_data

from planner.formats import parse_mission
from planner.patterns import split_lawnmowers
from planner.planning import split_pattern_team
from planner.planning.pattern_guard import JUDGE_PER_RANGE
from planner.planning.team import _resolved_guard
from planner.program import resolution, resolved_mission


@pytest.fixture(scope="module")
def flown():
    mission = parse_mission(team_data("team-3-wide-1km-beta-10min"))
    reference = split_lawnmowers(mission)
    best = split_pattern_team(mission, reference)
    # the first layout alone (``tries`` also takes the best of every lane spacing)
    first = split_pattern_team(mission, dataclasses.replace(reference, ranked=reference.ranked[:1]), tries=1)
    assert best is not None and first is not None
    assert best.objective < first.objective
    return mission, best, first


def test_a_team_worse_than_the_flown_patterns_where_the_grid_resolves_the_cameras_gives_way_to_them(flown) -> None:
    mission, best, first = flown
    judged = _resolved_guard(mission, list(first.plans), best)
    assert judged is not None
    patterns_better, note = judged
    assert patterns_better, note
    assert note.startswith("the split-area lawnmowers flown are returned") and "5 m nodes" in note


def test_a_team_better_than_the_flown_patterns_is_kept_and_both_j_are_noted(flown) -> None:
    mission, best, first = flown
    judged = _resolved_guard(mission, list(best.plans), first)
    assert judged is not None
    patterns_better, note = judged
    assert not patterns_better, note
    assert "the team 0." in note and "the split-area lawnmowers flown 0." in note


def test_a_mission_whose_grid_resolves_the_cameras_is_not_judged_again(flown) -> None:
    mission, best, first = flown
    fine = resolved_mission(mission, resolution(mission, per_range=JUDGE_PER_RANGE))
    assert _resolved_guard(fine, list(first.plans), best) is None
