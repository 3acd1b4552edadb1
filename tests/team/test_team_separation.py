"""Pairwise separation certified for every instant: hand-worked cases, a loop oracle, dense sampling."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.special import comb

from planner.curves import (
    CompositeTrajectory,
    bernstein,
    pair_separation,
    separation,
    team_separation,
)

DENSE = 10_000


def line(p0, p1, t_s=1.0, degree=1):
    return [(bernstein.elevate(np.array([p0, p1], dtype=float), degree), t_s)]


def dense_min(a, b, samples=DENSE):
    ta, tb = CompositeTrajectory.from_pieces(list(a)), CompositeTrajectory.from_pieces(list(b))
    t = np.linspace(0.0, ta.duration_s, samples)
    d = np.linalg.norm(ta.position(t) - tb.position(t), axis=1)
    return float(d.min()), float(t[int(np.argmin(d))])


def test_two_lines_crossing_at_the_same_instant_collide():
    a = line([-8, 0], [8, 0], 4.0)
    b = line([0, -8], [0, 8], 4.0)
    p = pair_separation(a, b, separation_m=2.0)
    assert p.lower_bound_m <= 1e-3 and p.sampled_min_m <= 1e-3
    assert p.at_time_s == pytest.approx(2.0, abs=1e-6)
    assert not p.holds and p.violated


def test_two_lines_crossing_offset_pass_at_c_over_root_two():
    # A - B = (u - 4, -u) with u = -8 + 16 s: |A - B|^2 = (u - 4)^2 + u^2, least at u = 2 (s = 5/8): 8
    a = line([-8, 0], [8, 0], 8.0, degree=3)
    b = line([4, -8], [4, 8], 8.0)
    p = pair_separation(a, b, separation_m=2.0)
    assert p.lower_bound_m == pytest.approx(2 * math.sqrt(2), abs=1e-6)
    assert p.sampled_min_m == pytest.approx(2 * math.sqrt(2), abs=1e-6)
    assert p.lower_bound_m <= p.sampled_min_m
    assert p.at_time_s == pytest.approx(5.0, abs=1e-4)
    assert p.holds and not p.violated


def test_parallel_lines_keep_their_offset():
    p = pair_separation(line([0, 0], [10, 0], 2.0), line([0, 3], [10, 3], 2.0), separation_m=3.0)
    assert p.lower_bound_m == pytest.approx(3.0, abs=1e-6)
    assert p.holds
    # flown against each other, they are closest (3 m) half way
    q = pair_separation(line([0, 0], [10, 0], 2.0), line([10, 3], [0, 3], 2.0), separation_m=3.5)
    assert q.lower_bound_m == pytest.approx(3.0, abs=1e-6) and q.at_time_s == pytest.approx(1.0, abs=1e-4)
    assert not q.holds and q.violated


def test_squared_distance_matches_a_loop_oracle():
    rng = np.random.default_rng(7)
    diff = rng.normal(size=(6, 2))
    d = len(diff) - 1
    oracle = np.zeros(2 * d + 1)
    for i in range(d + 1):
        for j in range(d + 1):
            oracle[i + j] += comb(d, i) * comb(d, j) / comb(2 * d, i + j) * float(diff[i] @ diff[j])
    assert_allclose(separation.squared_distance_bp(diff), oracle, rtol=1e-12, atol=1e-12)
    s = np.linspace(0, 1, 33)
    values = np.sum(bernstein.evaluate(diff, s) ** 2, axis=1)
    assert_allclose(bernstein.evaluate(oracle, s)[:, 0], values, rtol=1e-10, atol=1e-12)


def test_restrict_is_the_same_curve_on_the_sub_interval():
    rng = np.random.default_rng(3)
    cpts = rng.normal(size=(7, 2)) * 10
    u = np.linspace(0, 1, 17)
    for s0, s1 in ((0.0, 0.3), (0.25, 0.5), (0.6, 1.0), (0.0, 1.0)):
        sub = separation.restrict(cpts, s0, s1)
        assert_allclose(bernstein.evaluate(sub, u), bernstein.evaluate(cpts, s0 + u * (s1 - s0)), atol=1e-9)


def split_plan(cpts, duration, fractions):
    """One curve cut at the given fractions of its duration: the same motion, other breaks."""
    pieces, rest, used = [], np.asarray(cpts, dtype=float), 0.0
    for f in fractions:
        left, rest = bernstein.split(rest, (f - used) / (1.0 - used))
        pieces.append((left, (f - used) * duration))
        used = f
    pieces.append((rest, (1.0 - used) * duration))
    return pieces


def test_different_segment_breaks_give_the_same_certificate():
    rng = np.random.default_rng(11)
    a_curve = rng.uniform(0, 60, size=(6, 2))
    b_curve = rng.uniform(0, 60, size=(5, 2))
    whole = pair_separation([(a_curve, 20.0)], [(b_curve, 20.0)], separation_m=1.0)
    a = split_plan(a_curve, 20.0, [0.1, 0.45, 0.7])
    b = split_plan(b_curve, 20.0, [0.3, 0.45, 0.9])
    assert len(separation.common_intervals(a, b)) - 1 == 6  # 0.45 is shared
    cut = pair_separation(a, b, separation_m=1.0)
    assert cut.lower_bound_m == pytest.approx(whole.lower_bound_m, abs=1e-5)
    assert cut.sampled_min_m == pytest.approx(whole.sampled_min_m, abs=1e-5)


@pytest.mark.parametrize("seed", range(12))
def test_the_certificate_agrees_with_dense_sampling(seed):
    rng = np.random.default_rng(seed)
    plans = []
    for v in range(3):  # three composite plans of other degrees and breaks, over one duration
        degree = int(rng.integers(3, 7))
        cuts = sorted(rng.uniform(0.05, 0.95, size=int(rng.integers(0, 4))).tolist())
        curve = rng.uniform(0, 80, size=(degree + 1, 2)) + np.array([0.0, 15.0 * v])
        plans.append(split_plan(curve, 30.0, cuts))
    for p in team_separation(plans, separation_m=5.0):
        dmin, t_at = dense_min(plans[p.first], plans[p.second])
        assert p.lower_bound_m <= dmin + 1e-9, (p, dmin)
        assert p.sampled_min_m <= dmin + 1e-6  # the branch and bound found at least as close an instant
        assert p.sampled_min_m - p.lower_bound_m <= 1e-5
        ta = CompositeTrajectory.from_pieces(plans[p.first])
        tb = CompositeTrajectory.from_pieces(plans[p.second])
        at = np.array([p.at_time_s])
        assert float(np.linalg.norm(ta.position(at) - tb.position(at))) == pytest.approx(p.sampled_min_m, abs=1e-6)
        assert p.holds == (p.lower_bound_m >= 5.0)
        if p.holds:
            assert dmin >= 5.0


def test_plans_of_different_durations_are_refused():
    with pytest.raises(ValueError, match="equally long"):
        pair_separation(line([0, 0], [1, 0], 2.0), line([0, 5], [1, 5], 3.0), separation_m=1.0)
