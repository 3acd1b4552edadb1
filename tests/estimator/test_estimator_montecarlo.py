import numpy as np
import pytest
from numpy.testing import assert_allclose

from estimator import priors
from estimator.correction import footprints
from estimator.errors import SimulationError
from estimator.grid import Grid
from estimator.map import ProbabilityMap, Scan
from estimator.measurement import RandomWalk, detections_xy, simulate_measurements
from estimator.montecarlo import run_monte_carlo
from estimator.obstacles import Obstacles
from estimator.sensor import SensorModel

GRID = Grid(0.0, 200.0, 0.0, 200.0, 41)
OBST = Obstacles(circles=np.array([[100.0, 110.0, 30.0]]))
FREE = OBST.free_mask(GRID)
SENSOR = SensorModel.from_degrees(fov_deg=120, range_min_m=0, range_max_m=20, shape_alpha=3, false_alarm_ratio=0.1)
PRIOR = priors.beta(GRID, FREE, center_m=[165, 165], extent_m=[70, 70], alpha=3)
TIMES = np.linspace(0.0, 30.0, 41)


def _polyline(points, k=41):
    """Constant-speed poses (k, 2) and headings (k,) along a polyline."""
    pts = np.asarray(points, float)
    seg = np.diff(pts, axis=0)
    length = np.hypot(seg[:, 0], seg[:, 1])
    s = np.linspace(0.0, length.sum(), k)
    cum = np.concatenate([[0.0], np.cumsum(length)])
    idx = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    frac = (s - cum[idx]) / length[idx]
    xy = pts[idx] + frac[:, None] * seg[idx]
    return xy, np.arctan2(seg[idx, 1], seg[idx, 0])


# passes straight over the target at (165, 165)
POSES, PSI = _polyline([[120.0, 150.0], [165.0, 165.0], [200.0, 176.0]])


def _mc(**kw):
    args = dict(poses_xy_m=POSES, psi_rad=PSI, times_s=TIMES, obstacles=OBST, target_xy_m=[165, 165], runs=200, seed=3)
    args.update(kw)
    return run_monte_carlo(GRID, PRIOR, SENSOR, **args)


def test_ideal_sensor_every_peak_on_target():
    res = _mc(runs=500, sim_p_detect=1.0, sim_p_false=0.0, p_detect=1.0, p_false=0.0)
    assert res.runs == 500
    assert res.peak_on_target_share == 1.0
    assert res.peak_within_one_cell_share == 1.0
    target = GRID.cell_index(np.array([165.0, 165.0]))
    assert np.all(res.peak_cells == target)
    assert_allclose(res.peak_positions_m, np.tile([165.0, 165.0], (500, 1)))
    assert res.detection_curve[-1] == 1.0
    assert res.peak_probability_median > PRIOR.max()
    summary = res.summary()
    assert summary["runs"] == 500 and summary["detected_by_end_share"] == 1.0
    with pytest.raises(ValueError):
        res.peak_cells[0] = 1  # result arrays are read-only


def test_share_falls_with_worse_sensor():
    ideal = _mc(sim_p_detect=1.0, sim_p_false=0.0, p_detect=1.0, p_false=0.0).peak_on_target_share
    good = _mc(sim_p_detect=0.9, sim_p_false=0.1, p_detect=0.9, p_false=0.1).peak_on_target_share
    noisy = _mc(sim_p_detect=0.7, sim_p_false=0.3, p_detect=0.7, p_false=0.3).peak_on_target_share
    weak = _mc(sim_p_detect=0.5, sim_p_false=0.3, p_detect=0.5, p_false=0.3).peak_on_target_share
    assert ideal == 1.0 > good > noisy > weak
    assert noisy < 0.95


def test_detection_curve_monotone_and_snapshots():
    res = _mc(snapshot_times_s=[-1.0, 14.9, 30.0])
    assert res.detection_curve.shape == (41,)
    assert np.all(np.diff(res.detection_curve) >= 0)
    assert res.detection_curve[0] == 0.0  # first pose is 20+ m from the target
    assert res.mean_maps.shape == (3, 41, 41)
    assert_allclose(res.mean_maps[0], PRIOR)
    for snap in res.mean_maps:
        assert_allclose(snap.sum(), 1.0, atol=1e-12)
        assert np.all(snap[~FREE] == 0)


def test_seeded_and_progress():
    calls = []
    a = _mc(runs=50, progress=lambda done, total: calls.append((done, total)))
    b = _mc(runs=50)
    c = _mc(runs=50, seed=4)
    assert calls == [(k, 41) for k in range(1, 42)]
    np.testing.assert_array_equal(a.peak_probabilities, b.peak_probabilities)
    assert not np.array_equal(a.peak_probabilities, c.peak_probabilities)


