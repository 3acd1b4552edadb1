"""Plans that scale with the flight: sparse J, segments that follow the path, windows of segments."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose
from pydantic import ValidationError

from estimator.grid import Grid
from estimator.obstacles import Obstacles
from estimator.sensor import SensorModel
from planner.curves import CompositeTrajectory
from planner.formats import PlannerOptions, parse_mission
from planner.planning import (
    CompositeLayout,
    auto_composite_count,
    fit_sparse,
    long_plan,
    make_layout,
    optimise,
    plan_mission,
    windowed,
)
from planner.program import DetectionObjective, build_context

ROOT = Path(__file__).resolve().parents[2]


def wide_mission(**planner: object):
    """A small wide-area mission: 600 m square, 4 minutes at 10 m/s (2.4 km of path), a 40 m camera."""
    data = json.loads((ROOT / "gcs" / "scenarios" / "wide" / "wide-1km-beta-10min.json").read_text())
    data.update(name="wide-small", area={"x_min_m": 0, "x_max_m": 600, "y_min_m": 0, "y_max_m": 600},
                duration_s=240.0, target={"kind": "beta_area", "mode_m": [380, 400], "alpha": [3, 3]})
    data["planner"].update(grid_points=31, time_samples=121, time_budget_s=4.0)
    data["planner"].update(planner)
    return parse_mission(data)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sparse_j_and_gradient_equal_the_dense_ones(seed: int) -> None:
    """The grid's windowed pair search (each sample gathers the nodes within range_max) against every
    (sample, cell) pair: J and dJ/dP agree to 1e-12 on random composite curves at the wide scale."""
    rng = np.random.default_rng(seed)
    grid = Grid(0.0, 1000.0, 0.0, 1000.0, 51)
    weights = rng.uniform(0.0, 1.0, grid.size)
    weights /= weights.sum()
    sensor = SensorModel(fov_rad=math.radians(90), range_min_m=0.0, range_max_m=40.0, shape_alpha=3.0,
                         false_alarm_ratio=0.1)
    layout = CompositeLayout(degree=6, fractions=(0.25,) * 4, start_m=np.array([20.0, 20.0]), psi0_rad=0.7,
                             goal_m=None)
    tf = 200.0
    bases = layout.sample_matrices(np.linspace(0.0, tf, 101), tf)
    common = dict(degree=6, time_samples=101, sensor=sensor, cells_xy=grid.cells_xy, weights=weights,
                  start_psi_rad=0.7, sample_bases=bases)
    for obstacles in (Obstacles(), Obstacles(circles=np.array([[500.0, 500.0, 30.0]]))):
        sparse = DetectionObjective(obstacles=obstacles, grid=grid, **common)
        dense = DetectionObjective(obstacles=obstacles, grid=None, **common)
        for _ in range(3):
            z = rng.uniform(0.0, 1000.0, layout.n_points_vars)
            z[0] = 30.0
            cpts = layout.control_points(z)
            a, b = sparse.evaluate(cpts, tf), dense.evaluate(cpts, tf)
            assert a.value < 1.0 - 1e-3  # the camera sees some mass
            assert abs(a.value - b.value) <= 1e-12
            assert np.abs(a.grad_cpts - b.grad_cpts).max() <= 1e-12
            assert abs(a.grad_duration - b.grad_duration) <= 1e-12


def test_auto_segments_follow_the_path() -> None:
    counts = {}
    for minutes in (4, 10, 20, 30):
        m = wide_mission()
        m = m.model_copy(update={"duration_s": 60.0 * minutes})
        counts[minutes] = auto_composite_count(build_context(m))
    assert counts == {4: 17, 10: 40, 20: 80, 30: 120}  # one segment per 150 m of path at v_max
    thesis = parse_mission(json.loads((ROOT / "gcs" / "scenarios" / "detection-2-beta.json").read_text()))
    thesis = thesis.model_copy(update={"planner": thesis.planner.model_copy(update={"segments": "auto"})})
    assert auto_composite_count(build_context(thesis)) == round(17.0 * 30 / 60)  # short flights: as before


def test_segments_limit_is_named() -> None:
    assert PlannerOptions(segments=400).segments == 400
    with pytest.raises(ValidationError, match="between 1 and 400"):
        PlannerOptions(segments=401)


def _long_setup(segments: int = 17):
    ctx = build_context(wide_mission())
    layout = make_layout(ctx, segments, 6)
    long = long_plan(ctx, layout)
    rng = np.random.default_rng(5)
    tf = ctx.mission.nominal_duration_s
    dense = np.linspace(0.0, tf, 8 * segments * 7)
    path = np.stack([300.0 + 250.0 * np.sin(dense / 40.0), 300.0 + 250.0 * np.sin(dense / 57.0 + 0.3)], axis=1)
    path[:, 0] += 20.0 - path[0, 0]
    path[:, 1] += 20.0 - path[0, 1]
    z = fit_sparse(layout, dense, np.clip(path, 0.0, 600.0), tf)
    return ctx, layout, long, z, rng


def _full_j(long, z: np.ndarray) -> float:
    exposure = long.exposure(long.layout.control_points(z), np.arange(len(long.times_s)))
    return float(long.weights @ np.exp(-exposure))


def test_window_j_is_the_plans_j_and_its_gradient_is_exact() -> None:
    _, layout, long, z, rng = _long_setup()
    exposure = long.exposure(layout.control_points(z), np.arange(len(long.times_s)))
    win = long.window(z, 6, 4, exposure)
    assert set(win.segs) == set(range(6, 11))  # its own four, and the next one's first three points
    w0 = z[win.cols] + rng.normal(scale=3.0, size=len(win.cols))
    full = z.copy()
    full[win.cols] = w0
    assert abs(win.value(w0) - _full_j(long, full)) <= 1e-12
    value, grad = win.fun(w0)
    assert abs(value - _full_j(long, full)) <= 1e-12
    eps = 1e-5
    fd = np.empty(len(w0))
    for i in range(len(w0)):
        plus, minus = full.copy(), full.copy()
        plus[win.cols[i]] += eps
        minus[win.cols[i]] -= eps
        fd[i] = (_full_j(long, plus) - _full_j(long, minus)) / (2 * eps)
    assert_allclose(grad, fd, atol=2e-7)


def test_windows_keep_the_joins_c2_and_never_worsen_the_plan() -> None:
    ctx, layout, long, z0, _ = _long_setup()
    import time

    z, stats = optimise(long, z0, deadline=time.perf_counter() + 3.0, should_stop=None)
    assert stats["windows"] >= 1 and stats["accepted"] >= 1
    tf = ctx.mission.nominal_duration_s
    traj = CompositeTrajectory.from_pieces(list(zip(layout.split_segments(layout.control_points(z)),
                                                    layout.durations(tf), strict=True)))
    for k in range(layout.segments - 1):
        left, right = traj.segments[k], traj.segments[k + 1]
        for what in ("position", "velocity", "acceleration"):
            a, b = getattr(left, what)(np.array([left.duration_s])), getattr(right, what)(np.array([0.0]))
            assert np.abs(a - b).max() <= 1e-8 * (1.0 + float(np.abs(left.cpts).max())), (k, what)
    assert np.allclose(traj.position(np.array([0.0])), [ctx.mission.start.position_m], atol=1e-9)
    v0 = traj.velocity(np.array([0.0]))[0]
    assert abs(math.atan2(v0[1], v0[0]) - ctx.mission.start_psi_rad) < 1e-9
    # the start violates the limits: windows take it towards feasibility before they lower J
    win = long.window(z0, 0, layout.segments, np.zeros_like(long.weights))
    after = long.window(z, 0, layout.segments, np.zeros_like(long.weights))
    v_before = max(0.0, -win.cons(z0[win.cols])[0].min())
    v_after = max(0.0, -after.cons(z[after.cols])[0].min())
    assert v_after <= v_before
    if v_before <= 1e-6:
        assert _full_j(long, z) <= _full_j(long, z0)


def test_a_long_plan_is_certified_against_dense_sampling() -> None:
    mission = wide_mission(segments="auto")
    result = plan_mission(mission)
    plan = result.plan
    assert result.success, result.message
    # the windowed plan within its 4 s of wall time (17 segments, solved on the 10 m grid that resolves the
    # camera); when the windows do not reach a certified point in the budget (a busy machine) their start,
    # the 17-segment sweep, is returned, or the certified pattern when it is better
    assert len(plan.segments) == 17 or "pattern" in result.message, result.message
    if "pattern" not in result.message:
        assert any(n.startswith("optimised on a grid that resolves the camera (10 m nodes") for n in plan.solver.notes)
    assert plan.solver.time_s <= mission.planner.time_budget_s * 1.5 + 2.0
    traj = plan.trajectory()
    t = np.linspace(0.0, plan.duration_s, 20001)
    cert, lim = plan.certificate, mission.limits
    assert traj.speed(t).max() <= cert.speed_max_m_s * (1 + 1e-9) <= lim.v_max_m_s * (1 + 1e-9)
    assert np.degrees(np.abs(traj.turn_rate(t))).max() <= cert.turn_rate_max_deg_s * (1 + 1e-9) + 1e-9
    assert cert.turn_rate_max_deg_s <= lim.turn_rate_max_deg_s * (1 + 1e-9)
    pos = traj.position(t)
    assert pos.min() >= -1e-9 and pos.max() <= 600.0 + 1e-9
    # J reported is J of the plan on every cell
    ctx = build_context(mission)
    k_t = mission.planner.time_samples
    ts = np.linspace(0.0, plan.duration_s, k_t)
    u, psi = traj.position(ts), traj.heading_psi(ts)
    r = ctx.sensor.rate(u, psi, ctx.grid.cells_xy)
    j = float(ctx.prior.ravel() @ np.exp(-(plan.duration_s / (k_t - 1)) * r.sum(axis=0)))
    assert abs(plan.objective - j) < 1e-9
    # and the plan is no worse than the sweep the windows started from
    start = [t for t in result.tried if not t["guess"].startswith("windowed")]
    assert start and (not start[0]["feasible"] or plan.objective <= start[0]["objective"] + 1e-12)


def test_batched_dynamics_rows_equal_the_single_curve_rows() -> None:
    from planner.program import Dynamics

    rng = np.random.default_rng(9)
    dyn = Dynamics(degree=6, hull_degree=20, v_min_m_s=0.0, v_max_m_s=10.0, omega_max_rad_s=math.radians(45))
    segs = rng.uniform(0.0, 200.0, size=(5, 7, 2))
    durations = rng.uniform(5.0, 20.0, size=5)
    values, grads = windowed.dynamics_rows(dyn, segs, durations)
    for i in range(5):  # the loop oracle
        g, dg, _ = dyn.rows(segs[i], float(durations[i]))
        assert_allclose(values[i], g, rtol=1e-12, atol=1e-12)
        assert_allclose(grads[i], dg, rtol=1e-12, atol=1e-12)


def test_many_segments_need_the_detection_objective() -> None:
    from planner.formats import MissionError

    data = json.loads((ROOT / "gcs" / "scenarios" / "obstacle-1-n4.json").read_text())
    data["planner"].update(segments=17, degree=6)
    with pytest.raises(MissionError, match="planner.segments.*window at a time"):
        parse_mission(data)
    data["planner"].update(segments=16)
    assert parse_mission(data).planner.segments == 16
