"""The lower bound on J (planner.evaluation.bounds) against brute force: no sampled pose, path or lawnmower beats it."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from estimator.sensor import SensorModel
from planner.evaluation import (
    box_upper,
    detection_bound,
    lattice_rate_sum_max,
    seen_cells_max,
)
from planner.formats import parse_mission
from planner.patterns import lawnmower
from planner.program import build_context, objective_for

SCENARIOS = Path(__file__).resolve().parents[2] / "gcs" / "scenarios"
CAMERA = SensorModel.from_degrees(fov_deg=120, range_min_m=0, range_max_m=20, shape_alpha=3, false_alarm_ratio=0.1)
RING = SensorModel.from_degrees(fov_deg=70, range_min_m=4, range_max_m=12, shape_alpha=2.5, false_alarm_ratio=0.0)


def lattice_sums(sensor: SensorModel, poses: np.ndarray, psi: np.ndarray, dx: float, dy: float,
                 exposure_s: float | None = None) -> np.ndarray:
    """Direct sum of the rate (or of 1 - exp(-exposure_s r)) over every lattice node in reach, pose by pose."""
    ni, nj = math.ceil(sensor.range_max_m / dx) + 3, math.ceil(sensor.range_max_m / dy) + 3
    ii, jj = np.meshgrid(np.arange(-ni, ni + 1), np.arange(-nj, nj + 1))
    nodes = np.stack([ii.ravel() * dx, jj.ravel() * dy], axis=1)
    r = sensor.rate(poses, psi, nodes)
    return (r if exposure_s is None else 1.0 - np.exp(-exposure_s * r)).sum(axis=1)


@pytest.mark.parametrize(("sensor", "dx", "dy"), [(CAMERA, 5.0, 5.0), (RING, 2.0, 3.0)])
def test_each_box_bound_is_above_the_sum_at_every_pose_inside_it(sensor: SensorModel, dx: float, dy: float) -> None:
    rng = np.random.default_rng(11)
    lo = np.stack([rng.uniform(0, dx, 200), rng.uniform(0, dy, 200), rng.uniform(0, 0.5 * math.pi, 200)], axis=1)
    size = rng.uniform(0.0, 1.0, (200, 3)) * np.array([dx, dy, 0.5]) * 0.3
    boxes = np.stack([lo[:, 0], lo[:, 0] + size[:, 0], lo[:, 1], lo[:, 1] + size[:, 1],
                      lo[:, 2], lo[:, 2] + size[:, 2]], axis=1)
    ni, nj = math.ceil(sensor.range_max_m / dx) + 3, math.ceil(sensor.range_max_m / dy) + 3
    ii, jj = np.meshgrid(np.arange(-ni, ni + 1), np.arange(-nj, nj + 1))
    nodes = np.stack([ii.ravel() * dx, jj.ravel() * dy], axis=1)
    upper = box_upper(sensor, boxes, nodes)
    upper_detection = box_upper(sensor, boxes, nodes, lambda r: 1.0 - np.exp(-0.5 * r))
    for _ in range(20):  # 20 random poses in every box
        t = rng.uniform(0.0, 1.0, (200, 3))
        poses = np.stack([boxes[:, 0] + t[:, 0] * size[:, 0], boxes[:, 2] + t[:, 1] * size[:, 1]], axis=1)
        psi = boxes[:, 4] + t[:, 2] * size[:, 2]
        assert (lattice_sums(sensor, poses, psi, dx, dy) <= upper + 1e-12).all()
        assert (lattice_sums(sensor, poses, psi, dx, dy, 0.5) <= upper_detection + 1e-12).all()


@pytest.mark.parametrize(("sensor", "dx", "dy", "exposure_s"),
                         [(CAMERA, 5.0, 5.0, None), (RING, 2.0, 3.0, None), (CAMERA, 5.0, 5.0, 0.75)])
def test_the_rate_sum_bound_holds_for_sampled_poses_and_is_within_its_tolerance(sensor, dx, dy, exposure_s) -> None:
    bound = lattice_rate_sum_max(sensor, dx, dy, exposure_s=exposure_s, rel_tol=0.1)
    rng = np.random.default_rng(5)
    poses = rng.uniform(-50.0, 50.0, (20000, 2))  # any heading and offset, not only the reduced search box
    psi = rng.uniform(-math.pi, math.pi, 20000)
    sampled = float(lattice_sums(sensor, poses, psi, dx, dy, exposure_s).max())
    assert bound.seen <= bound.upper
    assert sampled <= bound.upper
    assert bound.upper <= 1.1 * max(sampled, bound.seen) * (1 + 1e-12)  # not a loose bound


def test_a_small_disc_sees_one_node_at_most() -> None:
    # indicator footprint (alpha 1), all round, radius 2 m on a 5 m lattice: the sum is 1 at a node, else 0
    disc = SensorModel.from_degrees(fov_deg=360, range_min_m=0, range_max_m=2, shape_alpha=1, false_alarm_ratio=0)
    bound = lattice_rate_sum_max(disc, 5.0, 5.0, rel_tol=0.02)
    assert bound.seen == 1.0
    assert 1.0 <= bound.upper <= 1.02


def test_the_seen_cell_count_bounds_random_polylines() -> None:
    rng = np.random.default_rng(2)
    dx = dy = 5.0
    xs = np.arange(-60, 61) * dx
    nodes = np.stack(np.meshgrid(xs, xs), axis=-1).reshape(-1, 2)
    for length in (30.0, 120.0):
        cap = seen_cells_max(length, 20.0, dx, dy)
        for _ in range(30):
            turns = rng.normal(0.0, 1.5, 12).cumsum()
            steps = (length / 12) * np.stack([np.cos(turns), np.sin(turns)], axis=1)
            path = np.vstack([rng.uniform(0, 5, (1, 2)), rng.uniform(0, 5, (1, 2)) + steps.cumsum(axis=0)])
            a, ab = path[:-1], np.diff(path, axis=0)  # exact distance from every node to every segment
            rel = np.einsum("mkd,kd->mk", nodes[:, None, :] - a[None], ab) / (ab * ab).sum(axis=1)
            closest = a[None] + np.clip(rel, 0.0, 1.0)[..., None] * ab[None]
            near = (np.linalg.norm(nodes[:, None, :] - closest, axis=2) <= 20.0).any(axis=1)
            assert near.sum() <= cap


def small_mission():
    data = json.loads((SCENARIOS / "detection-3-unknown-tf30-ks41.json").read_text())
    data.update(area={"x_min_m": 0, "x_max_m": 40, "y_min_m": 0, "y_max_m": 40}, obstacles=[], duration_s=4,
                start={"position_m": [5, 20], "heading_deg": 90}, goal={"position_m": [35, 20]})
    data["planner"].update(grid_points=9, time_samples=5)
    return parse_mission(data)


def test_no_path_of_the_small_case_beats_the_bound() -> None:
    mission = small_mission()
    ctx = build_context(mission)
    bound = detection_bound(mission, rel_tol=0.1)
    report = objective_for(ctx, 1, stage="report")
    tf, k = mission.nominal_duration_s, mission.planner.time_samples
    step = mission.limits.v_max_m_s * tf / (k - 1)
    rng = np.random.default_rng(9)
    best = 1.0
    for _ in range(4000):  # random walks of k poses, steps up to v_max dt, any headings
        angles = rng.uniform(0.0, 2 * math.pi, k - 1)
        steps = rng.uniform(0.0, step, (k - 1, 1)) * np.stack([np.cos(angles), np.sin(angles)], axis=1)
        poses = np.vstack([rng.uniform(0, 40, (1, 2)), np.zeros((k - 1, 2))])
        poses[1:] = poses[0] + steps.cumsum(axis=0)
        best = min(best, report.value_of_poses(poses, rng.uniform(-math.pi, math.pi, k), tf))
    # and poses placed greedily, each where it adds the most detection on the node lattice
    grid = np.stack(np.meshgrid(np.arange(0, 41, 2.5), np.arange(0, 41, 2.5)), axis=-1).reshape(-1, 2)
    heads = np.linspace(-math.pi, math.pi, 16, endpoint=False)
    cand = np.repeat(grid, len(heads), axis=0)
    cand_psi = np.tile(heads, len(grid))
    rates = ctx.sensor.rate(cand, cand_psi, ctx.grid.cells_xy)  # (candidates, cells)
    f = ctx.prior.ravel()
    exposure = np.zeros_like(f)
    dt = tf / (k - 1)
    for _ in range(k):
        gain = (f * np.exp(-exposure))[None, :] * (1.0 - np.exp(-dt * rates))
        exposure += dt * rates[int(np.argmax(gain.sum(axis=1)))]
    greedy = float(f @ np.exp(-exposure))
    lawn = lawnmower(mission, ctx=ctx).objective
    assert bound.j_lower == max(bound.j_spread, bound.j_per_pose)
    assert bound.j_lower <= min(best, greedy, lawn)
    assert bound.j_lower >= min(best, greedy) - 0.1  # and not vacuous: within 0.1 of the best found


def test_the_uniform_prior_of_detection_3_cannot_reach_090_of_the_lawnmower() -> None:
    data = json.loads((SCENARIOS / "detection-3-unknown-tf30-ks41.json").read_text())
    mission = parse_mission(data)
    bound = detection_bound(mission, rel_tol=0.1)
    lawn = lawnmower(mission).objective
    assert bound.j_lower / lawn > 0.98
    with pytest.raises(ValueError, match="needs a mission with a target prior"):
        detection_bound(parse_mission(json.loads((SCENARIOS / "obstacle-1-n4.json").read_text())))
