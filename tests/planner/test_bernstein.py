"""Bernstein algebra against direct evaluation (property tests with hypothesis)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from numpy.testing import assert_allclose

from planner.curves import bernstein, bp_max, bp_min, split_halves

coords = st.floats(min_value=-100, max_value=100, allow_nan=False, allow_infinity=False)


def cpts_strategy(max_degree: int = 12, dim: int = 2):
    return st.integers(min_value=1, max_value=max_degree).flatmap(
        lambda n: arrays(np.float64, (n + 1, dim), elements=coords)
    )


def direct(cpts: np.ndarray, s: float) -> np.ndarray:
    """Loop oracle: eq. 2.1 summed term by term."""
    n = cpts.shape[0] - 1
    return sum(math.comb(n, i) * s**i * (1 - s) ** (n - i) * cpts[i] for i in range(n + 1))


S = np.array([0.0, 0.125, 0.25, 0.5, 0.75, 1.0])


@given(cpts_strategy())
def test_evaluate_matches_direct_sum(cpts: np.ndarray) -> None:
    got = bernstein.evaluate(cpts, S)
    want = np.array([direct(cpts, s) for s in S])
    assert_allclose(got, want, atol=1e-9, rtol=1e-12)


@given(cpts_strategy(), st.integers(min_value=0, max_value=10))
def test_elevation_keeps_the_curve(cpts: np.ndarray, extra: int) -> None:
    n = cpts.shape[0] - 1
    up = bernstein.elevate(cpts, n + extra)
    assert up.shape == (n + extra + 1, 2)
    assert_allclose(bernstein.evaluate(up, S), bernstein.evaluate(cpts, S), atol=1e-9)


@given(cpts_strategy(8, 1), cpts_strategy(8, 1))
def test_product_matches_pointwise_product(p: np.ndarray, q: np.ndarray) -> None:
    prod = bernstein.product(p, q)
    assert prod.shape[0] == p.shape[0] + q.shape[0] - 1
    assert_allclose(bernstein.evaluate(prod, S), bernstein.evaluate(p, S) * bernstein.evaluate(q, S), atol=1e-7)


@given(cpts_strategy(), st.floats(min_value=0.5, max_value=60))
def test_derivative_matches_finite_differences(cpts: np.ndarray, duration: float) -> None:
    d = bernstein.derivative(cpts, duration_s=duration)
    t = np.array([0.3, 0.5, 0.7])
    h = 1e-6
    num = (bernstein.evaluate(cpts, t + h) - bernstein.evaluate(cpts, (t - h))) / (2 * h) / duration
    assert_allclose(bernstein.evaluate(d, t), num, atol=1e-4 * (1 + np.abs(num).max()))


@given(cpts_strategy(), st.floats(min_value=0.05, max_value=0.95))
def test_split_pieces_reproduce_the_curve(cpts: np.ndarray, cut: float) -> None:
    left, right = bernstein.split(cpts, cut)
    u = np.linspace(0, 1, 5)
    assert_allclose(bernstein.evaluate(left, u), bernstein.evaluate(cpts, cut * u), atol=1e-8)
    assert_allclose(bernstein.evaluate(right, u), bernstein.evaluate(cpts, cut + (1 - cut) * u), atol=1e-8)


@given(cpts_strategy(12, 1))
def test_batch_halving_matches_de_casteljau(cpts: np.ndarray) -> None:
    left, right = split_halves(cpts[:, 0][None, :])
    ref_left, ref_right = bernstein.split(cpts, 0.5)
    assert_allclose(left[0], ref_left[:, 0], atol=1e-9)
    assert_allclose(right[0], ref_right[:, 0], atol=1e-9)


@settings(max_examples=60)
@given(cpts_strategy(10, 1))
def test_certified_bounds_enclose_dense_samples(cpts: np.ndarray) -> None:
    values = bernstein.evaluate(cpts, np.linspace(0, 1, 4001))[:, 0]
    tol = 1e-6 * (1 + np.abs(cpts).max())
    upper = bp_max(cpts[:, 0], tol=tol)
    lower = bp_min(cpts[:, 0], tol=tol)
    assert upper >= values.max() - 1e-9
    assert lower <= values.min() + 1e-9
    # and they are tight: within the tolerance plus the sampling error
    span = np.ptp(values) + 1.0
    assert upper - values.max() <= tol + 1e-3 * span
    assert values.min() - lower <= tol + 1e-3 * span


def test_hand_worked_quadratic() -> None:
    # C(s) = (1 - s)^2 * 0 + 2 s (1 - s) * 1 + s^2 * 0 = 2 s (1 - s): peak 0.5 at s = 1/2
    c = np.array([0.0, 1.0, 0.0])
    assert_allclose(bernstein.evaluate(c, [0.5]), [[0.5]])
    assert abs(bp_max(c, tol=1e-9) - 0.5) < 1e-8
    # dC/dt = (2 / t_f) [P1 - P0, P2 - P1] = [1, -1] for t_f = 2
    assert_allclose(bernstein.derivative(c, duration_s=2.0), [[1.0], [-1.0]])
    assert_allclose(bernstein.elevate(c, 3), [[0.0], [2 / 3], [2 / 3], [0.0]])
