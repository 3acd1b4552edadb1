import numpy as np
import pytest
from numpy.testing import assert_allclose

from estimator import priors
from estimator.errors import PriorError
from estimator.grid import Grid
from estimator.obstacles import Obstacles

GRID = Grid(0.0, 200.0, 0.0, 200.0, 41)
OBST = Obstacles(circles=np.array([[100.0, 110.0, 30.0]]))
FREE = OBST.free_mask(GRID)


def _check_map(p, free):
    assert p.shape == free.shape
    assert np.all(p >= 0)
    assert np.all(p[~free] == 0)
    assert_allclose(np.sum(p), 1.0, rtol=0, atol=1e-12)


def test_known_nearest_node():
    p = priors.known(GRID, FREE, position_m=[166.0, 163.0])
    _check_map(p, FREE)
    assert p[33, 33] == 1.0  # (165, 165) is node 33 on both axes


@pytest.mark.parametrize("pos, words", [([250.0, 10.0], "outside the area"), ([100.0, 110.0], "inside an obstacle")])
def test_known_rejects(pos, words):
    with pytest.raises(PriorError, match=words):
        priors.known(GRID, FREE, position_m=pos)


def test_beta_scenario2_hand_value():
    free = np.ones(GRID.shape, bool)
    p = priors.beta(GRID, free, center_m=[165, 165], extent_m=[70, 70], alpha=3)
    _check_map(p, free)
    # nodes 130..200 step 5: u = k / 14, weight (k (14 - k))^2; peak k = 7
    k = np.arange(15.0)
    w = (k * (14 - k)) ** 2
    assert_allclose(p.max(), (w.max() / w.sum()) ** 2, rtol=1e-12)
    assert np.unravel_index(np.argmax(p), p.shape) == (33, 33)
    assert np.all(p[:26, :] == 0) and np.all(p[:, :26] == 0)
    assert_allclose(p, p.T, atol=1e-15)


def test_beta_alpha_one_is_uniform_rectangle():
    g = Grid(0.0, 4.0, 0.0, 4.0, 5)
    p = priors.beta(g, np.ones((5, 5), bool), center_m=[2, 2], extent_m=[2, 2], alpha=1)
    expected = np.zeros((5, 5))
    expected[1:4, 1:4] = 1 / 9
    assert_allclose(p, expected, atol=1e-15)


def test_beta_rejects():
    with pytest.raises(PriorError, match="alpha must be >= 1"):
        priors.beta(GRID, FREE, center_m=[165, 165], extent_m=[70, 70], alpha=0.5)
    with pytest.raises(PriorError, match="extent_m must be > 0"):
        priors.beta(GRID, FREE, center_m=[165, 165], extent_m=[0, 70], alpha=3)
    with pytest.raises(PriorError, match="no mass"):
        priors.beta(GRID, FREE, center_m=[500, 500], extent_m=[10, 10], alpha=3)


@pytest.mark.parametrize("alpha", [10.0, 45.0, [3.0, 20.0]])
def test_beta_area_mode(alpha):
    free = np.ones(GRID.shape, bool)
    p = priors.beta_area(GRID, free, mode_m=[165, 165], alpha=alpha)
    _check_map(p, free)
    assert np.unravel_index(np.argmax(p), p.shape) == (33, 33)


def test_beta_area_matches_scipy_beta_pdf():
    from scipy.stats import beta as beta_dist

    g = Grid(0.0, 100.0, 0.0, 100.0, 21)
    free = np.ones(g.shape, bool)
    p = priors.beta_area(g, free, mode_m=[30.0, 60.0], alpha=[4.0, 5.0])
    bx = 1 + 3 * 0.7 / 0.3
    by = 1 + 4 * 0.4 / 0.6
    fx = beta_dist.pdf(g.xs / 100.0, 4.0, bx)
    fy = beta_dist.pdf(g.ys / 100.0, 5.0, by)
    ref = np.outer(fy, fx)
    assert_allclose(p, ref / ref.sum(), rtol=1e-10, atol=1e-300)
    assert (4.0 - 1) / (4.0 + bx - 2) == pytest.approx(0.3)


def test_beta_area_rejects():
    with pytest.raises(PriorError, match="strictly inside"):
        priors.beta_area(GRID, FREE, mode_m=[200.0, 100.0], alpha=3)
    with pytest.raises(PriorError, match="> 1"):
        priors.beta_area(GRID, FREE, mode_m=[100.0, 100.0], alpha=1.0)


def test_uniform():
    p = priors.uniform(GRID, FREE)
    _check_map(p, FREE)
    assert_allclose(p[FREE], 1.0 / FREE.sum())


def test_from_values_masks_and_normalises():
    g = Grid(0.0, 1.0, 0.0, 1.0, 2)
    free = np.array([[True, False], [True, True]])
    values = [1.0, 5.0, 2.0, 1.0]
    p = priors.from_values(g, free, values=values)
    assert_allclose(p, [[0.25, 0.0], [0.5, 0.25]])
    assert values == [1.0, 5.0, 2.0, 1.0]


@pytest.mark.parametrize(
    "values, words",
    [
        ([1.0, 2.0, 3.0], r"4 entries .* got shape \(3,\)"),
        ([1.0, -1.0, 1.0, 1.0], "entry 1 is -1.0"),
        ([1.0, np.nan, 1.0, 1.0], "finite"),
        ([0.0, 3.0, 0.0, 0.0], "no mass"),
        (["a", 1, 1, 1], "numbers"),
    ],
)
def test_from_values_rejects(values, words):
    g = Grid(0.0, 1.0, 0.0, 1.0, 2)
    free = np.array([[True, False], [True, True]])
    with pytest.raises(PriorError, match=words):
        priors.from_values(g, free, values=values)


def test_bad_free_mask():
    with pytest.raises(PriorError, match="shape"):
        priors.uniform(GRID, np.ones((3, 3), bool))
