"""Bad mission files are rejected with the field and the reason, never a traceback."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

from planner.formats import MissionError, load_mission, parse_mission

BASE = json.loads((Path(__file__).resolve().parents[2] / "gcs" / "scenarios" / "detection-2-beta.json").read_text())


def mutate(change) -> dict:
    data = copy.deepcopy(BASE)
    change(data)
    return data


CASES = [
    ("start inside obstacle", lambda d: d["start"].update(position_m=[100, 110]), "start.position_m", "inside an obstacle"),
    ("start too close", lambda d: d["start"].update(position_m=[100, 79.5]), "start.position_m", "closer than safety_distance_m"),
    ("goal outside area", lambda d: d["goal"].update(position_m=[250, 100]), "goal.position_m", "outside the area"),
    ("v_max <= v_min", lambda d: d.update(vehicle={"v_min_m_s": 5, "v_max_m_s": 5, "turn_rate_max_deg_s": 90}), "vehicle", "must exceed v_min_m_s"),
    ("negative radius", lambda d: d["obstacles"][0].update(radius_m=-1), "obstacles.0.radius_m", "greater than 0"),
    ("NaN", lambda d: d["obstacles"][0].update(center_m=[float("nan"), 3]), "obstacles.0.center_m.0", "finite"),
    ("unknown key", lambda d: d.update(colour="red"), "colour", "unknown key"),
    ("unknown nested key", lambda d: d["planner"].update(degre=5), "planner.degre", "unknown key"),
    ("wrong grid size", lambda d: d.update(target={"kind": "grid", "values": [1.0] * 100}), "target.values", "needs 1681 values"),
    ("degree too low", lambda d: d["planner"].update(degree=2), "planner.degree", "needs degree >= 3"),
    ("elevation below 2n-2", lambda d: d["planner"].update(degree=8, elevation_degree=10), "planner.elevation_degree", "at least"),
    ("bad target kind", lambda d: d.update(target={"kind": "maybe"}), "target", "does not match"),
    ("concave polygon", lambda d: d["obstacles"].append({"kind": "polygon", "vertices_m": [[0, 0], [40, 0], [20, 5], [40, 40], [0, 40]]}), "obstacles.1.vertices_m", "concave no-fly zone needs mission file version 2"),
    ("self-intersecting polygon", lambda d: d["obstacles"].append({"kind": "polygon", "vertices_m": [[0, 0], [40, 40], [40, 0], [0, 40]]}), "obstacles.1.vertices_m", "self-intersection at [20"),
    ("free duration reversed", lambda d: d.update(duration_s={"free": True, "min_s": 30, "max_s": 10}), "duration_s", "must exceed min_s"),
    ("missing target", lambda d: d.pop("target"), "target", "required"),
    ("string for number", lambda d: d.update(flight_altitude_m="high"), "flight_altitude_m", "valid number"),
]


@pytest.mark.parametrize("label, change, field, reason", CASES, ids=[c[0] for c in CASES])
def test_bad_mission_rejected_with_field_and_reason(label: str, change, field: str, reason: str) -> None:
    with pytest.raises(MissionError) as err:
        parse_mission(mutate(change))
    fields = [f for f, _ in err.value.errors]
    assert field in fields, err.value.errors
    assert any(reason in r for f, r in err.value.errors if f == field), err.value.errors


def test_all_scenarios_parse(scenario_dir: Path) -> None:
    names = [load_mission(p).name for p in sorted(scenario_dir.glob("*.json"))]
    assert len(names) == 23  # the 21 seed cases, a grid-prior case and scenario 2 for a stock vehicle


def test_file_errors(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(MissionError, match="not valid JSON"):
        load_mission(bad)
    with pytest.raises(MissionError, match="cannot read"):
        load_mission(tmp_path / "missing.json")


def test_heading_conversion() -> None:
    m = parse_mission(BASE)
    assert m.start_psi_rad == pytest.approx(0.0)  # compass 90 deg = east = +x
    north = parse_mission(mutate(lambda d: d["start"].update(heading_deg=0)))
    assert north.start_psi_rad == pytest.approx(1.5707963267948966)


# Strict numbers and sane magnitudes -----------------------------------------------------

NUMBER_CASES = [
    ("degree true", lambda d: d["planner"].update(degree=True), "planner.degree", "not a boolean"),
    ("heading false", lambda d: d["start"].update(heading_deg=False), "start.heading_deg", "not a boolean"),
    ("duration true", lambda d: d.update(duration_s=True), "duration_s", "not a boolean"),
    ("duration 1e9", lambda d: d.update(duration_s=1e9), "duration_s", "less than or equal to 10800"),
    ("free duration 1e9", lambda d: d.update(duration_s={"free": True, "min_s": 5, "max_s": 1e9}),
     "duration_s.max_s", "less than or equal to 10800"),
    ("max_evaluations 2**31", lambda d: d["planner"].update(max_evaluations=2147483648),
     "planner.max_evaluations", "less than or equal to 1000000"),
    ("max_evaluations 1e12", lambda d: d["planner"].update(max_evaluations=1e12),
     "planner.max_evaluations", "whole number"),
    ("time_budget 1e9", lambda d: d["planner"].update(time_budget_s=1e9), "planner.time_budget_s",
     "less than or equal to 3600"),
    ("grid_points true", lambda d: d["planner"].update(grid_points=True), "planner.grid_points", "not a boolean"),
    ("numeric string", lambda d: d.update(flight_altitude_m="20"), "flight_altitude_m", "valid number"),
    ("keep_in_area 1", lambda d: d["planner"].update(keep_in_area=1), "planner.keep_in_area", "valid boolean"),
    ("area 1e9 wide", lambda d: d["area"].update(x_max_m=1e9), "area.x_max_m", "less than or equal to 100000"),
    ("point false", lambda d: d["start"].update(position_m=[5, False]), "start.position_m.1", "not a boolean"),
    ("radius 1e12", lambda d: d["obstacles"][0].update(radius_m=1e12), "obstacles.0.radius_m", "less than or equal"),
    ("speed 1e6", lambda d: d.update(vehicle={"v_min_m_s": 0, "v_max_m_s": 1e6, "turn_rate_max_deg_s": 90}),
     "vehicle.v_max_m_s", "less than or equal to 200"),
    ("ragged grid rows", lambda d: d.update(target={"kind": "grid", "values": [[1.0] * 41] * 40}),
     "target.values", "got 40 rows of lengths 41"),
    ("grid rows of the wrong size", lambda d: d.update(target={"kind": "grid", "values": [[1.0] * 20] * 20}),
     "target.values", "needs 1681 values"),
]


@pytest.mark.parametrize("label, change, field, reason", NUMBER_CASES, ids=[c[0] for c in NUMBER_CASES])
def test_numbers_are_strict_and_bounded(label: str, change, field: str, reason: str) -> None:
    with pytest.raises(MissionError) as err:
        parse_mission(mutate(change))
    assert [f for f, _ in err.value.errors] == [field], err.value.errors
    assert reason in err.value.errors[0][1], err.value.errors


def test_ints_are_accepted_where_floats_are_expected() -> None:
    m = parse_mission(mutate(lambda d: d.update(duration_s=30, flight_altitude_m=20)))
    assert m.duration_s == 30.0 and isinstance(m.flight_altitude_m, float)
    assert parse_mission(mutate(lambda d: d["planner"].update(time_budget_s=5))).planner.time_budget_s == 5.0


def test_grid_prior_as_rows_equals_the_flat_list() -> None:
    rows = [[float((i * 7 + j * 3) % 5) for j in range(41)] for i in range(41)]
    flat = [v for row in rows for v in row]
    nested = parse_mission(mutate(lambda d: d.update(target={"kind": "grid", "values": rows})))
    plain = parse_mission(mutate(lambda d: d.update(target={"kind": "grid", "values": flat})))
    assert nested.target == plain.target


def test_shared_scenarios_still_validate() -> None:
    shared = Path(__file__).resolve().parents[3] / "shared" / "scenarios"
    if not shared.is_dir():
        pytest.skip(f"{shared} is absent (the seed scenarios live beside the checkout)")
    files = sorted(shared.glob("*.json"))
    assert files
    for path in files:
        load_mission(path)


def test_the_largest_max_evaluations_still_iterates() -> None:
    """SLSQP's iteration count is a Fortran int32: 2**31 stopped it after 0 iterations with a
    poor J. The schema's largest value plans as well as the default."""
    from planner.planning import plan_mission

    def small(**opts):
        return parse_mission(mutate(lambda d: d["planner"].update(
            grid_points=21, time_samples=21, elevation_degree=20, **opts)))

    default = plan_mission(small())
    largest = plan_mission(small(max_evaluations=1_000_000))
    assert default.success and largest.success
    assert largest.objective == pytest.approx(default.objective, abs=1e-6)
