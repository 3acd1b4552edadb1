"""Wide-area benchmark: the planner against the best certified pattern and the likeliest-box lawnmower.

Run from the repository root::

    .venv/bin/python -m benchmarks.bench_wide [--budget 60] [--only SUBSTRING] [--no-plan]

Missions from 0.04 to 5 km² and 30 s to 30 min: the thesis's detection-2
(200 m square, 30 s; as the thesis plans it, degree 4 and one segment, and
with ``degree`` and ``segments`` ``"auto"``), the wide scenarios of ``gcs/scenarios/wide``
(``benchmarks/make_wide_scenarios.py``: 1-4 km², 10-30 min, 10 m/s, a 40 m
camera) and a 5 km² one derived from the 4 km² scenario (2.5 km x 2 km, grid
kept at 20 m). For each it prints:

- ``segments`` and ``plan s``: the plan ``plan_mission`` returns at
  ``--budget`` seconds and its wall time (with ``segments: "auto"`` the
  pattern guard applies: never worse than the best pattern);
- ``J``: that plan's J;
- ``J pattern``: the best certified search pattern (``planner.patterns.best_pattern``,
  the ``{"kind": "auto"}`` plan) and its time;
- ``J box-mower``: issue 18's reference, a lawnmower over the bounding box of
  the cells holding the likeliest 25-85 % of the prior's mass, best over
  those fractions, lane directions and spacings, flown at v_max with
  idealised turns (``planner.patterns.lawnmower.likely_box_lawnmower``);
- the ratios J / J box-mower and J / J pattern;
- ``J bound / mower``: a lower bound on any plan's J over the box-mower's J
  (Koopman's optimal spread of search effort, :func:`koopman_bound`): J
  depends only on each cell's exposure, and a flight of K samples spends about
  ``K dt R`` of exposure in all (``R``: the camera's summed rate over the grid
  nodes at one pose, averaged over sub-cell positions and headings); the best
  any plan can do with that total is ``e_j = max(0, ln(f_j / lambda))``.
  Only a path that puts every sample where the grid's nodes happen to give the
  camera the most rate can go below it, so it is a typical figure, not a proof;
- ``proof/mower``: the same spread with the certified most rate ``R`` of
  any pose (:func:`planner.evaluation.team_effort_bound`), a lower bound on
  every plan's J of the mission's model (lower than ``bound/mower``: the
  lattice's summed rate varies with where a pose sits between its nodes).

Every J is the same evaluator (the planner's report objective: J on every
cell of the mission's grid at the mission's time samples).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from pathlib import Path

import numpy as np

from planner.evaluation import team_effort_bound
from planner.formats import parse_mission
from planner.patterns import best_pattern, likely_box_lawnmower
from planner.planning import plan_mission
from planner.program import Context, build_context

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / "gcs" / "scenarios"


def missions() -> list[dict]:
    """The benchmark's missions as mission dicts, smallest first."""
    thesis = json.loads((SCENARIOS / "detection-2-beta.json").read_text())
    auto = json.loads(json.dumps(thesis))
    auto["name"] = "detection-2-beta-auto"  # the same mission with degree and segments "auto": the guard applies
    auto["planner"].update(degree="auto", segments="auto")
    out = [thesis, auto]
    wide = sorted((SCENARIOS / "wide").glob("*.json"))
    for path in wide:
        out.append(json.loads(path.read_text()))
    base = json.loads((SCENARIOS / "wide" / "wide-4km2-beta-30min.json").read_text())
    five = json.loads(json.dumps(base))
    five["name"] = "wide-5km2-beta-30min"
    five["area"]["x_max_m"] = 2500
    five["planner"]["grid_points"] = 126  # 20 m cells across 2.5 km (the y rows are 16 m)
    out.append(five)

    def size(d: dict) -> tuple[float, float]:
        a = d["area"]
        return ((a["x_max_m"] - a["x_min_m"]) * (a["y_max_m"] - a["y_min_m"]), float(d["duration_s"]))

    return sorted(out, key=size)


