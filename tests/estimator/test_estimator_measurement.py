import numpy as np
import pytest

from estimator.errors import SimulationError
from estimator.grid import Grid
from estimator.measurement import detections_xy, sample_cells, simulate_measurements


def test_detection_frequencies_binomial():
    rng = np.random.default_rng(1234)
    view = np.array([3, 7, 9, 10])
    p_d = np.array([0.9, 0.6, 0.3, 0.5])
    p_f = np.array([0.05, 0.2, 0.1, 0.0])
    runs = 20_000
    targets = np.where(np.arange(runs) % 2 == 0, 7, 10)  # half the runs: target at 7, half at 10
    y = simulate_measurements(targets, view, p_d, p_f, rng)
    assert y.shape == (runs, 4) and y.dtype == bool
    for col in range(4):
        for tgt in (7, 10):
            rows = targets == tgt
            expected = p_d[col] if view[col] == tgt else p_f[col]
            freq = y[rows, col].mean()
            sigma = np.sqrt(expected * (1 - expected) / rows.sum())
            assert abs(freq - expected) <= 4.5 * sigma + 1e-12, (col, tgt, freq, expected)


def test_seeded_and_scalar_target():
    view = np.arange(6)
    p = np.full(6, 0.5)
    a = simulate_measurements(2, view, p, p, np.random.default_rng(3))
    b = simulate_measurements(2, view, p, p, np.random.default_rng(3))
    assert a.shape == (6,)
    np.testing.assert_array_equal(a, b)


def test_simulator_rejects():
    with pytest.raises(SimulationError, match="Generator"):
        simulate_measurements(1, np.arange(2), np.ones(2), np.zeros(2), 42)
    with pytest.raises(SimulationError, match=r"\(v,\)"):
        simulate_measurements(1, np.arange(2), np.ones(3), np.zeros(2), np.random.default_rng(0))
    with pytest.raises(SimulationError, match="probabilities"):
        simulate_measurements(1, np.arange(2), np.array([1.5, 0.2]), np.zeros(2), np.random.default_rng(0))


def test_sample_cells_follow_prior():
    prior = np.array([0.0, 0.5, 0.0, 0.3, 0.2, 0.0])
    rng = np.random.default_rng(9)
    cells = sample_cells(prior, rng, runs=50_000)
    freq = np.bincount(cells, minlength=6) / 50_000
    sigma = np.sqrt(prior * (1 - prior) / 50_000)
    assert np.all(np.abs(freq - prior) <= 5 * sigma + 1e-12)
    assert freq[0] == freq[2] == freq[5] == 0.0


def test_detections_xy():
    g = Grid(0.0, 2.0, 0.0, 2.0, 3)
    xy = detections_xy(g, np.array([0, 4, 8]), np.array([True, False, True]))
    np.testing.assert_allclose(xy, [[0, 0], [2, 2]])


def test_hidden_target_fixed_and_moving():
    from estimator.measurement import HiddenTarget

    free = np.ones((5, 5), bool)
    free[0, 0] = False
    fixed = HiddenTarget(free, [12, 12], moving=False)
    fixed.advance(np.random.default_rng(0), steps=5)
    assert fixed.cells.tolist() == [12, 12]
    moving = HiddenTarget(free, np.full(2000, 12), moving=True)
    moving.advance(np.random.default_rng(0), steps=1)
    cells = moving.cells
    assert set(np.unique(cells)) == {6, 7, 8, 11, 12, 13, 16, 17, 18}
    y = moving.measure(np.array([12]), np.array([1.0]), np.array([0.0]), np.random.default_rng(1))
    np.testing.assert_array_equal(y[:, 0], cells == 12)
    with pytest.raises(SimulationError, match="free cell"):
        HiddenTarget(free, [0], moving=True)
    with pytest.raises(SimulationError, match="steps"):
        moving.advance(np.random.default_rng(0), steps=-1)
