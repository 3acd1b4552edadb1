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
- ``J pattern``: the best certified search pattern (``planner.planning.guard_pattern``,
  the ``{"kind": "auto"}`` plan, chosen where the grid resolves the camera) and its time;
- ``J box-mower``: issue 18's reference, a lawnmower over the bounding box of
  the cells holding the likeliest 25-85 % of the prior's mass, best over
  those fractions, lane directions and spacings, flown at v_max with
  idealised turns (``planner.patterns.lawnmower.likely_box_lawnmower``);
- the ratios J / J box-mower and J / J pattern;
- ``proof/mower``: Koopman's lower bound on every plan's J of the mission's
  model (:func:`planner.evaluation.team_effort_bound`: the certified most rate
  ``R`` any pose gives the grid's nodes, spread optimally over the cells) over
  the box-mower's J;
- ``res`` columns: the same J of the plan, the pattern and the box-mower on a
  grid and time step that resolve the camera (``planner.program.resolved_miss``,
  nodes and samples' travel at most an eighth of the camera's range apart: twice
  as fine as the grid guarded plans are optimised on), where threading samples
  through the nodes earns nothing; their ratios;
- ``reach/mower``: the lower bound on every flight's J with the reach from the
  start (``planner.evaluation.reach_bound``, weak duality) on that grid, over
  the box-mower's J there: no flight of the mission, flyable or not, gets under it.

``--plan-resolved`` plans each mission on its resolved grid instead (the
plan's J column is then that grid's; the ``res`` column is as always).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

from planner.curves import CompositeTrajectory
from planner.evaluation import Polyline, reach_bound, team_effort_bound
from planner.formats import parse_mission
from planner.patterns import likely_box_lawnmower
from planner.planning import guard_pattern, plan_mission
from planner.program import build_context, resolution, resolved_miss, resolved_mission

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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--budget", type=float, default=60.0, help="time_budget_s of every plan (s)")
    parser.add_argument("--only", default="", help="only missions whose name contains this")
    parser.add_argument("--no-plan", action="store_true", help="patterns and the lawnmower only (no optimiser)")
    parser.add_argument("--plan-resolved", action="store_true", help="plan on the grid that resolves the camera")
    parser.add_argument("--no-reach", action="store_true", help="skip the reach bound (a minute per camera and grid)")
    args = parser.parse_args()
    print(f"# bench_wide on {platform.node()} ({os.cpu_count()} cores), load {os.getloadavg()[0]:.1f}, "
          f"budget {args.budget:g} s")
    head = (f"{'mission':28s} {'km2':>5s} {'t_f s':>6s} {'segs':>5s} {'plan s':>7s} {'J':>7s} "
            f"{'J pattern':>9s} {'pat s':>6s} {'J box-mower':>11s} {'J/mower':>8s} {'J/pattern':>9s} {'proof/mower':>11s} "
            f"{'J res':>7s} {'pat res':>7s} {'mower res':>9s} {'res/mower':>9s} {'res/pat':>7s} {'reach/mower':>11s}  pattern")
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
        pattern = guard_pattern(mission, ctx)
        pattern_s = time.perf_counter() - t0
        mower = likely_box_lawnmower(mission, ctx=ctx)
        proof = team_effort_bound(mission).j_lower if mission.target is not None and mission.target.kind != "unknown" else float("nan")
        # judged where the grid resolves the camera twice as finely as the grid guarded plans are optimised on
        fine = resolved_mission(mission, resolution(mission, per_range=8))
        mower_flight = Polyline(mower.path_m, mission.limits.v_max_m_s)
        mower_res = resolved_miss(mission, [mower_flight], resolved=fine)
        pattern_res = resolved_miss(mission, [CompositeTrajectory.from_pieces(list(pattern.pieces))], resolved=fine)
        reach = float("nan") if args.no_reach else reach_bound(fine).j_lower / mower_res
        segs, plan_s, j, j_res = "-", float("nan"), float("nan"), float("nan")
        if not args.no_plan:
            t0 = time.perf_counter()
            result = plan_mission(resolved_mission(mission) if args.plan_resolved else mission)
            plan_s = time.perf_counter() - t0
            p = result.plan
            segs = str(len(p.segments) if p.segments else 1)
            j = result.objective if result.success else float("nan")
            if result.success:
                j_res = resolved_miss(mission, [p.trajectory()], resolved=fine)
            if result.plan.solver.status == "pattern":
                segs += "p"  # the guard returned the pattern
        print(f"{mission.name:28s} {km2:5.2f} {mission.nominal_duration_s:6.0f} {segs:>5s} {plan_s:7.1f} "
              f"{j:7.4f} {pattern.objective:9.4f} {pattern_s:6.1f} {mower.objective:11.4f} "
              f"{j / mower.objective:8.3f} {j / pattern.objective:9.3f} {proof / mower.objective:11.3f} "
              f"{j_res:7.4f} {pattern_res:7.4f} {mower_res:9.4f} {j_res / mower_res:9.3f} {j_res / pattern_res:7.3f} "
              f"{reach:11.3f}  {pattern.layout.label}"
              + ("" if pattern.feasible else " (NOT certified)"), flush=True)
    print("segs ending in p: the planner returned the best pattern (its optimised plan was not better)")


if __name__ == "__main__":
    main()
