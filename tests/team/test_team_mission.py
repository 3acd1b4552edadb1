"""The team block of mission file v3: loads, defaults, refusals naming the field; old missions unchanged."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest
from team_support import ROOT, team_data

from planner.formats import MissionError, load_mission, parse_mission


def errors_of(data):
    with pytest.raises(MissionError) as exc:
        parse_mission(data)
    return dict(exc.value.errors)


def test_a_team_mission_loads_with_every_vehicle_its_own_mission():
    m = parse_mission(team_data())
    assert m.team_size == 3 and m.team.separation_m == 10.0
    members = m.members()
    assert [x.start.position_m for x in members] == [(5.0, 70.0), (5.0, 100.0), (5.0, 130.0)]
    assert all(x.team is None and x.target == m.target and x.duration_s == m.duration_s for x in members)
    assert m.start == m.team.vehicles[0].start  # the mission's start defaults to the first vehicle's


def test_a_vehicle_may_have_its_own_limits_camera_and_goal():
    d = team_data()
    d["team"]["vehicles"][1].update(vehicle={"v_min_m_s": 0, "v_max_m_s": 8, "turn_rate_max_deg_s": 60},
                                    sensor={"fov_deg": 90, "range_max_m": 30}, goal={"position_m": [190, 40]})
    m = parse_mission(d)
    b = m.member(1)
    assert b.limits.v_max_m_s == 8 and b.sensor.range_max_m == 30 and b.goal.position_m == (190.0, 40.0)
    assert m.member(0).limits.v_max_m_s == 17.0 and m.member(0).goal is None


@pytest.mark.parametrize("path", sorted((ROOT / "gcs" / "scenarios").glob("*.json")))
def test_old_missions_load_unchanged(path: Path):
    m = load_mission(path)
    assert m.team is None and m.team_size == 1 and m.members() == [m]


def test_bad_team_blocks_are_refused_naming_the_field():
    d = team_data()
    d["team"]["vehicles"][1]["start"]["position_m"] = [5, 75]
    d["team"]["vehicles"][2]["name"] = "alpha"
    d["team"]["vehicles"][2]["goal"] = {"position_m": [100, 110]}
    errs = errors_of(d)
    assert "closer than team.separation_m 10" in errs["team.vehicles.1.start.position_m"]
    assert "already the name of vehicle 0" in errs["team.vehicles.2.name"]
    assert "inside an obstacle" in errs["team.vehicles.2.goal.position_m"]


@pytest.mark.parametrize(("change", "field", "reason"), [
    (lambda d: d.update(version=2), "team", "needs mission file version 3"),
    (lambda d: d.update(start={"position_m": [5, 100]}), "start", "must be the first vehicle's"),
    (lambda d: d["team"].update(separation_m=0), "team.separation_m", "greater than 0"),
    (lambda d: d["team"].update(vehicles=[]), "team.vehicles", "at least 1 item"),
    (lambda d: d["team"]["vehicles"][0].update(speed=3), "team.vehicles.0.speed", "unknown key"),
    (lambda d: d["team"]["vehicles"][1].update(vehicle={"preset": "dji-matrice-100", "endurance_s": 20}),
     "team.vehicles.1.vehicle.endurance_s", "longer than the vehicle's endurance"),
    (lambda d: d["team"]["vehicles"][2]["start"].update(position_m=[500, 0]), "team.vehicles.2.start.position_m",
     "outside the area"),
    (lambda d: d.update(duration_s={"free": True, "min_s": 10, "max_s": 40}), "duration_s", "fixed duration"),
    (lambda d: d.update(version=4), "version", "version 4 is newer than this reader knows (version 3)"),
])
def test_each_bad_field_is_named(change, field, reason):
    d = copy.deepcopy(team_data())
    change(d)
    errs = errors_of(d)
    assert field in errs, errs
    assert reason in errs[field]


def test_the_team_scenarios_are_valid_json_missions():
    for path in sorted((ROOT / "gcs" / "scenarios" / "team").glob("*.json")):
        m = load_mission(path)
        assert m.team_size == 3, path
        json.dumps(m.model_dump(mode="json"))
