"""The team's last check: judged where the grid resolves the cameras, against the split patterns flown.

On the 1 km² wide team mission (20 m nodes, 20 m between samples under a 40 m camera) the flown
split-area lawnmowers of the idealised ranking's first layout (lanes 0.75 camera half widths apart, closer
than a turn's diameter, flown in phases) look better on the mission's grid (J 0.388) than the best-ranked
layout with lanes one camera half width apart (0.408), but are worse where the grid resolves the cameras
(0.418 against 0.412 on 10 m nodes, ``TeamJudge``): the team's judgement (``resolved_team_judgement``, which
``plan_team``'s last step reads) must say so on its resolved grid, both ways round, and stay out of a mission
whose own grid resolves the cameras.
"""

from __future__ import annotations

import dataclasses

import pytest
from team_support import team_data

from planner.formats import parse_mission
from planner.patterns import split_lawnmowers
from planner.planning import JUDGE_PER_RANGE, resolved_team_judgement, split_pattern_team
from planner.program import resolution, resolved_mission


@pytest.fixture(scope="module")
def flown():
    mission = parse_mission(team_data("team-3-wide-1km-beta-10min"))
    reference = split_lawnmowers(mission)

    def alone(layout):  # one layout flown (``tries`` alone would also take the best of every lane spacing)
        return split_pattern_team(mission, dataclasses.replace(reference, ranked=(layout,)), tries=1)
    # the layout the full search returns, flown alone: the search (a dozen layouts) costs 8 s of CPU
    best = alone(next(lay for lay in reference.ranked if lay.spacing_factor == 1.0))
    first = alone(reference.ranked[0])
    assert best is not None and first is not None
    assert first.objective < best.objective  # on the mission's grid, where samples threaded through its nodes pay
    assert best.judged_objective < first.judged_objective  # on the judge's 10 m grid
    return mission, best, first


def _pieces(team) -> list:
    return [p.pieces() for p in team.plans]


def test_a_team_worse_than_the_flown_patterns_where_the_grid_resolves_the_cameras_gives_way_to_them(flown) -> None:
    mission, best, first = flown
    judged = resolved_team_judgement(mission, _pieces(first), _pieces(best))
    assert judged is not None
    assert judged.pattern < judged.plan, judged.note
    assert "resolves the cameras (5 m nodes, 5 m between samples)" in judged.where


def test_a_team_better_than_the_flown_patterns_is_kept_and_both_j_are_noted(flown) -> None:
    mission, best, first = flown
    judged = resolved_team_judgement(mission, _pieces(best), _pieces(first))
    assert judged is not None
    assert judged.plan < judged.pattern, judged.note
    # the judgement's J of one team is J of its flights on the resolved grid, whichever side it is on
    again = resolved_team_judgement(mission, _pieces(first), _pieces(best))
    assert again is not None and (again.plan, again.pattern) == pytest.approx((judged.pattern, judged.plan), abs=1e-12)


def test_a_mission_whose_grid_resolves_the_cameras_is_not_judged_again(flown) -> None:
    mission, best, first = flown
    fine = resolved_mission(mission, resolution(mission, per_range=JUDGE_PER_RANGE))
    assert resolved_team_judgement(fine, _pieces(first), _pieces(best)) is None
