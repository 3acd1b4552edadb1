import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from estimator import priors
from estimator.errors import MapError, ScanError
from estimator.grid import Grid
from estimator.map import ProbabilityMap, Scan, fuse
from estimator.obstacles import Obstacles
from estimator.sensor import SensorModel

# shape_alpha 1: r = 1 on the whole footprint, so p_D is the override or exactly 1
FLAT_SENSOR = SensorModel(fov_rad=3.2, range_min_m=0.0, range_max_m=1.5, shape_alpha=1.0, false_alarm_ratio=0.5)
G3 = Grid(0.0, 2.0, 0.0, 2.0, 3)


def _uniform_map(grid=G3, sensor=FLAT_SENSOR, **kw):
    free = np.ones(grid.shape, bool)
    return ProbabilityMap.from_prior(grid, priors.uniform(grid, free), sensor=sensor, **kw)


def _assert_invariants(m):
    v = m.flat
    assert np.isfinite(v).all()
    assert np.all(v >= 0)
    assert_allclose(np.sum(v), 1.0, rtol=0, atol=1e-12)
    assert np.all(v[~m.free.ravel()] == 0)


def test_hand_worked_3x3_correction():
    # vehicle at (0, 1) looking +x: columns x = 0 and x = 1 are in view (6 cells), x = 2 is not
    m = _uniform_map(p_detect=0.8, p_false=0.2)
    report = m.correct(Scan(0.0, [0.0, 1.0], 0.0, [[1.0, 1.0]]))
    assert report.cells_in_view == 6 and report.detections_used == 1 and not report.degenerate
    # detected cell: 0.8/9 / (0.8/9 + 0.2 * 8/9) = 1/3; others in view 1/33; out of view 1/9;
    # total 27/33 -> 11/27, 1/27, 11/81
    expected = np.array([[1 / 27, 1 / 27, 11 / 81], [1 / 27, 11 / 27, 11 / 81], [1 / 27, 1 / 27, 11 / 81]])
    assert_allclose(m.values, expected, rtol=1e-13)
    _assert_invariants(m)


def test_hand_worked_sensor_rate_against_direct_eq_4_6():
    g = Grid(0.0, 30.0, 0.0, 30.0, 4)
    sensor = SensorModel(fov_rad=2.0, range_min_m=0.0, range_max_m=25.0, shape_alpha=3.0, false_alarm_ratio=0.1)
    prior = np.arange(1.0, 17.0)
    prior /= prior.sum()
    m = ProbabilityMap.from_prior(g, prior, sensor=sensor)
    scan = Scan(0.0, [5.0, 5.0], 0.7, [[20.0, 20.0]])
    m.correct(scan)
    r = sensor.rate(np.array([[5.0, 5.0]]), np.array([0.7]), g.cells_xy)[0]
    new = prior.copy()
    for j in range(16):
        if r[j] > 0:
            pd, pf = r[j], 0.1 * r[j]
            p = prior[j]
            if j == 2 * 4 + 2:
                new[j] = pd * p / (pd * p + pf * (1 - p))
            else:
                new[j] = (1 - pd) * p / ((1 - pd) * p + (1 - pf) * (1 - p))
    assert (r > 0).sum() >= 3 and r[10] > 0
    assert_allclose(m.flat, new / new.sum(), rtol=1e-13)


def test_occlusion_keeps_hidden_cells():
    g = Grid(0.0, 20.0, 0.0, 20.0, 21)
    ob = Obstacles(circles=np.array([[10.0, 10.0, 2.0]]))
    sensor = SensorModel(fov_rad=1.0, range_min_m=0.0, range_max_m=15.0, shape_alpha=2.0, false_alarm_ratio=0.1)
    p = priors.uniform(g, ob.free_mask(g))
    m = ProbabilityMap.from_prior(g, p, sensor=sensor, obstacles=ob)
    before = m.flat
    m.correct(Scan(0.0, [4.0, 10.0], 0.0, []))
    after = m.flat
    # (16, 10) is straight behind the obstacle: unchanged up to normalisation, more likely than (7, 10)
    j_hidden, j_seen = 10 * 21 + 16, 10 * 21 + 7
    ratio = after[j_hidden] / before[j_hidden]
    assert after[j_seen] < before[j_seen]
    assert_allclose(after[10 * 21 + 20] / before[10 * 21 + 20], ratio)  # out of range, same ratio
    _assert_invariants(m)


def test_empty_scan_and_vehicle_outside_area():
    m = _uniform_map()
    far = m.correct(Scan(0.0, [50.0, 50.0], 0.0))
    assert far.cells_in_view == 0
    assert_allclose(m.flat, 1 / 9)
    # vehicle just outside the area, looking in: sees the x = 0 column
    near = m.correct(Scan(1.0, [-0.5, 1.0], 0.0, np.zeros((0, 2))))
    assert near.cells_in_view >= 1
    _assert_invariants(m)


