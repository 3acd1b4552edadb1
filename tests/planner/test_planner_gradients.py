"""Analytic gradients of every constraint row and objective against central finite differences."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from estimator.obstacles import Obstacles
from estimator.sensor import SensorModel
from planner.curves import bernstein
from planner.program import (
    Clearance,
    DetectionObjective,
    Dynamics,
    Layout,
    LengthObjective,
    guesses,
)

RNG = np.random.default_rng(20261213)
SENSOR = SensorModel.from_degrees(fov_deg=120, range_min_m=0, range_max_m=20, shape_alpha=3, false_alarm_ratio=0.1)


def curve(n: int) -> np.ndarray:
    base = np.linspace([5.0, 100.0], [195.0, 100.0], n + 1)
    return base + RNG.normal(scale=25.0, size=base.shape)


def fd_grad(f, cpts: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    out = None
    for i in range(cpts.shape[0]):
        for d in range(2):
            plus = cpts.copy()
            minus = cpts.copy()
            plus[i, d] += eps
            minus[i, d] -= eps
            diff = (np.asarray(f(plus)) - np.asarray(f(minus))) / (2 * eps)
            if out is None:
                out = np.zeros(diff.shape + cpts.shape)
            out[..., i, d] = diff
    return out


@pytest.mark.parametrize("n, hull", [(3, 0), (4, 40), (7, 20)])
def test_dynamics_rows_gradient(n: int, hull: int) -> None:
    dyn = Dynamics(degree=n, hull_degree=hull, v_min_m_s=1.0, v_max_m_s=17.0, omega_max_rad_s=math.radians(150))
    cpts = curve(n)
    g, dg, dg_dt = dyn.rows(cpts, 30.0)
    assert_allclose(dg, fd_grad(lambda p: dyn.rows(p, 30.0)[0], cpts), atol=1e-7)
    num_t = (dyn.rows(cpts, 30.0 + 1e-5)[0] - dyn.rows(cpts, 30.0 - 1e-5)[0]) / 2e-5
    assert_allclose(dg_dt, num_t, atol=1e-7)


@pytest.mark.parametrize("n, hull, free_goal", [(3, 0, False), (4, 40, False), (7, 20, True)])
def test_dynamics_rows_in_solver_variables_equal_the_rows_of_the_control_points(n: int, hull: int, free_goal: bool) -> None:
    """What the solver evaluates (quadratic forms in z) is ``Dynamics.rows`` composed with the layout."""
    dyn = Dynamics(degree=n, hull_degree=hull, v_min_m_s=1.0, v_max_m_s=17.0, omega_max_rad_s=math.radians(150))
    layout = Layout(degree=n, start_m=np.array([5.0, 100.0]), psi0_rad=0.4,
                    goal_m=None if free_goal else np.array([195.0, 100.0]), free_duration=True)
    z = layout.pack(curve(n), 30.0)
    g, dg, dg_dt = dyn.rows(layout.control_points(z), 27.0)
    in_z = dyn.in_variables(layout.A, layout.b)
    gz, jz, dtz = in_z.rows(z[: layout.n_points_vars], 27.0)
    assert_allclose(gz, g, atol=1e-12)
    assert_allclose(jz, layout.grad_to_z(dg), atol=1e-12)
    assert_allclose(dtz, dg_dt, atol=1e-12)
    fixed_g, fixed_j = in_z.at_duration(27.0).rows(z[: layout.n_points_vars])
    assert_allclose(fixed_g, g, atol=1e-12)
    assert_allclose(fixed_j, jz, atol=1e-12)


def test_dynamics_control_points_are_those_of_v2_and_cross() -> None:
    n, tf = 5, 30.0
    cpts = curve(n)
    dyn = Dynamics(degree=n, hull_degree=40, v_min_m_s=0.0, v_max_m_s=17.0, omega_max_rad_s=1.0)
    v2, cross = dyn.v2_and_cross(cpts, tf)
    d1 = bernstein.derivative(cpts, duration_s=tf)
    d2 = bernstein.derivative(d1, duration_s=tf)
    v2_ref = bernstein.elevate(bernstein.product(d1, d1).sum(axis=1, keepdims=True), 40)[:, 0]
    cross_ref = bernstein.product(d1[:, [0]], d2[:, [1]]) - bernstein.product(d2[:, [0]], d1[:, [1]])
    assert_allclose(v2, v2_ref, atol=1e-10)
    assert_allclose(cross, bernstein.elevate(cross_ref, 40)[:, 0], atol=1e-12)


def test_clearance_gradient_circles_and_polygon() -> None:
    n = 6
    cpts = curve(n)
    circles = np.array([[60.0, 110.0, 15.0], [140.0, 80.0, 10.0]])
    square = np.array([[90.0, 40.0], [120.0, 40.0], [120.0, 70.0], [90.0, 70.0]])
    clr = Clearance(degree=n, circles=circles, polygons=(square,), safety_m=1.0)
    values, grads = clr.rows(cpts)
    assert_allclose(grads, fd_grad(lambda p: clr.rows(p)[0], cpts), atol=1e-6)
    # per circle, the lowest row is the minimum distance (dense sampling agrees to the sampling error)
    pts = bernstein.evaluate(cpts, np.linspace(0, 1, 20001))
    dense = np.linalg.norm(pts[:, None, :] - circles[None, :, :2], axis=2).min(axis=0) - circles[:, 2] - 1.0
    per_circle = values[: 2 * clr.minima].reshape(2, clr.minima) / clr.SCALE + clr.margin_m
    assert_allclose(per_circle.min(axis=1), dense, atol=1e-4)
    assert_allclose(per_circle[:, 0], dense, atol=1e-4)  # lowest first


def test_clearance_has_a_row_for_each_place_a_path_touches_a_circle() -> None:
    """A path bent round a circle touches it twice: both local minima are rows, each with its own gradient."""
    n = 6
    s = np.linspace(0.0, 1.0, 400)
    # an arc round the centre, pushed in at two places (distance minima near s = 0.3 and s = 0.7)
    theta = np.pi * (1.0 - s)
    radius = 40.0 - 6.0 * np.exp(-(((s - 0.3) / 0.08) ** 2)) - 5.0 * np.exp(-(((s - 0.7) / 0.08) ** 2))
    path = np.stack([100.0 + radius * np.cos(theta), 100.0 + radius * np.sin(theta)], axis=1)
    cpts = guesses.fit_polyline(path, n, start=path[0], end=path[-1])
    circle = np.array([[100.0, 100.0, 30.0]])
    clr = Clearance(degree=n, circles=circle, polygons=(), safety_m=0.0, minima=2)
    values, grads = clr.rows(cpts)
    dense_s = np.linspace(0, 1, 20001)
    d = np.linalg.norm(bernstein.evaluate(cpts, dense_s) - circle[0, :2], axis=1) - 30.0
    interior = np.nonzero((d[1:-1] < d[:-2]) & (d[1:-1] < d[2:]))[0] + 1
    assert len(interior) == 2
    assert_allclose(np.sort(values / clr.SCALE + clr.margin_m), np.sort(d[interior]), atol=1e-4)
    assert not np.allclose(grads[0], grads[1])  # two touches, two directions
    assert_allclose(grads, fd_grad(lambda p: clr.rows(p)[0], cpts), atol=1e-6)


@pytest.mark.parametrize("occluded", [False, True])
def test_detection_objective_gradient(occluded: bool) -> None:
    n = 5
    cpts = np.array([[5, 100], [50, 100], [80, 150], [140, 170], [170, 140], [195, 100.0]])
    xs = np.linspace(0, 200, 41)
    gx, gy = np.meshgrid(xs, xs)
    cells = np.stack([gx.ravel(), gy.ravel()], axis=1)
    weights = np.full(len(cells), 1.0 / len(cells))
    obstacles = Obstacles(circles=np.array([[100.0, 110.0, 30.0]])) if occluded else Obstacles(circles=np.zeros((0, 3)))
    obj = DetectionObjective(degree=n, time_samples=41, sensor=SENSOR, obstacles=obstacles, cells_xy=cells,
                             weights=weights, start_psi_rad=0.0)
    ov = obj.evaluate(cpts, 30.0)
    assert 0.0 < ov.value < 1.0
    assert_allclose(ov.grad_cpts, fd_grad(lambda p: obj.value(p, 30.0), cpts, eps=1e-5), atol=2e-8)
    num_t = (obj.value(cpts, 30.0 + 1e-4) - obj.value(cpts, 30.0 - 1e-4)) / 2e-4
    assert_allclose(ov.grad_duration, num_t, atol=1e-9)


def test_virtual_detection_first_objective_gradient() -> None:
    cpts = curve(4)
    cells = np.array([[165.0, 165.0], [150.0, 150.0]])
    obj = DetectionObjective(degree=4, time_samples=41, sensor=SENSOR, obstacles=Obstacles(circles=np.zeros((0, 3))),
                             cells_xy=cells, weights=np.array([0.5, 0.5]), virtual_radius_m=140.0)
    ov = obj.evaluate(cpts, 30.0)
    assert_allclose(ov.grad_cpts, fd_grad(lambda p: obj.value(p, 30.0), cpts, eps=1e-5), atol=1e-8)


def test_length_objective_gradient_and_value() -> None:
    obj = LengthObjective(degree=3, samples=2001)
    line = np.linspace([0.0, 0.0], [30.0, 40.0], 4)
    assert obj.value(line, 10.0) == pytest.approx(50.0, rel=1e-9)
    cpts = curve(3)
    obj = LengthObjective(degree=3)
    assert_allclose(obj.evaluate(cpts, 1.0).grad_cpts, fd_grad(lambda p: obj.value(p, 1.0), cpts), atol=1e-6)


def test_detection_objective_matches_loop_oracle() -> None:
    """J of docs/maths.md#objective written as plain loops over samples and cells (independent of the kernels)."""
    cpts = np.array([[5, 100], [50, 100], [80, 150], [140, 170], [195, 100.0]])
    tf, k_t = 30.0, 21
    cells = np.array([[60.0, 120.0], [100.0, 150.0], [150.0, 170.0], [170.0, 120.0], [20.0, 20.0]])
    weights = np.array([0.1, 0.2, 0.3, 0.25, 0.15])
    obstacles = Obstacles(circles=np.array([[100.0, 110.0, 30.0]]))
    obj = DetectionObjective(degree=4, time_samples=k_t, sensor=SENSOR, obstacles=obstacles, cells_xy=cells, weights=weights)
    dt = tf / (k_t - 1)
    fov, dmin, dmax, alpha = math.radians(120), 0.0, 20.0, 3.0
    total = 0.0
    for j, (cx, cy) in enumerate(cells):
        exposure = 0.0
        for k in range(k_t):
            s = k / (k_t - 1)
            ux, uy = bernstein.evaluate(cpts, [s])[0]
            vx, vy = bernstein.evaluate(bernstein.derivative(cpts), [s])[0]
            psi = math.atan2(vy, vx)
            d = math.hypot(cx - ux, cy - uy)
            eta = (math.atan2(cy - uy, cx - ux) - psi + math.pi) % (2 * math.pi) - math.pi
            if abs(eta) > fov / 2 or not dmin <= d <= dmax:
                continue
            # line of sight blocked by the disc?
            ax, ay, bx, by = ux, uy, cx, cy
            t = max(0.0, min(1.0, ((100 - ax) * (bx - ax) + (110 - ay) * (by - ay)) / max((bx - ax) ** 2 + (by - ay) ** 2, 1e-12)))
            if math.hypot(ax + t * (bx - ax) - 100, ay + t * (by - ay) - 110) <= 30:
                continue
            r = (1 - (2 * eta / fov) ** 2) ** (alpha - 1) * (1 - ((2 * d - dmin - dmax) / (dmax - dmin)) ** 2) ** (alpha - 1)
            exposure += r
        total += weights[j] * math.exp(-dt * exposure)
    assert obj.value(cpts, tf) == pytest.approx(total, abs=1e-12)
