"""Timing of warm receding-horizon replans inside closed-loop searches: prints a table.

Run from the repository root: ``.venv/bin/python -m benchmarks.bench_replan [RUNS]``.
Each closed-loop run of ``planner.evaluation.closedloop`` flies the scenario's certified
plan over its own hidden target with p_D = r, p_F = 0.1 r, and replans from
its live map (every 4 s, or on an entropy or peak change) with the default
:class:`planner.replanning.receding.ReplanSettings` (a window of the plan's next 4
segments at degree 6, rejoining its tail, 120 evaluations, 80 ms budget) and, as
``gcs fly --adaptive``, the plan's acceleration bound. Every replan starts from the
committed stretch it re-optimises; its time is measured inside :func:`planner.replanning.receding.replan`
(map check, program, warm start, solve, certificate). The first replan of the
process (caches of basis matrices being filled) is reported apart.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import sys
from pathlib import Path

import numpy as np

from planner.evaluation import CompareSetup, compare_policies
from planner.formats import load_mission
from planner.planning import plan_mission
from planner.replanning import ReplanSettings

SCENARIOS = Path(__file__).resolve().parents[1] / "gcs" / "scenarios"
CASES = (("detection-2-beta", "scenario 2, Beta prior, 41x41"),
         ("detection-3-unknown-tf30-ks41", "scenario 3, uniform prior, moving target"))


def replan_times(name: str, runs: int, settings: ReplanSettings) -> tuple[np.ndarray, float, float, float]:
    """Replan times (s) in order, the accepted share, the share cut by the budget and the first replan's time."""
    mission = load_mission(SCENARIOS / f"{name}.json")
    plan = plan_mission(mission).plan
    # as gcs fly --adaptive: no more acceleration than the first plan's certified bound
    settings = dataclasses.replace(settings, accel_max_m_s2=plan.certificate.accel_max_m_s2)
    setup = CompareSetup(mission=mission, plan_pieces=tuple(plan.pieces()),
                         settings=settings, target_xy_m=None, seed=11)
    out = compare_policies(setup, runs=runs)["closed_loop"]
    times = np.array([t for o in out for t in o.replan_elapsed_s])
    tried = max(1, sum(o.replans_tried for o in out))
    accepted = sum(o.replans_accepted for o in out) / tried
    return times, accepted, sum(o.replans_cut_by_budget for o in out) / tried, float(times[0])


def main() -> None:
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 40
    settings = ReplanSettings()
    print(f"warm replans, {runs} closed-loop runs per scenario; {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores (shared: figures are upper bounds on a loaded machine)")
    header = f"{'case':<44} {'replans':>7} {'median ms':>9} {'p95 ms':>7} {'max ms':>7} {'accepted':>8} {'cut':>6} {'first ms':>8}"
    print(header)
    print("-" * len(header))
    for name, label in CASES:
        times, accepted, cut, first = replan_times(name, runs, settings)
        warm = times[1:] * 1e3
        print(f"{label:<44} {warm.size:>7} {np.median(warm):>9.1f} {np.quantile(warm, 0.95):>7.1f} "
              f"{warm.max():>7.1f} {accepted:>8.1%} {cut:>6.1%} {first * 1e3:>8.1f}")
    print("cut: share of solves stopped by the 80 ms budget (the plan they return is certified all the same)")
    print(f"settings: {settings} (accel_max_m_s2: each scenario's plan bound)")


if __name__ == "__main__":
    main()
