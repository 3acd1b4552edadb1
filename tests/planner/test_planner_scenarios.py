"""Golden tests: every seed scenario plans feasible, and dense sampling agrees with its certificate."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from planner.formats import load_mission
from planner.planning import plan_mission
from planner.program import build_context

SCENARIOS = sorted((Path(__file__).resolve().parents[2] / "gcs" / "scenarios").glob("*.json"))
GOLDEN = json.loads((Path(__file__).parent / "golden_objectives.json").read_text())
DENSE = 5001


@pytest.fixture(scope="module")
def plans() -> dict:
    out = {}
    for path in SCENARIOS:
        mission = load_mission(path)
        out[mission.name] = (mission, plan_mission(mission))
    return out


@pytest.mark.parametrize("name", [p.stem for p in SCENARIOS])
def test_scenario_plans_certified_and_dense_sampling_agrees(plans: dict, name: str) -> None:
    mission, result = plans[name]
    plan = result.plan
    assert result.success, result.message
    assert plan.feasible and not plan.certificate.violations
    traj = plan.trajectory()
    t = np.linspace(0.0, plan.duration_s, DENSE)
    speed = traj.speed(t)
    cert = plan.certificate
    lim = mission.limits
    assert speed.max() <= cert.speed_max_m_s * (1 + 1e-9) + 1e-9
    assert speed.min() >= cert.speed_min_m_s * (1 - 1e-9) - 1e-9
    assert cert.speed_max_m_s <= lim.v_max_m_s * (1 + 1e-9)
    omega_deg = np.degrees(np.abs(traj.turn_rate(t)))
    assert omega_deg.max() <= cert.turn_rate_max_deg_s * (1 + 1e-9) + 1e-9
    assert cert.turn_rate_max_deg_s <= lim.turn_rate_max_deg_s * (1 + 1e-9)
    accel = np.linalg.norm(traj.acceleration(t), axis=1)
    assert accel.max() <= cert.accel_max_m_s2 * (1 + 1e-9) + 1e-9
    assert cert.accel_max_m_s2 <= accel.max() * (1 + 1e-4) + 1e-6  # and tight
    pos = traj.position(t)
    if mission.obstacles:
        c = mission.circles()
        clearance = (np.linalg.norm(pos[:, None, :] - c[None, :, :2], axis=2) - c[None, :, 2]).min()
        assert clearance >= cert.clearance_min_m - 1e-9
        assert cert.clearance_min_m >= mission.safety_distance_m * (1 - 1e-9)
    if mission.planner.keep_in_area:
        a = mission.area
        assert (pos[:, 0] >= a.x_min_m - 1e-9).all() and (pos[:, 0] <= a.x_max_m + 1e-9).all()
        assert (pos[:, 1] >= a.y_min_m - 1e-9).all() and (pos[:, 1] <= a.y_max_m + 1e-9).all()
    # start conditions: position and heading exactly; goal position exactly
    assert np.allclose(pos[0], mission.start.position_m)
    if mission.start.heading_deg is not None:
        v0 = traj.velocity(np.array([0.0]))[0]
        assert math.isclose(math.atan2(v0[1], v0[0]), mission.start_psi_rad, abs_tol=1e-9)
    if mission.goal is not None:
        assert np.allclose(pos[-1], mission.goal.position_m)


@pytest.mark.parametrize("name", [p.stem for p in SCENARIOS if "detection" in p.stem])
def test_plan_objective_is_design_j(plans: dict, name: str) -> None:
    """J recomputed through the estimator's dense kernels (not the planner's sparse path)."""
    mission, result = plans[name]
    plan = result.plan
    ctx = build_context(mission)
    k_t = mission.planner.time_samples
    t = np.linspace(0.0, plan.duration_s, k_t)
    traj = plan.trajectory()
    u, psi = traj.position(t), traj.heading_psi(t)
    if mission.start.heading_deg is not None:
        psi[0] = mission.start_psi_rad
    cells = ctx.grid.cells_xy
    visible = ~ctx.obstacles.blocks(u, cells)
    r = ctx.sensor.rate(u, psi, cells, visible=visible)
    dt = plan.duration_s / (k_t - 1)
    j = float(ctx.prior.ravel() @ np.exp(-dt * r.sum(axis=0)))
    assert round(plan.objective, 3) == round(j, 3)
    assert abs(plan.objective - j) < 1e-9


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_no_regression_against_golden_objective(plans: dict, name: str) -> None:
    _, result = plans[name]
    golden = GOLDEN[name]
    tolerance = 0.005 if result.plan.objective_kind == "detection" else 0.5  # J, or metres of path
    assert result.plan.objective <= golden + tolerance, f"{name}: {result.plan.objective} vs golden {golden}"


def test_polygon_obstacle_plan_is_certified_against_dense_sampling() -> None:
    from planner.curves import polygon_signed_distance
    from planner.formats import parse_mission

    data = json.loads((SCENARIOS[0].parent / "detection-2-beta.json").read_text())
    data["name"] = "polygon-and-circle"
    data["obstacles"] = [
        {"kind": "polygon", "vertices_m": [[70, 80], [130, 80], [140, 130], [80, 140]]},
        {"kind": "circle", "center_m": [160, 60], "radius_m": 15},
    ]
    mission = parse_mission(data)
    result = plan_mission(mission)
    assert result.success, result.message
    pos = result.plan.trajectory().position(np.linspace(0, result.plan.duration_s, 20001))
    dense = polygon_signed_distance(pos, mission.polygons()[0]).min()
    assert dense >= result.plan.certificate.clearance_min_m - 1e-9
    assert result.plan.certificate.clearance_min_m >= mission.safety_distance_m * (1 - 1e-9)


def test_polygon_clearance_certificate_is_a_lower_bound() -> None:
    from planner.curves import bernstein, polygon_clearance, polygon_signed_distance

    rng = np.random.default_rng(11)
    square = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    for _ in range(30):
        cpts = rng.uniform(-30, 40, size=(6, 2))
        dense = polygon_signed_distance(bernstein.evaluate(cpts, np.linspace(0, 1, 20001)), square).min()
        bound = polygon_clearance(cpts, square)
        assert bound <= max(dense, 0.0) + 1e-9
        if dense > 0.5:
            assert dense - bound < 0.05  # and tight when the curve stays clear
