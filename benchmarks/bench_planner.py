"""Planner benchmark: every scenario of the seed, timed, certified, against the seed and a lawnmower.

Run from the repository root::

    .venv/bin/python -m benchmarks.bench_planner [--runs 3] [--auto] [--scenarios DIR] [--only SUBSTRING]

For each mission file it prints the median planning time over ``--runs`` runs
(each run plans from scratch), the speed-up against the seed's MATLAB time
(DESIGN.md "Reference numbers"), J, the certificate, and J of the best
lawnmower pattern flown by the same vehicle for the same duration
(``planner.baseline``). With ``--auto`` each detection scenario is planned a
second time with ``degree: "auto"`` and its J compared with the lawnmower.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

from planner.api import plan_mission
from planner.baseline import lawnmower
from planner.mission import parse_mission

# DESIGN.md "Reference numbers from the seed" (seconds, MATLAB fmincon SQP, Xeon W-2123)
SEED_TIME_S = {
    "obstacle-1-n4": 0.365,
    "obstacle-1-n8": 0.796,
    "obstacle-1-n12": 1.50,
    "detection-1-known": 0.455,
    "detection-1-known-no-elevation": 0.7324,  # thesis table 5.4, no DE
    "detection-1-known-no-limits": 4.08,
    "detection-2-beta": 9.93 + 6.59,
    "detection-3-unknown-tf30-ks21": 10.25,
    "detection-3-unknown-tf30-ks81": 92.05,
    "detection-1-free-goal": 0.57 + 29.9,
    "detection-1-free-duration": 0.32 + 6.44,
}


def default_scenarios() -> Path:
    here = Path(__file__).resolve().parent.parent
    for candidate in (here / "gcs" / "scenarios", here.parent / "shared" / "scenarios"):
        if candidate.is_dir():
            return candidate
    raise SystemExit("no scenarios folder found; pass --scenarios DIR")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--auto", action="store_true", help="also plan detection scenarios with degree auto")
    parser.add_argument("--scenarios", type=Path, default=None)
    parser.add_argument("--only", default="", help="only scenarios whose name contains this")
    args = parser.parse_args()
    folder = args.scenarios or default_scenarios()
    print(f"# planner benchmark on {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"median of {args.runs} runs; scenarios from {folder}")
    header = (f"{'scenario':34s} {'seed s':>7s} {'ours s':>8s} {'x faster':>8s} {'J':>8s} {'feas':>5s} "
              f"{'vmax':>6s} {'w deg/s':>7s} {'clear m':>7s} {'t_f':>6s} {'lawn J':>7s} {'J/lawn':>6s}")
    print(header)
    print("-" * len(header))
    auto_rows = []
    for path in sorted(folder.glob("*.json")):
        data = json.loads(path.read_text())
        name = data["name"]
        if args.only not in name:
            continue
        mission = parse_mission(data)
        times = []
        result = None
        for _ in range(args.runs):
            t0 = time.perf_counter()
            result = plan_mission(mission)
            times.append(time.perf_counter() - t0)
        med = statistics.median(times)
        plan = result.plan
        c = plan.certificate
        seed = SEED_TIME_S.get(name)
        speedup = f"{seed / med:8.1f}" if seed else f"{'-':>8s}"
        lawn = ""
        ratio = ""
        if plan.objective_kind == "detection":
            lm = lawnmower(mission, duration_s=plan.duration_s)
            lawn = f"{lm.objective:7.4f}"
            ratio = f"{plan.objective / lm.objective:6.3f}"
            if args.auto:
                auto_rows.append((name, data, lm.objective))
        turn = f"{c.turn_rate_max_deg_s:7.1f}" if c.turn_rate_max_deg_s is not None else f"{'-':>7s}"
        clear = f"{c.clearance_min_m:7.2f}" if c.clearance_min_m is not None else f"{'-':>7s}"
        print(f"{name:34s} {f'{seed:.4g}' if seed else '-':>7} {med:8.3f} {speedup} {plan.objective:8.4f} "
              f"{str(plan.feasible):>5s} {c.speed_max_m_s:6.2f} {turn} {clear} {plan.duration_s:6.2f} {lawn:>7s} {ratio:>6s}")
    if auto_rows:
        print()
        print("degree auto (same missions with planner.degree = 'auto'):")
        print(f"{'scenario':34s} {'ours s':>8s} {'degree':>6s} {'J':>8s} {'feas':>5s} {'lawn J':>7s} {'J/lawn':>6s}")
        for name, data, _ in auto_rows:
            data = json.loads(json.dumps(data))
            data["planner"]["degree"] = "auto"
            mission = parse_mission(data)
            t0 = time.perf_counter()
            result = plan_mission(mission)
            dt = time.perf_counter() - t0
            lm = lawnmower(mission, duration_s=result.plan.duration_s)
            print(f"{name:34s} {dt:8.2f} {result.plan.degree:6d} {result.objective:8.4f} {str(result.success):>5s} "
                  f"{lm.objective:7.4f} {result.objective / lm.objective:6.3f}")


if __name__ == "__main__":
    main()
