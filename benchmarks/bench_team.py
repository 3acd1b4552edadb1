"""Team benchmark: planning time and J for 1 to 4 vehicles, certified separation, detection share at t_f.

Run from the repository root::

    .venv/bin/python -m benchmarks.bench_team [--budget 60] [--only SUBSTRING] [--sizes 1,2,3,4] [--runs 1000]

Missions: the thesis's detection scenario 2 area (``gcs/scenarios/team/team-3-detection-2.json``: the
200 m square, 30 s, its obstacle and prior, degree and segments ``"auto"``, no goal) and a wide-area
mission (``gcs/scenarios/team/team-3-wide-1km-beta-10min.json``: 1 km², 10 min, 10 m/s, a 40 m camera).
A team of V takes the first V vehicles of the file's team (a fourth is added beside the third). For
each it prints:

- ``plan s``: the wall time of ``plan_team`` at ``--budget`` seconds (the whole team's budget);
- ``J``: the team's J (every camera misses); ``J split``: the team flying split-area lawnmowers over
  the likeliest box (``planner.patterns.split_lawnmowers``, idealised turns) and the ratio; ``J flown``:
  the best of those layouts compiled as flyable, certified and separated patterns
  (``planner.planning.split_pattern_team``; ``-`` where none can be flown, as on scenario 2's narrow strips);
- ``bound``: Koopman's lower bound on any team plan's J (``planner.evaluation.team_effort_bound``: the
  vehicles' summed effort spread optimally over the cells) and its ratio to ``J split``: where that ratio
  is above 0.9, J <= 0.9 x split lawnmowers is out of reach for every plan;
- ``min sep cert`` / ``min sep dense``: the smallest pair distance by the certificate (a proven lower
  bound) and by 10,000 samples per pair; ``feasible``;
- ``share t_f``: the detection share at t_f of ``--runs`` simulated runs (``planner.compare_team``,
  the team policy) with its Wilson 95 % interval; ``exact``: the share those runs estimate, without
  sampling noise (the simulation's camera, ``p_D = r`` per frame, as the live map models it); and
  ``1 - J``, the planner's detection rate model (``exp(-dt sum r)``), which differs from ``exact`` by the
  model, not by chance (docs/maths.md, "Which J");
- ``J res``, ``split res``, ``flown res`` and ``res ratio``: the team plan's, the idealised split's and
  the flown split's J on a grid that resolves the camera (``planner.program.resolved_miss``, nodes and
  samples' travel an eighth of the range apart), where threading samples through the nodes earns nothing;
  ``reach/split``: the lower bound on every team flight's J there (``planner.evaluation.reach_bound``:
  the cameras' whole exposure spread optimally, less what cells cannot get before the nearest start's
  vehicle can see them) over the idealised split's resolved J.

Timings on a shared machine are distorted by whatever else runs; the budget is a wall-clock limit.
"""

from __future__ import annotations

import argparse
import copy
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from planner.curves import CompositeTrajectory
from planner.evaluation import Polyline, compare_team, reach_bound, team_effort_bound
from planner.formats import TeamPlanFile, parse_mission
from planner.patterns import split_lawnmowers
from planner.planning import plan_team, split_pattern_team
from planner.program import resolution, resolved_miss, resolved_mission

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ("team-3-detection-2", "team-3-wide-1km-beta-10min")
DENSE = 10_000


def team_of(data: dict[str, Any], size: int, budget: float) -> dict[str, Any]:
    d = copy.deepcopy(data)
    vehicles = d["team"]["vehicles"]
    if size > len(vehicles):  # one more beside the last, as far from it as the last two are apart
        a, b = np.asarray(vehicles[-2]["start"]["position_m"]), np.asarray(vehicles[-1]["start"]["position_m"])
        extra = copy.deepcopy(vehicles[-1])
        extra["name"] = "delta"
        step = b - a if np.hypot(*(b - a)) > 0 else np.array([0.0, 30.0])
        extra["start"]["position_m"] = (b + np.array([step[1], -step[0]]) if "wide" in d["name"] else b + step).tolist()
        vehicles.append(extra)
    d["team"]["vehicles"] = vehicles[:size]
    d["name"] = f"{d['name']}-{size}"
    d["planner"]["time_budget_s"] = budget
    return d


