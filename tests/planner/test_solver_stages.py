"""The solver's stall stop, and the detection-first stages (wide optimum, projection clear of obstacles)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from planner.formats import load_mission, parse_mission
from planner.planning import ladder, one_curve, project_clear, wide_optimum
from planner.program import STALL_RTOL, build_context, guesses, solve

SCENARIOS = Path(__file__).resolve().parents[2] / "gcs" / "scenarios"


def load(name: str):
    return load_mission(SCENARIOS / f"{name}.json")


def setup(name: str) -> tuple:
    mission = load(name)
    ctx = build_context(mission)
    n = int(mission.planner.degree)
    layout = one_curve.layout_for(ctx, n)
    return mission, ctx, n, layout, one_curve.program_for(ctx, n, layout)


def test_stall_stop_ends_flat_valleys_early_and_keeps_the_length() -> None:
    # Where SLSQP crawls a flat valley depends on the machine's floating point (on one AMD EPYC,
    # obstacle-1-n12 converged without crawling, 212 and 210 evaluations, while obstacle-2-n12
    # crawled, 559 and 295): the saving is asserted over both scenarios, the rest of each one.
    full_total = early_total = 0
    for name in ("obstacle-1-n12", "obstacle-2-n12-de40"):
        mission, ctx, n, layout, final = setup(name)
        start = guesses.fit_polyline(one_curve.shortest_polyline(ctx, ctx.goal), n, start=ctx.start, end=ctx.goal)
        z0 = layout.pack(start, mission.nominal_duration_s)
        full = solve(final, z0, max_evaluations=4000)
        early = solve(final, z0, max_evaluations=4000, stall_rtol=STALL_RTOL)
        assert early.status == "converged" and full.status == "converged", name
        assert early.max_violation <= 1e-6, name
        assert early.evaluations <= full.evaluations, name
        length = final.objective.value
        full_m = length(layout.control_points(full.z), mission.nominal_duration_s)
        early_m = length(layout.control_points(early.z), mission.nominal_duration_s)
        assert early_m <= full_m * (1 + 1e-3), name  # within 20 cm on 200 m
        full_total += full.evaluations
        early_total += early.evaluations
    assert early_total < 0.75 * full_total


def test_stall_stop_is_off_unless_asked() -> None:
    mission, ctx, n, layout, final = setup("obstacle-1-n4")
    start = guesses.fit_polyline(one_curve.shortest_polyline(ctx, ctx.goal), n, start=ctx.start, end=ctx.goal)
    out = solve(final, layout.pack(start, mission.nominal_duration_s), max_evaluations=4000)
    assert out.message == "Optimization terminated successfully"


@pytest.mark.parametrize("name", ["detection-1-known", "detection-1-free-goal", "detection-2-beta"])
def test_projection_clears_the_obstacles_near_the_wide_optimum(name: str) -> None:
    mission, ctx, n, layout, final = setup(name)
    straight = dict(one_curve.initial_guesses(ctx, n, layout))["straight"]
    z1 = wide_optimum(ctx, n, final, straight)
    clearance_rows = lambda z: final.clearance.rows(layout.control_points(z))[0]  # noqa: E731
    assert clearance_rows(z1).min() < 0.0  # the wide optimum flies through the obstacle
    zp = project_clear(final, z1)
    assert clearance_rows(zp).min() >= -1e-6
    # it stays with the wide optimum (the camera keeps its pull), far nearer to it than the straight start
    near = np.linalg.norm(layout.control_points(zp) - layout.control_points(z1))
    assert near < 0.5 * np.linalg.norm(straight - layout.control_points(z1))


def test_projection_is_the_identity_without_obstacles() -> None:
    data = json.loads((SCENARIOS / "detection-2-beta.json").read_text())
    data["obstacles"] = []
    mission = parse_mission(data)
    ctx = build_context(mission)
    n = int(mission.planner.degree)
    layout = one_curve.layout_for(ctx, n)
    final = one_curve.program_for(ctx, n, layout)
    assert final.clearance is None
    z = layout.pack(dict(one_curve.initial_guesses(ctx, n, layout))["straight"], mission.nominal_duration_s)
    assert project_clear(final, z) is z


def test_a_warm_start_with_a_tiny_gradient_still_moves(monkeypatch: pytest.MonkeyPatch) -> None:
    """The degree-16 solve from the elevated degree-12 optimum (as ``degree: "auto"`` does).

    Its gradient is ~1e-5 per metre: unscaled, SLSQP's first step changes J by
    less than its absolute ftol and it stops after one iteration, so a higher
    degree could never improve on a lower one. The gradient floor fixes that.
    """
    from planner.curves import bernstein
    from planner.program import solver
    data = json.loads((SCENARIOS / "detection-3-unknown-tf30-ks41.json").read_text())
    data["planner"]["degree"] = 12
    low = ladder.plan_mission(parse_mission(data))
    data["planner"]["degree"] = 16
    mission = parse_mission(data)
    ctx = build_context(mission)
    layout = one_curve.layout_for(ctx, 16)
    final = one_curve.program_for(ctx, 16, layout)
    z0 = layout.pack(bernstein.elevate(np.array(low.plan.control_points_m), 16), mission.nominal_duration_s)
    j0 = final.fun(z0)[0]
    moved = solve(final, z0, max_evaluations=4000)
    assert moved.iterations > 10 and final.fun(moved.z)[0] < j0 - 1e-4
    monkeypatch.setattr(solver, "GRADIENT_FLOOR", 0.0)
    stuck = solve(final, z0, max_evaluations=4000)
    assert stuck.iterations <= 2 and final.fun(stuck.z)[0] > j0 - 1e-6  # the failure the floor prevents