def test_single_run_matches_probability_map_loop_oracle():
    # moving target, prediction on: the batched kernel against the ProbabilityMap API, same draws
    speed = 4.0
    prior = priors.uniform(GRID, FREE)
    res = run_monte_carlo(
        GRID, prior, SENSOR, poses_xy_m=POSES, psi_rad=PSI, times_s=TIMES, obstacles=OBST,
        target_xy_m=[150.0, 160.0], runs=1, seed=11, target_speed_max_m_s=speed, predict=True,
        target_moves=True, p_false=0.02,
    )
    rng = np.random.default_rng(11)
    m = ProbabilityMap.from_prior(GRID, prior, sensor=SENSOR, obstacles=OBST, target_speed_max_m_s=speed, p_false=0.02)
    walk = RandomWalk(FREE)
    target = np.array([GRID.cell_index(np.array([150.0, 160.0]))])
    prints = footprints(SENSOR, OBST, GRID, POSES, PSI)
    for k, fp in enumerate(prints):
        steps = m.advance_to(TIMES[k])
        if steps:
            target = walk.step(target, rng, steps=steps)
        if fp.cells.size:
            y = simulate_measurements(target, fp.cells, fp.p_d, fp.p_f, rng)[0]
            m.correct(Scan(TIMES[k], POSES[k], PSI[k], detections_xy(GRID, fp.cells, y)))
    assert res.target_cells[0] == target[0]
    assert res.peak_cells[0] == m.peak().cell_index
    assert_allclose(res.peak_probabilities[0], m.peak().probability, rtol=1e-10)


def test_moving_target_from_prior_keeps_invariants():
    res = run_monte_carlo(
        GRID, priors.uniform(GRID, FREE), SENSOR, poses_xy_m=POSES, psi_rad=PSI, times_s=TIMES,
        obstacles=OBST, runs=100, seed=5, target_speed_max_m_s=5.0, predict=True, target_moves=True,
        snapshot_times_s=[30.0],
    )
    assert np.all(FREE.reshape(-1)[res.target_cells])
    assert_allclose(res.mean_maps[0].sum(), 1.0, atol=1e-12)
    assert np.all(res.mean_maps[0] >= 0)
    assert 0.0 <= res.peak_on_target_share <= res.peak_within_one_cell_share <= 1.0


@pytest.mark.parametrize(
    "kw, words",
    [
        (dict(target_xy_m=[100.0, 110.0]), "inside an obstacle"),
        (dict(target_xy_m=[300.0, 10.0]), "outside the area"),
        (dict(runs=0), "runs"),
        (dict(psi_rad=np.zeros(40)), r"shape \(41,\)"),
        (dict(times_s=TIMES[::-1].copy()), "non-decreasing"),
        (dict(predict=True), "target_speed_max_m_s"),
        (dict(sim_p_detect=2.0), "sim_p_detect"),
    ],
)
def test_rejects_bad_input(kw, words):
    with pytest.raises(SimulationError, match=words):
        _mc(**kw)


def test_rejects_bad_prior():
    with pytest.raises(SimulationError, match="sum to 1"):
        run_monte_carlo(GRID, PRIOR * 2, SENSOR, poses_xy_m=POSES, psi_rad=PSI, times_s=TIMES)


def test_correct_columns_matches_row_kernel_oracle():
    from estimator.correction import bayes_update, normalise_rows
    from estimator.montecarlo import correct_columns

    rng = np.random.default_rng(17)
    n_cells, runs = 30, 12
    maps = rng.random((n_cells, runs))
    maps /= maps.sum(axis=0)
    cells = np.array([2, 5, 6, 11, 29])
    # column 0: all mass in view with p_D = 1 and no detection -> degenerate, kept
    maps[:, 0] = 0.0
    maps[[5, 6], 0] = 0.5
    y = rng.random((5, runs)) < 0.4
    y[:, 0] = False
    p_d = np.array([1.0, 1.0, 1.0, 0.3, 0.8])
    p_f = np.array([0.0, 0.0, 0.2, 0.1, 0.05])
    expected = maps.T.copy()
    upd = expected.copy()
    upd[:, cells] = bayes_update(expected[:, cells], y.T, p_d, p_f)
    expected, degenerate = normalise_rows(upd, expected)
    work = maps.copy()
    count = correct_columns(work, cells, y, p_d, p_f)
    assert count == int(degenerate.sum()) >= 1
    assert_allclose(work, expected.T, rtol=1e-13, atol=1e-16)
    assert_allclose(work.sum(axis=0), 1.0, atol=1e-12)