def koopman_bound(ctx: Context, *, poses: int = 400, seed: int = 0) -> float:
    """Koopman's lower bound on J: the mission's total exposure spread optimally over the prior's cells.

    The total is ``K dt R`` with ``R`` the camera's summed rate over the grid's
    nodes at a pose in the open (the node nearest the centre at least the
    camera's range from the edges and the obstacles, random sub-cell offsets
    and headings, seeded; no occlusion, which only raises the total); ``e_j = max(0, ln(f_j / lambda))`` with ``lambda`` bisected so the
    ``e_j`` sum to it; the bound is ``sum_j f_j exp(-e_j)``.
    """
    m = ctx.mission
    rng = np.random.default_rng(seed)
    x0, x1, y0, y1 = ctx.area
    reach = ctx.sensor.range_max_m
    nodes = ctx.grid.cells_xy
    # "in the open": the node nearest the centre at least the camera's range from the edges and every obstacle
    ok = (nodes[:, 0] >= x0 + reach) & (nodes[:, 0] <= x1 - reach) & (nodes[:, 1] >= y0 + reach) & (nodes[:, 1] <= y1 - reach)
    for cx, cy, cr in m.circles():
        ok &= np.hypot(nodes[:, 0] - cx, nodes[:, 1] - cy) >= cr + reach
    for poly in m.polygons():
        ok &= np.hypot(*(nodes[:, None, :] - poly[None, :, :]).transpose(2, 0, 1)).min(axis=1) >= reach
    if not ok.any():
        return float("nan")
    open_nodes = nodes[ok]
    centre = open_nodes[np.argmin(np.hypot(*(open_nodes - [(x0 + x1) / 2, (y0 + y1) / 2]).T))]
    xy = centre + rng.uniform(-1.0, 1.0, (poses, 2)) * np.array([ctx.grid.dx_m, ctx.grid.dy_m])
    psi = rng.uniform(0.0, 2 * math.pi, poses)
    near = nodes[np.hypot(*(nodes - centre).T) <= reach + 2 * max(ctx.grid.dx_m, ctx.grid.dy_m)]
    rate = float(ctx.sensor.rate(xy, psi, near).sum(axis=1).mean())  # every node the camera may see, no occlusion
    k = m.planner.time_samples
    total = k * (m.nominal_duration_s / (k - 1)) * rate
    f = ctx.target_prior().ravel()
    f = f[f > 0]
    lo, hi = math.log(f.max()) - 60.0, math.log(f.max())
    for _ in range(100):  # bisect ln(lambda): the effort is decreasing in it
        mid = 0.5 * (lo + hi)
        if np.maximum(np.log(f) - mid, 0.0).sum() > total:
            lo = mid
        else:
            hi = mid
    e = np.maximum(np.log(f) - hi, 0.0)
    return float(f @ np.exp(-e))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--budget", type=float, default=60.0, help="time_budget_s of every plan (s)")
    parser.add_argument("--only", default="", help="only missions whose name contains this")
    parser.add_argument("--no-plan", action="store_true", help="patterns and the lawnmower only (no optimiser)")
    args = parser.parse_args()
    print(f"# bench_wide on {platform.node()} ({os.cpu_count()} cores), load {os.getloadavg()[0]:.1f}, "
          f"budget {args.budget:g} s")
    head = (f"{'mission':28s} {'km2':>5s} {'t_f s':>6s} {'segs':>5s} {'plan s':>7s} {'J':>7s} "
            f"{'J pattern':>9s} {'pat s':>6s} {'J box-mower':>11s} {'J/mower':>8s} {'J/pattern':>9s} {'bound/mower':>11s} {'proof/mower':>11s}  pattern")
    print(head)
    print("-" * len(head))
    for data in missions():
        if args.only not in data["name"]:
            continue
        data["planner"]["time_budget_s"] = args.budget
        mission = parse_mission(data)
        ctx = build_context(mission)
        a = mission.area
        km2 = (a.x_max_m - a.x_min_m) * (a.y_max_m - a.y_min_m) / 1e6
        t0 = time.perf_counter()
        pattern = best_pattern(ctx)
        pattern_s = time.perf_counter() - t0
        mower = likely_box_lawnmower(mission, ctx=ctx)
        bound = koopman_bound(ctx)
        proof = team_effort_bound(mission).j_lower if mission.target is not None and mission.target.kind != "unknown" else float("nan")
        segs, plan_s, j = "-", float("nan"), float("nan")
        if not args.no_plan:
            t0 = time.perf_counter()
            result = plan_mission(mission)
            plan_s = time.perf_counter() - t0
            p = result.plan
            segs = str(len(p.segments) if p.segments else 1)
            j = result.objective if result.success else float("nan")
            if result.plan.solver.status == "pattern":
                segs += "p"  # the guard returned the pattern
        print(f"{mission.name:28s} {km2:5.2f} {mission.nominal_duration_s:6.0f} {segs:>5s} {plan_s:7.1f} "
              f"{j:7.4f} {pattern.objective:9.4f} {pattern_s:6.1f} {mower.objective:11.4f} "
              f"{j / mower.objective:8.3f} {j / pattern.objective:9.3f} {bound / mower.objective:11.3f} {proof / mower.objective:11.3f}  {pattern.layout.label}"
              + ("" if pattern.feasible else " (NOT certified)"), flush=True)
    print("segs ending in p: the planner returned the best pattern (its optimised plan was not better)")


if __name__ == "__main__":
    main()
