"""The planner's fused camera kernel gives the estimator's numbers (J and its gradient), on every path it takes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from estimator.grid import Grid
from estimator.obstacles import Obstacles
from estimator.sensor import SensorModel
from planner.program import DetectionObjective

RNG = np.random.default_rng(7)


def reference_j(obj: DetectionObjective, cpts: np.ndarray, duration_s: float) -> float:
    """J from the estimator's kernels: ``SensorModel.rate_entries`` and ``Obstacles.blocks_pairs``."""
    u = obj.basis @ cpts
    vel = obj.dbasis @ cpts
    psi = np.arctan2(vel[:, 1], vel[:, 0])
    if obj.start_psi_rad is not None and vel[0] @ vel[0] < 1e-18:
        psi[0] = obj.start_psi_rad
    i, j, r = obj.sensor.rate_entries(u, psi, obj.cells_xy)
    if not obj.obstacles.empty and i.size:
        r = r * ~obj.obstacles.blocks_pairs(u[i], obj.cells_xy[j])
    dt = duration_s / (obj.time_samples - 1)
    exposure = dt * np.bincount(j, weights=r, minlength=len(obj.weights))
    return float(obj.weights @ np.exp(-exposure))


def fd_grad(f, cpts: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    out = np.zeros_like(cpts)
    for i in range(cpts.shape[0]):
        for d in range(2):
            plus, minus = cpts.copy(), cpts.copy()
            plus[i, d] += eps
            minus[i, d] -= eps
            out[i, d] = (f(plus) - f(minus)) / (2 * eps)
    return out


@pytest.mark.parametrize("alpha", [1.0, 2.0, 2.5, 3.0, 4.0])
@pytest.mark.parametrize("range_min", [0.0, 4.0])
@pytest.mark.parametrize("obstacles", ["none", "circles", "polygon"])
@pytest.mark.parametrize("on_grid", [False, True])
def test_camera_kernel_matches_estimator(alpha: float, range_min: float, obstacles: str, on_grid: bool) -> None:
    n = 6
    grid = Grid(0.0, 100.0, 0.0, 100.0, 26)
    cells = grid.cells_xy
    weights = RNG.uniform(0.0, 1.0, len(cells))
    weights /= weights.sum()
    obs = {
        "none": Obstacles(),
        "circles": Obstacles(circles=np.array([[50.0, 50.0, 8.0], [30.0, 70.0, 5.0]])),
        "polygon": Obstacles(polygons=(np.array([[40.0, 20.0], [60.0, 20.0], [55.0, 35.0]]),)),
    }[obstacles]
    sensor = SensorModel(fov_rad=math.radians(100), range_min_m=range_min, range_max_m=18.0,
                         shape_alpha=alpha, false_alarm_ratio=0.1)
    obj = DetectionObjective(degree=n, time_samples=31, sensor=sensor, obstacles=obs, cells_xy=cells,
                             weights=weights, start_psi_rad=0.3, grid=grid if on_grid else None)
    for trial in range(4):
        cpts = np.cumsum(RNG.normal(scale=12.0, size=(n + 1, 2)), axis=0) + [20.0, 40.0]
        if trial == 0:
            cpts[1] = cpts[0]  # the vehicle starts at rest: the start heading stands in
        value = obj.evaluate(cpts, 30.0)
        assert value.value == pytest.approx(reference_j(obj, cpts, 30.0), abs=1e-12)
        assert value.value == pytest.approx(obj.value(cpts, 30.0), abs=1e-15)
        if alpha >= 2.0 and trial:  # r is differentiable (and the heading is the velocity's) away from rest
            assert_allclose(value.grad_cpts, fd_grad(lambda p: reference_j(obj, p, 30.0), cpts), atol=2e-6)
