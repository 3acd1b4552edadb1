"""One detection curve over time for the CLI and the demo: it ends at the plan's J, line of sight included."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from estimator.obstacles import Obstacles
from gcs.cli.simulate_cmd import _miss_curve
from gcs.demo_flow import plan_detection
from planner.evaluation import exposure_by_time
from planner.formats import load_mission, load_plan, plan_to_dict
from planner.program import build_context

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def beta():
    mission = load_mission(ROOT / "gcs" / "scenarios" / "detection-2-beta.json")
    plan = load_plan(ROOT / "tests" / "data" / "detection-2-beta.plan.json")
    return mission, plan, build_context(mission)


def test_the_cli_curve_ends_at_the_plans_j_and_never_rises(beta) -> None:
    mission, plan, ctx = beta
    times = np.linspace(0.0, plan.duration_s, mission.planner.time_samples)
    traj = plan.trajectory()
    psi = traj.heading_psi(times)
    psi[0] = mission.start_psi_rad
    curve = _miss_curve(ctx, traj, times, psi)
    assert curve[-1] == pytest.approx(plan.objective, rel=1e-6)
    assert (np.diff(curve) <= 1e-15).all() and curve[0] <= 1.0


def test_the_demo_uses_the_same_curve_with_line_of_sight(beta) -> None:
    mission, plan, ctx = beta
    data = json.loads((ROOT / "gcs" / "scenarios" / "detection-2-beta.json").read_text())
    cells = ctx.grid.cells_xy
    searched = plan_detection(data, plan_to_dict(plan), cells)
    # prior-weighted miss of the demo's per-cell detection is the plan's J
    assert float((1.0 - searched) @ ctx.prior.ravel()) == pytest.approx(plan.objective, rel=1e-6)
    times = np.linspace(0.0, plan.duration_s, mission.planner.time_samples)
    blind = exposure_by_time(plan.trajectory(), times, sensor=ctx.sensor, obstacles=Obstacles(), cells_xy=cells,
                             start_psi_rad=mission.start_psi_rad)
    hidden = (1.0 - np.exp(-blind[-1])) - searched
    assert hidden.min() >= -1e-12 and hidden.max() > 1e-3  # some cells sit behind the obstacle


def test_too_few_times_are_rejected(beta) -> None:
    _, plan, ctx = beta
    with pytest.raises(ValueError, match="at least 2"):
        exposure_by_time(plan.trajectory(), np.array([0.0]), sensor=ctx.sensor, obstacles=ctx.obstacles,
                         cells_xy=ctx.grid.cells_xy)
