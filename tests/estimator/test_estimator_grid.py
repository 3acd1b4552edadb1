import numpy as np
import pytest
from numpy.testing import assert_allclose

from estimator.errors import EstimatorError, GridError
from estimator.grid import Grid


def test_nodes_and_spacing():
    g = Grid(0.0, 200.0, -8.0, 8.0, 5)
    assert_allclose(g.xs, [0, 50, 100, 150, 200])
    assert_allclose(g.ys, [-8, -4, 0, 4, 8])
    assert g.dx_m == 50.0 and g.dy_m == 4.0
    assert g.shape == (5, 5) and g.size == 25


def test_cells_xy_row_major_y_rows():
    g = Grid(0.0, 2.0, 10.0, 12.0, 3)
    cells = g.cells_xy
    assert cells.shape == (9, 2)
    # j = iy * n + ix
    for iy in range(3):
        for ix in range(3):
            assert_allclose(cells[iy * 3 + ix], [ix, 10 + iy])
    assert not cells.flags.writeable
    assert g.cells_xy is cells  # cached


def test_cell_index_nearest_and_outside():
    g = Grid(0.0, 4.0, 0.0, 4.0, 5)
    pts = np.array([[0.0, 0.0], [4.0, 4.0], [1.4, 2.6], [-0.01, 1.0], [1.0, 4.01], [np.nan, 1.0]])
    assert g.cell_index(pts).tolist() == [0, 24, 3 * 5 + 1, -1, -1, -1]
    assert g.cell_index(np.array([2.0, 2.0])).shape == ()
    assert g.cell_index(np.zeros((2, 3, 2))).shape == (2, 3)


def test_cell_index_loop_oracle():
    rng = np.random.default_rng(3)
    g = Grid(-10.0, 30.0, 5.0, 25.0, 9)
    pts = rng.uniform(-15.0, 35.0, (400, 2))
    got = g.cell_index(pts)
    cells = g.cells_xy
    for p, j in zip(pts, got, strict=True):
        inside = -10 <= p[0] <= 30 and 5 <= p[1] <= 25
        if not inside:
            assert j == -1
        else:
            dist = np.abs(cells - p) / [g.dx_m, g.dy_m]
            best = int(np.argmin(np.max(dist, axis=1) + 1e-9 * np.sum(dist, axis=1)))
            assert np.all(np.abs(cells[j] - p) <= [g.dx_m / 2 + 1e-9, g.dy_m / 2 + 1e-9])
            assert best == j or np.allclose(np.abs(cells[best] - p), np.abs(cells[j] - p))


@pytest.mark.parametrize(
    "args, words",
    [
        ((0, 1, 0, 1, 1), "n >= 2"),
        ((0, 1, 0, 1, 2.5), "integer"),
        ((1, 1, 0, 1, 3), "x_max_m > x_min_m"),
        ((0, 1, 2, 1, 3), "y_max_m > y_min_m"),
        ((0, float("nan"), 0, 1, 3), "finite"),
    ],
)
def test_invalid_grid(args, words):
    with pytest.raises(GridError, match=words):
        Grid(*args)
    assert issubclass(GridError, EstimatorError)


def test_check_mask_shape():
    g = Grid(0, 1, 0, 1, 3)
    with pytest.raises(GridError, match=r"shape \(3, 3\), got \(2, 2\)"):
        g.check_mask(np.ones((2, 2), bool))
    with pytest.raises(GridError, match="bool"):
        g.check_mask(np.ones((3, 3)))