def test_detection_outside_grid_leaves_map_untouched():
    m = _uniform_map()
    m.correct(Scan(0.0, [0.0, 1.0], 0.0, [[1.0, 1.0]]))
    before = m.to_json()
    with pytest.raises(ScanError, match=r"detection 1 at \[2.5, 1.0\] m is outside the grid"):
        m.correct(Scan(0.0, [0.0, 1.0], 0.0, [[1.0, 1.0], [2.5, 1.0]]))
    with pytest.raises(ScanError):
        m.assimilate(Scan(5.0, [0.0, 1.0], 0.0, [[9.0, 9.0]]))
    assert m.to_json() == before


def test_detection_out_of_view_is_ignored():
    m = _uniform_map(p_detect=0.8, p_false=0.2)
    report = m.correct(Scan(0.0, [0.0, 1.0], 0.0, [[2.0, 2.0]]))
    assert report.detections_used == 0 and report.detections_ignored == 1
    _assert_invariants(m)


def test_degenerate_correction_keeps_map():
    free = np.ones(G3.shape, bool)
    m = ProbabilityMap.from_prior(G3, priors.known(G3, free, position_m=[1.0, 1.0]), sensor=FLAT_SENSOR, p_detect=1.0, p_false=0.0)
    report = m.correct(Scan(0.0, [0.0, 1.0], 0.0))
    assert report.degenerate and "kept unchanged" in report.message
    assert m.flat[4] == 1.0
    _assert_invariants(m)


def test_ideal_sensor_pins_the_target():
    free = np.ones(G3.shape, bool)
    m = ProbabilityMap.from_prior(G3, priors.uniform(G3, free), sensor=FLAT_SENSOR, p_detect=1.0, p_false=0.0)
    m.correct(Scan(0.0, [0.0, 1.0], 0.0, [[1.0, 0.0]]))
    # target cell 1 -> 1, other cells in view -> 0, the three unseen cells keep 1/9: 1 / (1 + 3/9)
    assert_allclose(m.flat[1], 0.75)
    assert m.peak().cell_index == 1 and m.peak().position_m == (1.0, 0.0)


def test_predict_steps_and_carry():
    g = Grid(0.0, 40.0, 0.0, 40.0, 9)  # dx = 5 m
    free = np.ones(g.shape, bool)
    m = ProbabilityMap.from_prior(g, priors.known(g, free, position_m=[20, 20]), sensor=FLAT_SENSOR, target_speed_max_m_s=2.0)
    assert m.predict(2.0) == 0 and m.predict(1.0) == 1  # 2.5 s period: the remainder carried
    assert_allclose(m.values[3:6, 3:6], 1 / 9)
    assert m.time_s == 3.0
    assert m.advance_to(10.0) == 3
    _assert_invariants(m)
    with pytest.raises(MapError, match="back to"):
        m.advance_to(1.0)
    with pytest.raises(MapError, match="dt_s >= 0"):
        m.predict(-1.0)


def test_fixed_target_predict_only_moves_clock():
    m = _uniform_map()
    assert m.predict(100.0) == 0 and m.time_s == 100.0
    with pytest.raises(MapError, match="fixed-target"):
        _ = m.operator


def test_fuse_eq_4_8():
    a = np.array([[0.5, 0.5], [0.0, 0.0]])
    b = np.array([[0.5, 0.0], [0.25, 0.25]])
    assert_allclose(fuse([a, b]), [[0.75, 0.5], [0.25, 0.25]])
    assert_allclose(ProbabilityMap.fuse([_uniform_map()]), np.full((3, 3), 1 / 9))
    with pytest.raises(MapError, match="shape"):
        fuse([a, np.zeros((3, 3))])
    with pytest.raises(MapError, match="at least one"):
        fuse([])


def test_json_round_trip_exact():
    g = Grid(-3.0, 17.0, 2.0, 22.0, 11)
    ob = Obstacles(circles=np.array([[5.0, 10.0, 3.1]]), polygons=(np.array([[10.0, 15.0], [14.0, 15.0], [12.0, 19.0]]),))
    sensor = SensorModel(fov_rad=1.9, range_min_m=0.5, range_max_m=9.0, shape_alpha=2.5, false_alarm_ratio=0.15)
    m = ProbabilityMap.from_prior(g, priors.uniform(g, ob.free_mask(g)), sensor=sensor, obstacles=ob, target_speed_max_m_s=1.3, p_false=0.05)
    rng = np.random.default_rng(0)
    for k in range(5):
        m.assimilate(Scan(1.7 * (k + 1), rng.uniform(-3, 17, 2), rng.uniform(-3, 3), rng.uniform(2, 17, (2, 2))))
    twin = ProbabilityMap.from_json(m.to_json())
    np.testing.assert_array_equal(twin.flat, m.flat)
    assert twin.time_s == m.time_s and twin.sensor == m.sensor and twin.grid == m.grid
    np.testing.assert_array_equal(twin.free, m.free)
    assert twin.to_json() == m.to_json()
    scan = Scan(20.0, [5.0, 5.0], 1.0)
    twin.assimilate(scan)
    m.assimilate(scan)
    np.testing.assert_array_equal(twin.flat, m.flat)