def dense_min(plan: TeamPlanFile) -> float:
    trajs = [CompositeTrajectory.from_pieces(v.plan.pieces()) for v in plan.vehicles]
    t = np.linspace(0.0, plan.duration_s, DENSE)
    pos = [tr.position(t) for tr in trajs]
    best = np.inf
    for i in range(len(pos)):
        for j in range(i + 1, len(pos)):
            best = min(best, float(np.linalg.norm(pos[i] - pos[j], axis=1).min()))
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget", type=float, default=60.0)
    ap.add_argument("--only", default="")
    ap.add_argument("--sizes", default="1,2,3,4")
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--json", type=Path, help="also write the rows here")
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    rows = []
    print(f"{'mission':28} {'V':>2} {'plan s':>6} {'J':>7} {'J split':>7} {'ratio':>6} {'J flown':>7} {'bound':>6} "
          f"{'b/split':>7} {'sep cert':>8} {'sep dense':>9} {'feasible':>8} {'share t_f [95 %]':>22} {'exact':>6} {'1 - J':>6} "
          f"{'J res':>7} {'split res':>9} {'flown res':>9} {'res ratio':>9} {'reach/split':>11}")
    for name in MISSIONS:
        if args.only not in name:
            continue
        data = json.loads((ROOT / "gcs" / "scenarios" / "team" / f"{name}.json").read_text())
        single = None
        for size in sizes:
            mission = parse_mission(team_of(data, size, args.budget))
            t0 = time.perf_counter()
            result = plan_team(mission)
            elapsed = time.perf_counter() - t0
            plan = result.plan
            if size == 1:
                single = plan.vehicles[0].plan
            ref = split_lawnmowers(mission)
            flown = split_pattern_team(mission, ref) if size > 1 else None
            bound = team_effort_bound(mission).j_lower
            pairs = plan.certificate.pairs
            cert = min((p.min_separation_lower_bound_m for p in pairs), default=float("nan"))
            dense = dense_min(plan) if size > 1 else float("nan")
            cmp = compare_team(mission, plan, single_plan=single or plan.vehicles[0].plan, runs=args.runs, seed=0)
            s = cmp.summary()["team"]
            j = float(plan.objective or 1.0)
            fine = resolved_mission(mission, resolution(mission, per_range=8))
            j_res = resolved_miss(mission, [CompositeTrajectory.from_pieces(v.plan.pieces()) for v in plan.vehicles],
                                  resolved=fine)
            split_res = resolved_miss(mission, [Polyline(p, m.limits.v_max_m_s) for p, m in zip(ref.paths_m, mission.members(),
                                                                                                  strict=True)], resolved=fine)
            flown_res = (float("nan") if flown is None else
                         resolved_miss(mission, [p.trajectory() for p in flown.plans], resolved=fine))
            reach = reach_bound(fine).j_lower
            row = {"mission": name, "vehicles": size, "plan_s": elapsed, "J": j, "J_split": ref.objective,
                   "ratio": j / ref.objective, "J_flown_split": None if flown is None else flown.objective,
                   "bound": bound, "bound_over_split": bound / ref.objective, "min_sep_certified_m": cert, "min_sep_dense_m": dense,
                   "feasible": plan.feasible, "share": s["detected_share"], "share_ci95": s["detected_share_ci95"],
                   "expected_share": s["expected_share"], "separation_m": plan.certificate.separation_m,
                   "J_resolved": j_res, "J_split_resolved": split_res, "J_flown_split_resolved": flown_res,
                   "reach_bound_resolved": reach}
            rows.append(row)
            ci = s["detected_share_ci95"]
            exact = "-" if s["expected_share"] is None else f"{s['expected_share']:.3f}"
            fl = "-" if flown is None else f"{flown.objective:.4f}"
            print(f"{name[:28]:28} {size:>2} {elapsed:6.1f} {j:7.4f} {ref.objective:7.4f} {j / ref.objective:6.3f} "
                  f"{fl:>7} {bound:6.4f} {bound / ref.objective:7.3f} "
                  f"{cert:8.3f} {dense:9.3f} {str(plan.feasible):>8} "
                  f"{s['detected_share']:7.1%} [{ci[0]:5.1%}, {ci[1]:5.1%}] {exact:>6} {1 - j:6.3f} "
                  f"{j_res:7.4f} {split_res:9.4f} {flown_res:9.4f} {j_res / split_res:9.3f} {reach / split_res:11.3f}",
                  flush=True)
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
