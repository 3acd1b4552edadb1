"""The map a search plans on (given no detection yet) and the replan's frame-by-frame J, against oracles."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from estimator import motion
from estimator.correction import footprints
from estimator.grid import Grid
from estimator.map import ProbabilityMap, Scan
from estimator.obstacles import Obstacles
from estimator.sensor import SensorModel
from planner.curves import Trajectory
from planner.formats import load_mission
from planner.program import FrameMissObjective, build_context
from planner.replanning import UndetectedMap

SCENARIOS = Path(__file__).resolve().parents[2] / "gcs" / "scenarios"
SENSOR = SensorModel.from_degrees(fov_deg=120, range_min_m=0, range_max_m=20, shape_alpha=3, false_alarm_ratio=0.1)


def small_world() -> tuple[Grid, Obstacles, np.ndarray]:
    grid = Grid(x_min_m=0.0, x_max_m=40.0, y_min_m=0.0, y_max_m=40.0, n=9)
    obstacles = Obstacles(circles=np.array([[30.0, 30.0, 4.0]]))
    free = obstacles.free_mask(grid).reshape(-1)
    prior = np.where(free, np.linspace(1.0, 2.0, grid.size), 0.0)
    return grid, obstacles, prior / prior.sum()


def scans_with_detections() -> list[Scan]:
    poses = [((5.0, 20.0), 0.0), ((12.0, 22.0), 0.3), ((20.0, 20.0), -0.2)]
    dets = [np.array([[15.0, 20.0]]), np.zeros((0, 2)), np.array([[25.0, 20.0], [30.0, 15.0]])]
    return [Scan(time_s=float(k), vehicle_xy_m=np.array(p), psi_rad=psi, detections_xy_m=d)
            for k, ((p, psi), d) in enumerate(zip(poses, dets, strict=True))]


def oracle_fixed_target(grid: Grid, obstacles: Obstacles, prior: np.ndarray, scans: list[Scan]) -> np.ndarray:
    """P(target in j | scans, no true detection) by the definition: each hypothesis j's likelihood, cell by cell."""
    post = prior.copy()
    for scan in scans:
        fp = footprints(SENSOR, obstacles, grid, scan.vehicle_xy_m[None, :], np.array([scan.psi_rad]))[0]
        reported = set(grid.cell_index(scan.detections_xy_m).tolist())
        for j in range(grid.size):  # the loop oracle: every hypothesis, every cell in view
            like = 1.0
            for c, p_d, p_f in zip(fp.cells, fp.p_d, fp.p_f, strict=True):
                y = int(c) in reported
                if c == j:
                    like *= 0.0 if y else 1.0 - p_d  # a report here would have been the detection
                else:
                    like *= p_f if y else 1.0 - p_f
            post[j] *= like
    return post / post.sum()


def test_fixed_target_matches_the_definition_and_ignores_false_detections() -> None:
    grid, obstacles, prior = small_world()
    scans = scans_with_detections()
    u = UndetectedMap(grid, prior, sensor=SENSOR, obstacles=obstacles)
    live = ProbabilityMap(grid, prior, sensor=SENSOR, obstacles=obstacles)
    for scan in scans:
        u.assimilate(scan)
        live.assimilate(scan)
    assert_allclose(u.flat, oracle_fixed_target(grid, obstacles, prior, scans), rtol=1e-12, atol=1e-15)
    detected = grid.cell_index(scans[0].detections_xy_m)[0]
    # the live map's peak is the reported cell; the undetected map holds no mass there
    assert live.peak().cell_index == detected and u.flat[detected] == 0.0
    assert u.flat.sum() == pytest.approx(1.0, abs=1e-12)


def test_moving_target_predicts_with_the_maps_random_walk() -> None:
    grid, obstacles, prior = small_world()
    speed = 5.0  # one step per second on 5 m cells
    u = UndetectedMap(grid, prior, sensor=SENSOR, obstacles=obstacles, target_speed_max_m_s=speed)
    scan = Scan(time_s=2.5, vehicle_xy_m=np.array([10.0, 10.0]), psi_rad=0.5)
    u.assimilate(scan)
    a = motion.transition_matrix(obstacles.free_mask(grid))
    want = a @ (a @ prior)  # steps at t = 1 and 2
    fp = footprints(SENSOR, obstacles, grid, scan.vehicle_xy_m[None, :], np.array([scan.psi_rad]))[0]
    want[fp.cells] *= (1.0 - fp.p_d) / (1.0 - fp.p_f)
    assert_allclose(u.flat, want / want.sum(), rtol=1e-12)
    assert u.time_s == 2.5
    with pytest.raises(Exception, match="older"):
        u.assimilate(Scan(time_s=1.0, vehicle_xy_m=np.array([0.0, 0.0]), psi_rad=0.0))
    assert_allclose(u.flat, want / want.sum(), rtol=1e-12)  # a refused scan changes nothing