@pytest.mark.parametrize(
    "mutate, words",
    [
        (lambda d: d.update(values=d["values"][:-1]), "shape"),
        (lambda d: d.update(extra=1), "unknown"),
        (lambda d: d.update(format="other"), "format"),
        (lambda d: d["grid"].update(n=1), "n >= 2"),
        (lambda d: d.update(values=[-1.0] + d["values"][1:]), ">= 0"),
    ],
)
def test_from_json_rejects(mutate, words):
    doc = json.loads(_uniform_map().to_json())
    mutate(doc)
    with pytest.raises(MapError, match=words):
        ProbabilityMap.from_json(json.dumps(doc))
    with pytest.raises(MapError, match="JSON"):
        ProbabilityMap.from_json("{not json")


def test_prior_validation():
    with pytest.raises(MapError, match="sum to 1"):
        ProbabilityMap.from_prior(G3, np.full((3, 3), 0.5), sensor=FLAT_SENSOR)
    with pytest.raises(MapError, match="shape"):
        ProbabilityMap.from_prior(G3, np.full(8, 1 / 8), sensor=FLAT_SENSOR)
    ob = Obstacles(circles=np.array([[0.0, 0.0, 0.5]]))
    with pytest.raises(MapError, match="obstacle cell 0"):
        ProbabilityMap.from_prior(G3, np.full((3, 3), 1 / 9), sensor=FLAT_SENSOR, obstacles=ob)
    with pytest.raises(MapError, match="p_detect"):
        _uniform_map(p_detect=1.2)


@pytest.mark.parametrize(
    "args, words",
    [
        ((0.0, [1.0], 0.0), "vehicle_xy_m"),
        ((float("nan"), [1.0, 1.0], 0.0), "time_s"),
        ((0.0, [1.0, 1.0], 0.0, [[1.0, 2.0, 3.0]]), r"\(k, 2\)"),
        ((0.0, [1.0, 1.0], 0.0, [[1.0, np.inf]]), "finite"),
    ],
)
def test_scan_validation(args, words):
    with pytest.raises(ScanError, match=words):
        Scan(*args)


GRID9 = Grid(0.0, 80.0, 0.0, 80.0, 9)
OBST9 = Obstacles(circles=np.array([[40.0, 40.0, 12.0]]), polygons=(np.array([[5.0, 60.0], [20.0, 60.0], [12.0, 75.0]]),))
coord = st.floats(min_value=-40.0, max_value=120.0, allow_nan=False)
inside = st.floats(min_value=0.0, max_value=80.0, allow_nan=False)
scans = st.lists(
    st.tuples(
        st.tuples(coord, coord),
        st.floats(min_value=-7.0, max_value=7.0, allow_nan=False),
        st.lists(st.tuples(inside, inside), max_size=4),
        st.floats(min_value=0.0, max_value=30.0, allow_nan=False),
    ),
    min_size=1,
    max_size=8,
)


@settings(max_examples=60, deadline=None)
@given(
    steps=scans,
    ratio=st.floats(min_value=0.0, max_value=1.0),
    alpha=st.floats(min_value=1.0, max_value=6.0),
    constants=st.sampled_from([(None, None), (1.0, 0.0), (0.7, 0.3), (1.0, None), (None, 1.0)]),
    moving=st.booleans(),
)
def test_invariants_under_random_scans(steps, ratio, alpha, constants, moving):
    sensor = SensorModel(fov_rad=2.0, range_min_m=0.0, range_max_m=35.0, shape_alpha=alpha, false_alarm_ratio=ratio)
    free = OBST9.free_mask(GRID9)
    m = ProbabilityMap.from_prior(
        GRID9,
        priors.beta_area(GRID9, free, mode_m=[50.0, 30.0], alpha=4.0),
        sensor=sensor,
        obstacles=OBST9,
        target_speed_max_m_s=3.0 if moving else None,
        p_detect=constants[0],
        p_false=constants[1],
    )
    for pos, psi, dets, dt in steps:
        m.predict(dt)
        _assert_invariants(m)
        m.correct(Scan(m.time_s, list(pos), psi, np.array(dets, dtype=float).reshape(-1, 2)))
        _assert_invariants(m)


def test_huge_clock_jump_refused():
    g = Grid(0.0, 40.0, 0.0, 40.0, 9)
    free = np.ones(g.shape, bool)
    m = ProbabilityMap.from_prior(g, priors.uniform(g, free), sensor=FLAT_SENSOR, target_speed_max_m_s=2.0)
    with pytest.raises(MapError, match="prediction steps"):
        m.predict(1.7e9)
    assert m.time_s == 0.0
    with pytest.raises(MapError, match="prediction steps"):
        m.assimilate(Scan(1.7e9, [1.0, 1.0], 0.0))
    assert m.time_s == 0.0
