"""The certificate's acceleration bound: rigorous for every instant, tight, and filled in for old plan files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from planner.curves import accel_max, bernstein
from planner.formats import PlanFile, load_plan

OLD_PLAN = Path(__file__).resolve().parents[1] / "data" / "detection-2-beta.plan.json"


def _dense_accel_max(cpts: np.ndarray, duration_s: float) -> float:
    d1 = bernstein.derivative(cpts, duration_s=duration_s)
    d2 = bernstein.derivative(d1, duration_s=duration_s)
    acc = bernstein.evaluate(d2, np.linspace(0.0, 1.0, 20001))
    return float(np.linalg.norm(acc, axis=1).max())


def test_hand_worked_parabola_and_cubic() -> None:
    # C(s) = 2 s (1 - s) * (0, 4) on t_f = 2: y(t) = 4 t (2 - t) / 2, y'' = -4 m/s^2 everywhere
    assert_allclose(accel_max(np.array([[0.0, 0.0], [0.0, 4.0], [0.0, 0.0]]), 2.0), 4.0)
    # cubic x(s) = s^3 (control points 0, 0, 0, 1) on t_f = 1: x'' = 6 s, largest 6 at s = 1
    assert_allclose(accel_max(np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [1.0, 0.0]]), 1.0), 6.0, rtol=1e-9)
    # a straight line at constant speed has no acceleration
    assert accel_max(np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [3.0, 3.0]]), 4.0) == 0.0
    assert accel_max(np.array([[0.0, 0.0], [5.0, 0.0]]), 1.0) == 0.0


@settings(max_examples=60, deadline=None)
@given(
    st.integers(min_value=3, max_value=9).flatmap(
        lambda n: st.lists(st.tuples(st.floats(-200, 200), st.floats(-200, 200)), min_size=n + 1, max_size=n + 1)
    ),
    st.floats(min_value=1.0, max_value=60.0),
)
def test_bound_encloses_dense_samples_and_is_tight(points: list[tuple[float, float]], duration_s: float) -> None:
    cpts = np.array(points, dtype=float)
    bound = accel_max(cpts, duration_s)
    dense = _dense_accel_max(cpts, duration_s)
    assert bound >= dense - 1e-9
    # within the relative tolerance of the branch and bound, plus the sampling error of 20001 samples
    assert bound <= dense * (1 + 1e-5) + 1e-9
    # and never above the plain convex-hull bound of the second derivative's control points
    d2 = bernstein.derivative(bernstein.derivative(cpts, duration_s=duration_s), duration_s=duration_s)
    assert bound <= float(np.linalg.norm(d2, axis=1).max()) + 1e-9


def test_old_plan_file_without_the_bound_is_read_and_gets_it_from_the_control_points() -> None:
    data = json.loads(OLD_PLAN.read_text())
    assert "accel_max_m_s2" not in data["certificate"]  # written before the bound existed
    plan = load_plan(OLD_PLAN)
    cpts = np.array(data["control_points_m"], dtype=float)
    assert plan.certificate.accel_max_m_s2 is not None
    assert_allclose(plan.certificate.accel_max_m_s2, _dense_accel_max(cpts, data["duration_s"]), rtol=1e-4)
    # a stored bound is kept as written, not recomputed
    data["certificate"]["accel_max_m_s2"] = 7.5
    assert PlanFile.model_validate(data).certificate.accel_max_m_s2 == 7.5


def test_remainder_is_the_same_curve_from_the_cut_and_keeps_a_valid_certificate() -> None:
    plan = load_plan(OLD_PLAN)
    rest = plan.remainder(12.5)
    assert rest.duration_s == 17.5 and rest.degree == plan.degree
    u = np.linspace(0.0, 17.5, 301)
    whole, tail = plan.trajectory(), rest.trajectory()
    assert_allclose(tail.position(u), whole.position(u + 12.5), atol=1e-9)
    assert_allclose(tail.velocity(u), whole.velocity(u + 12.5), atol=1e-9)
    assert tail.speed(u).max() <= rest.certificate.speed_max_m_s + 1e-9
    assert np.linalg.norm(tail.acceleration(u), axis=1).max() <= rest.certificate.accel_max_m_s2 + 1e-9
    assert plan.remainder(0.0).control_points_m == plan.control_points_m
    for bad in (-1.0, 30.0, float("nan")):
        with pytest.raises(ValueError, match=r"0 <= t_s < duration_s = 30.0 s"):
            plan.remainder(bad)
