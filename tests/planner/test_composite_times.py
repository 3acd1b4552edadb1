"""Free join times (planner.planning.composite_times): derivatives against finite differences, certified plans."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from planner.curves import certify
from planner.formats import parse_mission
from planner.planning import (
    MIN_SHARE,
    composite_program,
    free_join_program,
    join_derivatives,
    make_layout,
    plan_mission,
)
from planner.program import build_context, objective_for

SCENARIOS = Path(__file__).resolve().parents[2] / "gcs" / "scenarios"


def mission_with(name: str, **planner: object):
    data = json.loads((SCENARIOS / f"{name}.json").read_text())
    data["planner"].update(planner)
    return parse_mission(data)


def free_program(name: str, segments: int, degree: int, time_scale: float = 1.0):
    mission = mission_with(name, segments=segments, degree=degree)
    ctx = build_context(mission)
    program = composite_program(ctx, make_layout(ctx, segments, degree))
    k, tf = mission.planner.time_samples, mission.nominal_duration_s
    eye, zero = np.eye(k), np.zeros((k, k))
    on_samples = objective_for(ctx, degree, stage="final", sample_bases=(np.hstack([eye, zero]), np.hstack([zero, eye])))
    return mission, ctx, program, free_join_program(program, on_samples, np.linspace(0.0, tf, k), time_scale=time_scale)


def random_iterate(program, free, durations: np.ndarray, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    lay = program.layout
    n_pts = lay.segments * (lay.degree + 1)
    z = lay.pack(np.column_stack([np.linspace(20, 180, n_pts), 100 + 40 * np.sin(np.linspace(0, 6, n_pts))]))
    return free.pack(z + rng.normal(0.0, 5.0, len(z)), durations)


@pytest.mark.parametrize("degree", [4, 6])
def test_the_join_rule_derivative_matches_finite_differences_of_the_layout(degree: int) -> None:
    _, _, program, free = free_program("detection-2-beta", 4, degree)
    durations = np.array([7.0, 4.0, 5.5, 3.5])
    durations *= free.tf / durations.sum()
    w = random_iterate(program, free, durations, 1)
    dp = free._state(w).dp
    z = w[: program.layout.n_points_vars]
    for m in range(3):
        step = np.zeros(3)
        step[m] = 1e-6
        up, down = (free.layout_at(free.durations(free.pack(z, durations) + np.concatenate([np.zeros(len(z)), s])))
                    for s in (step, -step))
        fd = (up.control_points(z) - down.control_points(z)) / 2e-6
        np.testing.assert_allclose(dp[m], fd, rtol=1e-6, atol=1e-6 * float(np.abs(fd).max()))
    # the ratios' derivative alone is zero on every point no join fixes
    d = join_derivatives(free.layout_at(durations).control_points(z), degree, durations)
    fixed_rows = {k * (degree + 1) + i for k in range(1, 4) for i in (1, 2)}
    free_rows = [p for p in range(len(d[0])) if p not in fixed_rows]
    assert not d[:, free_rows].any()


@pytest.mark.parametrize(("name", "degree", "time_scale"),
                         [("detection-2-beta", 6, 17.0), ("detection-3-unknown-tf30-ks41", 4, 1.0)])
def test_j_and_every_row_have_the_derivatives_of_finite_differences(name: str, degree: int, time_scale: float) -> None:
    _, ctx, program, free = free_program(name, 4, degree, time_scale)
    durations = np.array([6.0, 9.0, 7.0, 8.0]) * free.tf / 30.0
    w = random_iterate(program, free, durations, 2)
    f0, grad = free.fun(w)
    # J on the identity bases is J of the composite curve at those durations
    fixed = composite_program(ctx, free.layout_at(durations))
    assert f0 == pytest.approx(fixed.fun(w[: program.layout.n_points_vars])[0], rel=1e-12)
    g0, jac = free.cons(w)
    rng = np.random.default_rng(3)
    picks = list(rng.choice(program.layout.n_points_vars, 4, replace=False)) + list(range(len(w) - 3, len(w)))
    for i in picks:
        e = np.zeros_like(w)
        e[i] = 1e-6
        fd = (free.fun(w + e)[0] - free.fun(w - e)[0]) / 2e-6
        assert fd == pytest.approx(grad[i], rel=1e-4, abs=1e-8), i
        fd_rows = (free.cons(w + e)[0] - free.cons(w - e)[0]) / 2e-6
        scale = max(1.0, float(np.abs(jac[:, i]).max()))
        assert np.abs(fd_rows - jac[:, i]).max() <= 1e-5 * scale, i
    # the last segment's duration row: T_{S-1} - T_min
    assert g0[-1] == pytest.approx(durations[-1] - MIN_SHARE * free.tf / 4)


def test_a_plan_with_free_join_times_is_certified_segment_by_segment() -> None:
    mission = mission_with("detection-2-beta", segments=4, degree=6, time_budget_s=20.0)
    result = plan_mission(mission)
    assert result.success, result.message
    plan = result.plan
    durations = np.array([s.duration_s for s in plan.segments])
    assert durations.sum() == pytest.approx(plan.duration_s, rel=1e-9)
    assert durations.min() >= MIN_SHARE * plan.duration_s / 4 * (1 - 1e-9)
    assert np.ptp(durations) > 1e-3  # the solver moved the joins
    assert "free join times" in plan.solver.initial_guess
    lim = mission.limits
    for seg in plan.segments:
        b = certify(np.asarray(seg.control_points_m), seg.duration_s, hull_degree=40, circles=mission.circles(),
                    polygons=mission.polygons(), area=(0, 200, 0, 200))
        assert b.speed_max_m_s <= lim.v_max_m_s * (1 + 1e-9)
        assert math.degrees(b.turn_rate_max_rad_s) <= lim.turn_rate_max_deg_s * (1 + 1e-9)
    traj = plan.trajectory()
    joins = np.cumsum(durations)[:-1]
    for what in ("position", "velocity", "acceleration"):  # C2 at the moved joins
        gap = np.abs(getattr(traj, what)(joins - 1e-9) - getattr(traj, what)(joins + 1e-9)).max()
        assert gap < 1e-5, (what, gap)
    ctx = build_context(mission)
    ts = np.linspace(0.0, plan.duration_s, mission.planner.time_samples)
    report = objective_for(ctx, 1, stage="report")
    sampled = report.value_of_poses(traj.position(ts), traj.heading_psi(ts), plan.duration_s)
    assert plan.objective == pytest.approx(sampled, rel=1e-9)



def test_an_infeasible_free_join_start_falls_back_to_equal_durations(monkeypatch) -> None:
    """A start that ends outside the limits with the join times free is solved again from the same
    start with equal durations (a real solve); after a feasible one, nothing more."""
    import dataclasses
    import time

    from planner.planning import composite_plan
    ctx = build_context(mission_with("detection-2-beta", segments=2, degree=5, max_evaluations=40))
    real_free, real_starts = composite_plan.free_join_candidate, composite_plan.starts
    refused = {"value": True}

    def free_join(*args, **kwargs):
        out = real_free(*args, **kwargs)
        return dataclasses.replace(out, violations=["refused by the test"] if refused["value"] else [])

    monkeypatch.setattr(composite_plan, "free_join_candidate", free_join)
    monkeypatch.setattr(composite_plan, "starts", lambda *a, **kw: real_starts(*a, **kw)[:1])
    for refuse in (True, False):
        refused["value"] = refuse
        got = composite_plan.plan_segments(ctx, 2, single=None, warm=None, deadline=time.perf_counter() + 120,
                                           should_stop=None)
        free = [c for c in got if c.guess.endswith("(2 segments, free join times)")]
        equal = [c for c in got if c.guess.endswith("(2 segments)")]
        assert free, [c.guess for c in got]
        if refuse:
            assert [c.guess.replace(" (2 segments)", "") for c in equal] == \
                   [c.guess.replace(" (2 segments, free join times)", "") for c in free]
            assert all(c.fractions == (0.5, 0.5) for c in equal)
        else:
            assert equal == []
