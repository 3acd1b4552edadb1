"""J where the grid resolves the camera, the reach bound, and the pattern guard's judgement at resolution."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from planner.curves import CompositeTrajectory
from planner.evaluation import Polyline, lattice_rate_sum_max, reach_bound
from planner.formats import load_plan, parse_mission
from planner.patterns import best_pattern, likely_box_lawnmower
from planner.planning import guard_pattern, plan_mission, resolved_judgement
from planner.program import build_context, resolution, resolved_miss, resolved_mission

ROOT = Path(__file__).resolve().parents[2]
WIDE = ROOT / "gcs" / "scenarios" / "wide"
DATA = ROOT / "tests" / "data"


def wide(name: str = "wide-1km-beta-10min") -> dict:
    return json.loads((WIDE / f"{name}.json").read_text())


def summed_rates(ctx, poses: int = 400) -> np.ndarray:
    """The rate one pose sums over the grid's nodes, at seeded poses near the area's centre."""
    rng = np.random.default_rng(7)
    x0, x1, y0, y1 = ctx.area
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    xy = centre + rng.uniform(-1.0, 1.0, (poses, 2)) * [ctx.grid.dx_m, ctx.grid.dy_m]
    psi = rng.uniform(0.0, 2 * np.pi, poses)
    cells = ctx.grid.cells_xy
    near = cells[np.hypot(*(cells - centre).T) < ctx.sensor.range_max_m + 3 * ctx.grid.dx_m]
    return ctx.sensor.rate(xy, psi, near).sum(axis=1)


def test_the_wide_grid_aliases_the_camera_and_the_resolved_grid_does_not():
    m = parse_mission(wide())
    coarse = summed_rates(build_context(m))
    fine = summed_rates(build_context(resolved_mission(m)))
    assert coarse.max() / coarse.min() > 2.0  # 20 m nodes under a 40 m camera: 0.51 to 1.22
    assert fine.max() / fine.min() < 1.15  # 10 m nodes
    # the mean is the footprint's integral over a cell's area either way
    assert fine.mean() == pytest.approx(4 * coarse.mean(), rel=0.02)  # four nodes per 20 m cell


def test_resolution_factors_cap_at_the_formats_limits():
    m = parse_mission(wide())  # 20 m nodes, 2 s samples at 10 m/s: 20 m between samples, a 40 m camera
    r = resolution(m)
    assert (r.grid, r.time, r.cell_m, r.step_m) == (2, 2, 10.0, 10.0) and not r.resolved
    assert (resolution(m, per_range=8).grid, resolution(m, per_range=8).time) == (4, 4)
    big = parse_mission(wide("wide-4km2-beta-30min"))  # 101 points, 901 samples
    r8 = resolution(big, per_range=8)
    assert (r8.grid, r8.time) == (4, 2)  # 401 points and 1801 samples: the caps (401, 2001)
    fine = resolved_mission(m)
    assert (fine.planner.grid_points, fine.planner.time_samples) == (101, 601)
    assert resolution(fine).resolved and resolved_mission(fine) is fine
    with pytest.raises(ValueError, match="per_range must be >= 1"):
        resolution(m, per_range=0)


def test_a_grid_prior_keeps_its_values_at_the_missions_nodes():
    m = parse_mission(wide("wide-1.5km-grid-15min"))
    fine = resolved_mission(m)
    k = resolution(m).grid
    n, nf = m.planner.grid_points, fine.planner.grid_points
    assert nf == (n - 1) * k + 1
    coarse_values = np.asarray(m.target.values, dtype=float).reshape(n, n)
    fine_values = np.asarray(fine.target.values, dtype=float).reshape(nf, nf)
    np.testing.assert_allclose(fine_values[::k, ::k], coarse_values, rtol=1e-12, atol=1e-15)
    mid = 0.5 * (coarse_values[:, :-1] + coarse_values[:, 1:])  # halfway between two nodes of a row
    np.testing.assert_allclose(fine_values[::k, k // 2::k][:, : n - 1], mid, rtol=1e-12, atol=1e-15)


def test_the_optimisers_gain_on_the_coarse_grid_is_the_grids_and_the_guard_sees_it():
    """A plan the optimiser made on the 20 m grid (60 s budget, stored): 0.03 below the pattern there,
    above it where the grid resolves the camera, and the same on grids twice as fine again."""
    m = parse_mission(wide())
    ctx = build_context(m)
    plan = load_plan(DATA / "wide-1km-beta-coarse-optimised.plan.json")
    pattern = guard_pattern(m, ctx)  # the guard's: chosen where the grid resolves the camera, J on the mission's grid
    assert plan.objective < pattern.objective - 0.02  # on the mission's grid
    judged = resolved_judgement(m, plan.pieces(), pattern.pieces)
    assert judged is not None and judged.plan > judged.pattern
    assert "5 m nodes, 5 m between samples" in judged.note  # judged on a grid an eighth of the range apart
    j4 = resolved_miss(m, [plan.trajectory()])  # a quarter of the range: 10 m nodes
    assert j4 == pytest.approx(judged.plan, abs=2e-3)  # resolved: a grid twice as fine changes it little
    assert j4 - plan.objective > 0.02  # while the mission's own grid was 0.03 off
    mower = likely_box_lawnmower(m, ctx=ctx)
    j_mower = resolved_miss(m, [Polyline(mower.path_m, m.limits.v_max_m_s)])
    assert abs(j_mower - mower.objective) < 0.01  # a lawnmower does not thread the nodes
    finest = resolved_mission(m, resolution(m, per_range=8))
    assert resolved_judgement(finest, plan.pieces(), pattern.pieces) is None  # as fine as the judgement


def test_resolved_miss_counts_every_team_member_and_refuses_a_wrong_count():
    m = parse_mission(wide())
    flight = Polyline(np.array([[20.0, 20.0], [600.0, 650.0], [900.0, 100.0]]), 10.0)
    one = resolved_miss(m, [flight])
    assert 0.0 < one < 1.0
    with pytest.raises(ValueError, match="1 vehicle"):
        resolved_miss(m, [flight, flight])


def small(start: tuple[float, float]) -> dict:
    d = wide()
    d.update(area={"x_min_m": 0, "x_max_m": 400, "y_min_m": 0, "y_max_m": 400}, duration_s=120.0)
    d["target"]["mode_m"] = [250, 260]
    d["start"]["position_m"] = list(start)
    d["planner"].update(grid_points=21, time_samples=61)
    return d


def test_the_reach_bound_is_below_every_flight_and_above_the_spread_without_reach():
    m = parse_mission(small((20.0, 20.0)))
    ctx = build_context(m)
    rate = lattice_rate_sum_max(ctx.sensor, ctx.grid.dx_m, ctx.grid.dy_m).upper
    bound = reach_bound(m, rate_sum=rate)
    assert bound.j_spread - 1e-12 <= bound.j_lower <= bound.j_primal + 1e-12
    assert bound.j_lower > bound.j_spread + 0.01  # the 330 m to the prior's middle cost a third of the 2 minutes
    mower = likely_box_lawnmower(m, ctx=ctx)
    pattern = best_pattern(ctx)
    for j in (mower.objective, pattern.objective):
        assert bound.j_lower <= j
    near = reach_bound(parse_mission(small((250.0, 260.0))), rate_sum=rate)
    assert near.j_lower < bound.j_lower  # from the prior's mode the reach costs less
    assert near.j_spread == pytest.approx(bound.j_spread, rel=1e-9)  # Koopman alone ignores the start
    unknown = small((20.0, 20.0))
    unknown["target"] = {"kind": "unknown", "speed_max_m_s": 1.0}
    with pytest.raises(ValueError, match="stays put"):
        reach_bound(parse_mission(unknown), rate_sum=rate)


@pytest.mark.slow
def test_a_guarded_wide_plan_is_never_worse_than_the_pattern_where_the_grid_resolves_the_camera():
    """The 1 km² scenario at a 20 s budget: optimised on the 10 m grid, J reported on the mission's 20 m grid,
    and whichever the guard returns is no worse than the pattern on the 5 m grid either."""
    data = wide()
    data["planner"]["time_budget_s"] = 20.0
    m = parse_mission(data)
    result = plan_mission(m)
    assert result.success, result.message
    plan = result.plan
    pattern = guard_pattern(m)  # the guard's own pattern
    finest = resolved_mission(m, resolution(m, per_range=8))
    j_plan = resolved_miss(m, [plan.trajectory()], resolved=finest)
    j_pattern = resolved_miss(m, [CompositeTrajectory.from_pieces(list(pattern.pieces))], resolved=finest)
    assert plan.objective <= pattern.objective + 1e-12 and j_plan <= j_pattern + 1e-9, (result.message, j_plan, j_pattern)
    if "pattern" not in result.message:
        assert any("optimised on a grid that resolves the camera (10 m nodes" in n for n in plan.solver.notes)
        assert any(f"optimised plan {j_plan:.6f}" in n for n in plan.solver.notes)  # the judgement is this one
