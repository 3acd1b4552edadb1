import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from estimator.errors import SensorError
from estimator.sensor import SensorModel

SENSOR = SensorModel.from_degrees(fov_deg=120, range_min_m=0, range_max_m=20, shape_alpha=3, false_alarm_ratio=0.1)


def _oracle_rate(s, u, psi, c):
    out = np.zeros((len(u), len(c)))
    for i in range(len(u)):
        for j in range(len(c)):
            dx, dy = c[j][0] - u[i][0], c[j][1] - u[i][1]
            d = math.hypot(dx, dy)
            eta = 0.0 if d == 0 else math.atan2(dy, dx) - psi[i]
            eta = math.remainder(eta, 2 * math.pi)
            if abs(eta) <= s.fov_rad / 2 and s.range_min_m <= d <= s.range_max_m:
                a = 2 * eta / s.fov_rad
                b = (2 * d - s.range_min_m - s.range_max_m) / (s.range_max_m - s.range_min_m)
                out[i, j] = (1 - a * a) ** (s.shape_alpha - 1) * (1 - b * b) ** (s.shape_alpha - 1)
    return out


def test_peak_value_and_edges():
    u = np.array([[0.0, 0.0]])
    cells = np.array([[10.0, 0.0], [20.0, 0.0], [0.0, 10.0], [-10.0, 0.0], [10 * math.cos(math.pi / 3), 10 * math.sin(math.pi / 3)]])
    r = SENSOR.rate(u, np.array([0.0]), cells)
    assert_allclose(r, [[1.0, 0.0, 0.0, 0.0, 0.0]], atol=1e-12)
    # half way in angle (eta = 30 deg -> a = 0.5) and in range centre: 0.75^2
    c = np.array([[10 * math.cos(math.pi / 6), 10 * math.sin(math.pi / 6)]])
    assert_allclose(SENSOR.rate(u, np.array([0.0]), c), [[0.75**2]], rtol=1e-12)


@pytest.mark.parametrize("alpha, dmin", [(3.0, 0.0), (1.5, 2.0), (2.0, 5.0), (1.0, 0.0), (4.5, 1.0)])
def test_rate_loop_oracle(alpha, dmin):
    rng = np.random.default_rng(5)
    s = SensorModel(fov_rad=2.1, range_min_m=dmin, range_max_m=18.0, shape_alpha=alpha, false_alarm_ratio=0.2)
    u = rng.uniform(0, 40, (15, 2))
    u[0] = [10.0, 10.0]
    psi = rng.uniform(-7, 7, 15)
    c = rng.uniform(0, 40, (150, 2))
    c[0] = [10.0, 10.0]  # d == 0 for pose 0
    r = s.rate(u, psi, c)
    assert_allclose(r, _oracle_rate(s, u, psi, c), rtol=1e-12, atol=1e-14)
    assert (r > 0).sum() > 20


def test_heading_wrap_invariance():
    rng = np.random.default_rng(1)
    u = rng.uniform(0, 30, (10, 2))
    psi = rng.uniform(-3, 3, 10)
    c = rng.uniform(0, 30, (80, 2))
    assert_allclose(SENSOR.rate(u, psi, c), SENSOR.rate(u, psi + 4 * math.pi, c), atol=1e-12)


@pytest.mark.parametrize("alpha", [3.0, 2.0, 1.5, 4.3])
def test_gradient_vs_finite_differences(alpha):
    rng = np.random.default_rng(7)
    s = SensorModel(fov_rad=2.0, range_min_m=2.0, range_max_m=20.0, shape_alpha=alpha, false_alarm_ratio=0.1)
    u = rng.uniform(0, 40, (30, 2))
    psi = rng.uniform(-4, 4, 30)
    c = rng.uniform(0, 40, (200, 2))
    r, gx, gy, gp = s.rate_and_grad(u, psi, c)
    assert_allclose(r, s.rate(u, psi, c), atol=0)
    h = 1e-6
    fx = (s.rate(u + [h, 0], psi, c) - s.rate(u - [h, 0], psi, c)) / (2 * h)
    fy = (s.rate(u + [0, h], psi, c) - s.rate(u - [0, h], psi, c)) / (2 * h)
    fp = (s.rate(u, psi + h, c) - s.rate(u, psi - h, c)) / (2 * h)
    tol = 1e-6 if alpha >= 2 else 1e-5  # alpha < 2: steep (infinite slope) at the support edge
    for g, f in ((gx, fx), (gy, fy), (gp, fp)):
        interior = np.abs(g) < 1e3
        assert_allclose(g[interior], f[interior], atol=tol * 10)
        assert np.abs(g).max() > 1e-3


