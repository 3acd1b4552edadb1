"""SimulatedCamera: the detection-rate model, occlusion, and detection statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl_fixtures import CameraSpec, ConfigError, SimulatedCamera
from sitl_fixtures.camera import blocked_by_circles, blocked_by_polygon, detection_rate

SPEC = CameraSpec(fov_deg=120.0, range_min_m=0.0, range_max_m=20.0, shape_alpha=3.0,
                  false_alarm_ratio=0.1)


def _grid(n=21, size=40.0):
    xs = np.linspace(0.0, size, n)
    gx, gy = np.meshgrid(xs, xs)
    return np.column_stack([gx.ravel(), gy.ravel()])


def _rate_loop(spec, pos, psi, cell):
    """Direct scalar evaluation of eq. 3.14-3.16 (the oracle for the vectorised kernel)."""
    dx, dy = cell[0] - pos[0], cell[1] - pos[1]
    d = math.hypot(dx, dy)
    eta = math.atan2(dy, dx) - psi
    eta = math.atan2(math.sin(eta), math.cos(eta))
    fov = math.radians(spec.fov_deg)
    dmin, dmax, a = spec.range_min_m, spec.range_max_m, spec.shape_alpha
    if abs(eta) > fov / 2 or not dmin <= d <= dmax:
        return 0.0
    r1 = (1 - (2 * eta / fov) ** 2) ** (a - 1)
    r2 = (1 - ((2 * d - dmin - dmax) / (dmax - dmin)) ** 2) ** (a - 1)
    return r1 * r2


def test_detection_rate_matches_a_loop_oracle():
    rng = np.random.default_rng(1)
    cells = rng.uniform(-30, 30, size=(500, 2))
    pos, psi = np.array([1.0, -2.0]), 0.7
    got = detection_rate(SPEC, pos, psi, cells)
    want = [_rate_loop(SPEC, pos, psi, c) for c in cells]
    np.testing.assert_allclose(got, want, atol=1e-12)


def test_detection_rate_hand_cases():
    pos = np.zeros(2)
    # Straight ahead at mid range: r = 1 (the normalised peak).
    assert detection_rate(SPEC, pos, 0.0, [[10.0, 0.0]])[0] == pytest.approx(1.0)
    # Half-way to the FOV edge on the mid-range circle: (1 - 1/4)^2 = 0.5625.
    p = [10 * math.cos(math.radians(30)), 10 * math.sin(math.radians(30))]
    assert detection_rate(SPEC, pos, 0.0, [p])[0] == pytest.approx(0.5625)
    # Behind the vehicle, or beyond range: 0.
    assert detection_rate(SPEC, pos, 0.0, [[-10.0, 0.0], [25.0, 0.0]]).tolist() == [0.0, 0.0]
    # Heading psi = pi/2 looks north (+y).
    assert detection_rate(SPEC, pos, math.pi / 2, [[0.0, 10.0]])[0] == pytest.approx(1.0)


def test_occlusion_by_circle_and_polygon():
    start = np.array([0.0, 0.0])
    ends = np.array([[10.0, 0.0], [10.0, 5.0], [0.0, 10.0], [4.0, 0.0]])
    circles = np.array([[5.0, 0.0, 1.0]])
    assert blocked_by_circles(start, ends, circles).tolist() == [True, False, False, False]
    square = np.array([[4.0, 4.0], [6.0, 4.0], [6.0, 6.0], [4.0, 6.0]])
    diag = np.array([[10.0, 10.0], [10.0, 0.0], [5.0, 5.0], [3.0, 3.0]])
    assert blocked_by_polygon(start, diag, square).tolist() == [True, False, True, False]
    # Clockwise vertices give the same answer.
    assert blocked_by_polygon(start, diag, square[::-1]).tolist() == [True, False, True, False]


def test_detection_frequency_matches_p_d_and_false_alarms_match_p_f():
    cells = _grid()
    target = np.array([28.5, 20.5])
    camera = SimulatedCamera(SPEC, target, np.random.default_rng(42))
    pos, psi = np.array([20.0, 20.0]), 0.0
    target_idx = camera.target_cell(cells)
    p = camera.probabilities(pos, psi, cells)
    p_d = detection_rate(SPEC, pos, psi, cells[target_idx:target_idx + 1])[0]
    assert p[target_idx] == pytest.approx(p_d)
    frames = 3000
    index = {tuple(c): i for i, c in enumerate(cells)}
    hits = np.zeros(len(cells))
    for k in range(frames):
        frame = camera.observe(pos, psi, cells, time_s=0.1 * k)
        hits[[index[tuple(d)] for d in frame.detections]] += 1
    freq = hits / frames
    sd = math.sqrt(p_d * (1 - p_d) / frames)
    assert abs(freq[target_idx] - p_d) < 4 * sd
    # False alarms elsewhere: pooled frequency equals the pooled p_F.
    others = np.ones(len(cells), dtype=bool)
    others[target_idx] = False
    expected = p[others].sum() * frames
    assert abs(hits[others].sum() - expected) < 4 * math.sqrt(expected)
    assert np.all(hits[p == 0] == 0)  # nothing is reported outside the field of view


def test_constant_probabilities_and_obstacles_block_the_target():
    cells = _grid()
    spec = CameraSpec(p_detect=0.9, p_false=0.0)
    camera = SimulatedCamera(spec, [30.0, 20.0], np.random.default_rng(0),
                             circles=[(25.0, 20.0, 2.0)])
    frame = camera.observe([20.0, 20.0], 0.0, cells, time_s=0.0)
    assert len(frame.detections) == 0  # the only possible report is hidden behind the disc
    clear = SimulatedCamera(spec, [30.0, 20.0], np.random.default_rng(0))
    hits = sum(len(clear.observe([20.0, 20.0], 0.0, cells, time_s=k).detections)
               for k in range(200))
    assert 170 <= hits <= 195  # 0.9 * 200 = 180, sd 4.2


def test_frames_are_deterministic_from_the_rng_and_moving_target_walks():
    cells = _grid()

    def run(seed):
        cam = SimulatedCamera(SPEC, [25.0, 20.0], np.random.default_rng(seed),
                              target_speed_max_m_s=2.0, bounds_m=(0, 40, 0, 40))
        out = [cam.observe([20.0, 20.0], 0.0, cells, time_s=k * 0.5).detections for k in range(50)]
        return out, cam.target_xy_m

    (a, ta), (b, tb) = run(5), run(5)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    np.testing.assert_array_equal(ta, tb)
    assert not np.allclose(ta, [25.0, 20.0])
    # Each 0.5 s step moves exactly speed * dt = 1 m (before clipping to the bounds).
    cam = SimulatedCamera(SPEC, [20.0, 20.0], np.random.default_rng(1), target_speed_max_m_s=2.0)
    cam.observe([0, 0], 0.0, cells, time_s=0.0)
    cam.observe([0, 0], 0.0, cells, time_s=0.5)
    assert np.linalg.norm(cam.target_xy_m - [20.0, 20.0]) == pytest.approx(1.0)


def test_bad_camera_input_is_a_clear_error():
    with pytest.raises(ConfigError, match="range_min_m < range_max_m"):
        CameraSpec(range_min_m=5.0, range_max_m=5.0)
    with pytest.raises(ConfigError, match="shape_alpha"):
        CameraSpec(shape_alpha=0.5)
    with pytest.raises(ConfigError, match="target_xy_m"):
        SimulatedCamera(SPEC, [1.0, float("nan")], np.random.default_rng(0))
    camera = SimulatedCamera(SPEC, [1.0, 1.0], np.random.default_rng(0))
    with pytest.raises(ConfigError, match=r"shape \(n, 2\)"):
        camera.observe([0, 0], 0.0, np.zeros((3, 3)), time_s=0.0)


@settings(max_examples=60, deadline=None)
@given(fov=st.floats(10.0, 360.0), dmin=st.floats(0.0, 10.0), span=st.floats(0.5, 50.0),
       alpha=st.floats(1.0, 6.0), psi=st.floats(-10.0, 10.0), seed=st.integers(0, 2**16))
def test_detection_rate_is_a_probability_and_zero_outside_the_footprint(fov, dmin, span, alpha,
                                                                        psi, seed):
    spec = CameraSpec(fov_deg=fov, range_min_m=dmin, range_max_m=dmin + span, shape_alpha=alpha)
    cells = np.random.default_rng(seed).uniform(-80, 80, size=(200, 2))
    r = detection_rate(spec, [0.0, 0.0], psi, cells)
    assert np.all((r >= 0.0) & (r <= 1.0 + 1e-12))
    d = np.hypot(cells[:, 0], cells[:, 1])
    assert np.all(r[(d < dmin) | (d > dmin + span)] == 0.0)
