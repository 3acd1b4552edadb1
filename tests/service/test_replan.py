"""The replanned mission: start at the vehicle's pose, the current map as a grid prior,
the remaining duration; everything else kept and the input left untouched."""

from __future__ import annotations

import copy

import numpy as np
from service_helpers import small_mission

from gcs.api.replan import replan_mission
from planner import GridTarget, mission_map, parse_mission


def test_replan_mission_is_a_valid_mission_from_the_current_state():
    mission = small_mission()
    mission["duration_s"] = {"free": True, "min_s": 10, "max_s": 40}
    original = copy.deepcopy(mission)
    values = mission_map(parse_mission(small_mission())).flat
    values = values * 0.0 + (values > 0) / np.count_nonzero(values > 0)  # any valid map
    out = replan_mission(mission, position_m=(120.0, 170.0), heading_deg=-90.0, duration_s=12.5,
                         values=values.tolist())
    assert mission == original  # not mutated
    parsed = parse_mission(out)
    assert parsed.start.position_m == (120.0, 170.0) and parsed.start.heading_deg == 270.0
    assert parsed.duration_s == 12.5 and parsed.goal == parse_mission(original).goal
    assert isinstance(parsed.target, GridTarget) and parsed.target.values == values.tolist()
    assert parsed.obstacles == parse_mission(original).obstacles
    assert out["name"] == f"{original['name']}-replan"