@pytest.fixture(scope="module")
def frames_case():
    mission = load_mission(SCENARIOS / "detection-3-unknown-tf30-ks41.json")
    ctx = build_context(mission)
    rng = np.random.default_rng(7)
    flat = ctx.prior.ravel() * rng.uniform(0.5, 1.5, ctx.grid.size)
    flat /= flat.sum()
    times = 6.0 + np.linspace(0.0, 12.0, 17)  # 0.75 s frames from the switch at 6 s
    steps = motion.steps_at(times, dx_m=ctx.grid.dx_m, speed_max_m_s=mission.target.speed_max_m_s)
    a = motion.transition_matrix(ctx.free)
    objective = FrameMissObjective(degree=6, time_samples=times.size, sensor=ctx.sensor, obstacles=ctx.obstacles,
                                   cells_xy=ctx.grid.cells_xy, weights=flat, grid=ctx.grid, steps=steps, free=ctx.free)
    cpts = np.array([[40.0, 60.0], [55.0, 62.0], [70.0, 50.0], [90.0, 45.0], [110.0, 60.0], [125.0, 80.0],
                     [140.0, 70.0]])
    return ctx, flat, times, steps, a, objective, cpts


def test_frame_objective_is_the_maps_forecast_of_a_miss(frames_case) -> None:
    ctx, flat, times, steps, a, objective, cpts = frames_case
    traj = Trajectory(cpts, 12.0)
    t = times - times[0]
    prints = footprints(ctx.sensor, ctx.obstacles, ctx.grid, traj.position(t), traj.heading_psi(t))
    u = flat.copy()
    for k in range(1, times.size):  # predict then miss, frame by frame, as the map and the simulator do
        for _ in range(int(steps[k])):
            u = a @ u
        u[prints[k].cells] *= 1.0 - prints[k].p_d
    assert steps[1:].sum() == 12  # the target moves while the horizon is flown
    assert objective.value(cpts, 12.0) == pytest.approx(u.sum(), rel=1e-12)
    assert objective.value_of_poses(traj.position(t), traj.heading_psi(t), 12.0) == pytest.approx(u.sum(), rel=1e-12)


def test_frame_objective_gradient_matches_finite_differences(frames_case) -> None:
    *_, objective, cpts = frames_case
    grad = objective.evaluate(cpts, 12.0).grad_cpts
    h = 1e-5
    for i, d in [(1, 0), (2, 1), (3, 0), (4, 1), (6, 0), (5, 1)]:
        up, down = cpts.copy(), cpts.copy()
        up[i, d] += h
        down[i, d] -= h
        fd = (objective.value(up, 12.0) - objective.value(down, 12.0)) / (2 * h)
        assert grad[i, d] == pytest.approx(fd, rel=1e-4, abs=1e-9), (i, d)
    assert math.isfinite(objective.evaluate(cpts, 12.0).value)


def test_a_moving_targets_tail_enters_as_terminal_weights(frames_case) -> None:
    """J over 12 s equals J over the first 6 s with the last 6 s's miss chances as terminal weights."""
    ctx, flat, times, steps, a, objective, cpts = frames_case
    traj = Trajectory(cpts, 12.0)
    t = times - times[0]
    want = objective.value_of_poses(traj.position(t), traj.heading_psi(t), 12.0)
    common = {"degree": 6, "sensor": ctx.sensor, "obstacles": ctx.obstacles, "cells_xy": ctx.grid.cells_xy,
              "grid": ctx.grid, "free": ctx.free}
    late = FrameMissObjective(time_samples=9, weights=flat, steps=steps[8:], **common)
    terminal = late.miss_weights_of_poses(traj.position(t[8:]), traj.heading_psi(t[8:]))
    early = FrameMissObjective(time_samples=9, weights=flat, steps=steps[:9], terminal=terminal, **common)
    assert early.value_of_poses(traj.position(t[:9]), traj.heading_psi(t[:9]), 6.0) == pytest.approx(want, rel=1e-12)
    # and J is linear in the map: the terminal weights are its gradient
    assert terminal @ flat == pytest.approx(late.value_of_poses(traj.position(t[8:]), traj.heading_psi(t[8:]), 6.0),
                                            rel=1e-12)
