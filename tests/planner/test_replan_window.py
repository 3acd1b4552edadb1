"""Window replans: the committed stretch is the warm start, and a replan is flown only when it is better.

Real replans on a small version of scenario 2 (21 x 21 grid, 21 frames); the
miss probabilities are recomputed here with the simulator's camera model
(``estimator.correction.footprints``), apart from the planner's objective.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from estimator.correction import footprints
from estimator.map import Scan
from planner.curves import CompositeTrajectory
from planner.formats import parse_mission
from planner.planning import plan_mission
from planner.program import build_context
from planner.replanning import AdaptiveSearch, Replan, ReplanError, ReplanSettings, replan

SCENARIOS = Path(__file__).resolve().parents[2] / "gcs" / "scenarios"


@pytest.fixture(scope="module")
def small():
    data = json.loads((SCENARIOS / "detection-2-beta.json").read_text())
    # the evaluation cap, not the clock, ends the planning: the same plan on a busy machine
    data["planner"].update(grid_points=21, time_samples=21, elevation_degree=20, time_budget_s=120.0, degree=6,
                           segments=3, max_evaluations=80)
    mission = parse_mission(data)
    result = plan_mission(mission)
    assert result.success, result.message
    return mission, build_context(mission), result.plan.trajectory()


def miss_after(ctx, flat: np.ndarray, curve, start_s: float, switch_s: float) -> float:
    """The chance a target distributed as ``flat`` is missed by every frame after ``switch_s`` (fixed target)."""
    m = ctx.mission
    times = switch_s + m.nominal_duration_s / (m.planner.time_samples - 1) * np.arange(1, m.planner.time_samples)
    times = times[times <= m.nominal_duration_s + 1e-9]
    xy = np.asarray(curve.position(times - start_s))
    v = np.asarray(curve.velocity(times - start_s))
    u = np.array(flat, dtype=float)
    for fp in footprints(ctx.sensor, ctx.obstacles, ctx.grid, xy, np.arctan2(v[:, 1], v[:, 0])):
        u[fp.cells] *= 1.0 - fp.p_d
    return float(u.sum())


def dense_certificate_holds(mission, traj) -> None:
    t = np.linspace(0.0, traj.duration_s, 3001)
    lim = mission.limits
    assert traj.speed(t).max() <= lim.v_max_m_s * (1 + 1e-9)
    xy = traj.position(t)
    a = mission.area
    assert (xy[:, 0] >= a.x_min_m - 1e-9).all() and (xy[:, 0] <= a.x_max_m + 1e-9).all()
    for cx, cy, r in mission.circles():
        assert np.hypot(xy[:, 0] - cx, xy[:, 1] - cy).min() - r >= mission.safety_distance_m - 1e-6


def fly(mission, ctx, plan, settings: ReplanSettings, *, seed: int) -> list[tuple[Replan, float, float, bool]]:
    """Fly the committed plan with replans over seeded scans (false reports only: the target is elsewhere).

    Returns per replan tried: the replan, the committed plan's and the candidate's miss probability after the
    switch on the planning map (recomputed here), and whether the search then flew the candidate.
    """
    rng = np.random.default_rng(seed)
    tried: list[Replan] = []

    def solve(**kw) -> Replan:
        out = replan(ctx, **kw)
        tried.append(out)
        return out

    search = AdaptiveSearch(mission, plan, settings=settings, context=ctx, solver=solve)
    times = np.linspace(0.0, mission.nominal_duration_s, mission.planner.time_samples)
    rows = []
    for k, t in enumerate(times):
        xy = search.position(np.array([t]))[0]
        v = search.velocity(np.array([t]))[0]
        psi = mission.start_psi_rad if k == 0 else math.atan2(v[1], v[0])
        fp = footprints(ctx.sensor, ctx.obstacles, ctx.grid, xy[None, :], np.array([psi]))[0]
        reported = fp.cells[rng.random(fp.cells.size) < 4.0 * fp.p_f]  # a few false reports
        scan = Scan(time_s=float(t), vehicle_xy_m=xy, psi_rad=float(psi), detections_xy_m=ctx.grid.cells_xy[reported])
        before, before_start = search.plan, search.plan_start_s
        search.observe([scan])
        flat = search.planning_map.copy()  # the map the replan (if due) is computed on
        count = len(tried)
        search.step(float(t))
        if len(tried) > count:
            r = tried[-1]
            old = miss_after(ctx, flat, before, before_start, r.start_s)
            new = miss_after(ctx, flat, r.trajectory, r.start_s, r.start_s)
            rows.append((r, old, new, search.plan is r.trajectory))
            if search.plan is not r.trajectory:
                assert search.plan is before and search.plan_start_s == before_start
    return rows


@pytest.mark.parametrize(("window_segments", "evaluations"), [(4, 40), (None, 1)])
def test_a_replan_is_flown_only_when_it_misses_less_than_the_committed_plan(small, window_segments, evaluations) -> None:
    """On the map of the moment, recomputed apart: every flown replan misses less; every worse one is refused.

    The second case is the one-curve replan stopped at its start, the rest of the 3-segment plan fitted by
    one curve: a real candidate that misses more than the committed plan.
    """
    mission, ctx, plan = small
    settings = ReplanSettings(time_budget_s=0.0, period_s=4.0, window_segments=window_segments,
                              max_evaluations=evaluations, rejoin_s=None if window_segments is None else 4.0)
    rows = fly(mission, ctx, plan, settings, seed=3)
    assert len(rows) >= 4
    for r, old, new, flown in rows:
        rec = r.record
        assert rec.j_before == pytest.approx(old, rel=1e-9, abs=1e-12)  # the planner's J is the miss probability
        assert rec.j_after == pytest.approx(new, rel=1e-9, abs=1e-12)
        assert flown == rec.accepted
        if flown:
            assert new < old and rec.certified
            dense_certificate_holds(mission, r.trajectory)
            assert rec.join_position_error_m < 1e-6 and rec.join_velocity_error_m_s < 1e-6
        else:
            assert new >= old - 1e-12 or not rec.certified
    if window_segments is not None:  # warm-started from the committed stretch: never a worse candidate
        assert all(new <= old + 1e-12 for _, old, new, _ in rows)
        assert sum(flown for *_, flown in rows) >= 3
    else:  # the fitted curve misses more than the committed plan: refused, the plan is kept
        assert sum(new > old + 1e-6 and not flown for _, old, new, flown in rows) >= 2


def test_the_window_starts_from_the_committed_stretch_and_rejoins_its_tail(small) -> None:
    mission, ctx, plan = small
    flat = ctx.prior.ravel()
    kept = replan(ctx, flat, plan, plan_start_s=0.0, switch_s=6.0, reason="period",
                  settings=ReplanSettings(time_budget_s=0.0, max_evaluations=1))
    # one evaluation: the solver's start, the committed stretch itself, has the committed plan's J: no gain
    assert not kept.accepted and "no gain" in kept.record.message
    assert kept.record.j_after == pytest.approx(kept.record.j_before, rel=1e-9)
    t = np.linspace(0.0, 24.0, 97)
    assert_allclose(kept.trajectory.position(t), plan.position(6.0 + t), atol=1e-6)
    out = replan(ctx, flat, plan, plan_start_s=0.0, switch_s=6.0, reason="period",
                 settings=ReplanSettings(time_budget_s=0.0, segment_s=3.0, window_segments=3))
    assert out.accepted and out.record.j_after < out.record.j_before, out.record.message
    new = out.trajectory
    assert isinstance(new, CompositeTrajectory) and new.duration_s == pytest.approx(24.0)
    assert "rejoining the plan" in out.record.message
    end = 9.0  # three segments of 3 s: the rest is the committed plan's tail
    after = np.linspace(end + 1e-6, 24.0, 50)
    assert_allclose(new.position(after), plan.position(6.0 + after), atol=1e-9)
    for f in ("position", "velocity", "acceleration"):  # C2 at the switch and where it rejoins
        for at, ref in ((0.0, 6.0), (end, 6.0 + end)):
            got = getattr(new, f)(np.array([at - 1e-7, at + 1e-7]))
            assert_allclose(got[0], got[1], atol=1e-4)
            assert_allclose(got[1], getattr(plan, f)(np.array([ref]))[0], atol=1e-4)
    dense_certificate_holds(mission, new)
    assert_allclose(new.position(np.array([24.0]))[0], mission.goal.position_m, atol=1e-9)


def test_window_settings_are_checked() -> None:
    with pytest.raises(ReplanError, match="window_segments must be an integer from 1 to 64 or None, got 0"):
        ReplanSettings(window_segments=0)
    with pytest.raises(ReplanError, match="segment_s must be > 0 s"):
        ReplanSettings(segment_s=-2.0)


def test_a_window_shorter_than_two_frames_is_refused_naming_its_length(small) -> None:
    _, ctx, plan = small  # 21 frames over 30 s: 1.5 s apart
    with pytest.raises(ReplanError, match=r"1 segments of 0\.50 s\) holds 1 of the mission's frames, 1\.50 s apart"):
        replan(ctx, ctx.prior.ravel(), plan, plan_start_s=0.0, switch_s=6.0, reason="period",
               settings=ReplanSettings(time_budget_s=0.0, segment_s=0.5, window_segments=1))
