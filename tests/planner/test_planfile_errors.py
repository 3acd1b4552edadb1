"""A bad plan file is refused with PlanFileError naming the file, the field and the reason."""

import json

import pytest

from planner import PlanFileError, PlannerError, load_plan


def test_a_missing_file_is_named(tmp_path):
    with pytest.raises(PlanFileError, match="cannot read .*absent.json"):
        load_plan(tmp_path / "absent.json")


def test_text_that_is_not_json_is_named_with_its_line(tmp_path):
    path = tmp_path / "plan.json"
    path.write_text('{"mission": "m",\n "degree": }')
    with pytest.raises(PlanFileError, match=r"plan.json: not valid JSON: .* line 2"):
        load_plan(path)


def test_a_bad_field_is_named_and_the_error_is_a_planner_error(tmp_path):
    path = tmp_path / "plan.json"
    path.write_text(json.dumps({
        "mission": "m", "degree": 2, "duration_s": 10.0,
        "control_points_m": [[0, 0], [1, 1]], "objective": 0.5, "feasible": True,
        "certificate": {"method": "convex-hull", "speed_max_m_s": 1.0, "speed_min_m_s": 0.0,
                        "turn_rate_max_deg_s": 1.0, "clearance_min_m": 1.0},
        "solver": {"status": "converged", "iterations": 1, "evaluations": 1, "time_s": 0.1},
    }))
    with pytest.raises(PlanFileError, match="plan.json: degree 2 plan needs 3 control points, got 2") as err:
        load_plan(path)
    assert isinstance(err.value, PlannerError)
