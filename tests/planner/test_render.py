"""The plan picture keeps metres equal on both axes, whatever the area's shape."""

import json
from pathlib import Path

import numpy as np
import pytest

from planner import PlanFile, parse_mission
from planner.evaluation import plan_figure, render_plan_png

ROOT = Path(__file__).resolve().parents[2]


def _wide_mission_and_plan(width_m: float, height_m: float):
    m = json.loads((ROOT / "gcs" / "scenarios" / "detection-2-beta.json").read_text())
    m["area"] = {"x_min_m": 0, "x_max_m": width_m, "y_min_m": 0, "y_max_m": height_m}
    m["obstacles"] = [{"kind": "circle", "center_m": [width_m / 2, height_m / 2], "radius_m": height_m / 5}]
    m["target"] = {"kind": "beta", "center_m": [0.75 * width_m, 0.7 * height_m],
                   "extent_m": [width_m / 4, height_m / 3], "alpha": 3}
    m["start"]["position_m"] = [width_m * 0.025, height_m / 2]
    m["goal"]["position_m"] = [width_m * 0.975, height_m / 2]
    plan = PlanFile.model_validate({
        "mission": "wide", "degree": 3, "duration_s": 200.0,
        "control_points_m": [[width_m * 0.025, height_m / 2], [width_m * 0.35, height_m * 0.9],
                             [width_m * 0.65, height_m * 0.9], [width_m * 0.975, height_m / 2]],
        "objective": 0.5, "feasible": True,
        "certificate": {"method": "convex-hull", "speed_max_m_s": 1.0, "speed_min_m_s": 0.0,
                        "turn_rate_max_deg_s": 1.0, "clearance_min_m": 1.0},
        "solver": {"status": "converged", "iterations": 1, "evaluations": 1, "time_s": 0.1}})
    return parse_mission(m), plan


@pytest.mark.parametrize(("width_m", "height_m"), [(2000.0, 1000.0), (1000.0, 2000.0), (200.0, 200.0)])
def test_a_metre_is_as_long_across_as_up(width_m, height_m):
    mission, plan = _wide_mission_and_plan(width_m, height_m)
    fig = plan_figure(mission, plan)
    fig.canvas.draw()
    ax = fig.axes[0]
    origin, one_x, one_y = ax.transData.transform([[0.0, 0.0], [100.0, 0.0], [0.0, 100.0]])
    np.testing.assert_allclose(one_x[0] - origin[0], one_y[1] - origin[1], rtol=1e-6)
    # the circle obstacle is drawn as a circle: its patch spans the same pixels both ways
    circle = next(p for p in ax.patches if type(p).__name__ == "Circle")
    box = circle.get_window_extent()
    np.testing.assert_allclose(box.width, box.height, rtol=1e-3)


def test_the_png_is_written(tmp_path):
    mission, plan = _wide_mission_and_plan(2000.0, 1000.0)
    data = render_plan_png(mission, plan, tmp_path / "plan.png")
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and (tmp_path / "plan.png").read_bytes() == data