def test_zero_distance_is_finite():
    s = SensorModel(fov_rad=1.0, range_min_m=0.0, range_max_m=5.0, shape_alpha=1.0, false_alarm_ratio=0.1)
    out = s.rate_and_grad(np.array([[1.0, 1.0]]), np.array([0.3]), np.array([[1.0, 1.0]]))
    assert out[0][0, 0] == 1.0
    for arr in out:
        assert np.isfinite(arr).all()
    out3 = SENSOR.rate_and_grad(np.array([[1.0, 1.0]]), np.array([0.3]), np.array([[1.0, 1.0]]))
    assert all(float(a[0, 0]) == 0.0 for a in out3)


def test_visible_mask_and_entries():
    rng = np.random.default_rng(2)
    u = rng.uniform(0, 30, (6, 2))
    psi = rng.uniform(-3, 3, 6)
    c = rng.uniform(0, 30, (50, 2))
    vis = rng.random((6, 50)) < 0.5
    full = SENSOR.rate(u, psi, c)
    assert_allclose(SENSOR.rate(u, psi, c, visible=vis), full * vis)
    i, j, r, gx, gy, gp = SENSOR.rate_entries(u, psi, c, with_grad=True)
    dense = np.zeros_like(full)
    dense[i, j] = r
    assert_allclose(dense, full)
    d = np.hypot(*(c[j] - u[i]).T)
    assert np.all(d <= 20.0)


@pytest.mark.parametrize(
    "kwargs, words",
    [
        (dict(fov_rad=0.0), "fov_rad"),
        (dict(range_max_m=0.0), "range_max_m"),
        (dict(range_min_m=-1.0), "range_min_m"),
        (dict(shape_alpha=0.5), "shape_alpha"),
        (dict(false_alarm_ratio=1.5), "false_alarm_ratio"),
        (dict(fov_rad=float("nan")), "finite"),
    ],
)
def test_invalid_sensor(kwargs, words):
    base = dict(fov_rad=2.0, range_min_m=0.0, range_max_m=20.0, shape_alpha=3.0, false_alarm_ratio=0.1)
    base.update(kwargs)
    with pytest.raises(SensorError, match=words):
        SensorModel(**base)


def test_bad_shapes():
    with pytest.raises(SensorError, match=r"psi must have shape \(2,\)"):
        SENSOR.rate(np.zeros((2, 2)), np.zeros(3), np.zeros((4, 2)))
    with pytest.raises(SensorError, match="visible"):
        SENSOR.rate(np.zeros((2, 2)), np.zeros(2), np.zeros((4, 2)), visible=np.ones((2, 3), bool))
    with pytest.raises(SensorError, match="cells_xy"):
        SENSOR.rate(np.zeros((2, 2)), np.zeros(2), np.zeros((4, 3)))


@pytest.mark.parametrize("n, dmin", [(7, 0.0), (41, 3.0), (81, 0.0)])
def test_grid_path_equals_dense_path(n, dmin):
    from estimator.grid import Grid

    s = SensorModel(fov_rad=2.1, range_min_m=dmin, range_max_m=20.0, shape_alpha=3.0, false_alarm_ratio=0.1)
    g = Grid(0.0, 200.0, -50.0, 150.0, n)
    rng = np.random.default_rng(n)
    u = rng.uniform(-30.0, 230.0, (25, 2))
    u[0] = [1e9, -1e9]  # far outside: no cell in range
    psi = rng.uniform(-4.0, 4.0, 25)
    i1, j1 = s.pairs_in_range(u, g.cells_xy)
    i2, j2 = s.grid_pairs(g, u)
    np.testing.assert_array_equal(i1, i2)
    np.testing.assert_array_equal(j1, j2)
    assert_allclose(s.rate_on_grid(g, u, psi), s.rate(u, psi, g.cells_xy), atol=0)
    for a, b in zip(s.rate_and_grad_on_grid(g, u, psi), s.rate_and_grad(u, psi, g.cells_xy), strict=True):
        assert_allclose(a, b, atol=0)
