"""Plans that scale with the flight: the wide-area scenarios planned with their own budget.

For each mission in gcs/scenarios/wide/ (or the files given) it plans with ``plan_mission``
and prints the segments, the solver evaluations, the planning time, J, and J of the
reference survey of issue 18: a lawnmower over the bounding box of the cells holding the
likeliest 25-85 % of the prior's mass (best over those fractions in steps of 10 %, both lane
directions and lane spacings of 1, 1.25 and 1.5 camera half-widths), flown at v_max with idealised turns, on the mission's own grid and
time samples. ``ratio`` is J / that lawnmower's J.

    .venv/bin/python -m benchmarks.bench_scale [--budget 60] [mission.json ...]

Times are wall-clock on whatever else the machine is running.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from planner import build_context, load_mission, plan_mission
from planner.planning import long_starts
from planner.program import objective_for

WIDE = Path(__file__).resolve().parents[1] / "gcs" / "scenarios" / "wide"


def box_lawnmower_j(mission) -> tuple[float, str]:
    """J of the best lawnmower over the likeliest box, and how it was built."""
    ctx = build_context(mission)
    best = long_starts.best_sweeps(ctx, objective_for(ctx, 1, stage="report"), speed_m_s=mission.limits.v_max_m_s,
                       kinds=("box",))[0]
    return best.objective, f"{best.fraction:.0%} {best.along} {best.spacing_m:.0f} m"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("missions", nargs="*", type=Path)
    parser.add_argument("--budget", type=float, default=None, help="time_budget_s (default: the mission's)")
    args = parser.parse_args()
    paths = args.missions or sorted(WIDE.glob("*.json"))
    head = f"{'scenario':24} {'km2':>5} {'min':>4} {'segs':>5} {'evals':>6} {'time s':>7} {'J':>7} {'lawn J':>7} {'ratio':>6}  certified"
    print(head)
    for path in paths:
        mission = load_mission(path)
        if args.budget is not None:
            mission = mission.model_copy(update={"planner": mission.planner.model_copy(update={"time_budget_s": args.budget})})
        lawn, how = box_lawnmower_j(mission)
        t0 = time.perf_counter()
        result = plan_mission(mission)
        elapsed = time.perf_counter() - t0
        plan = result.plan
        a = mission.area
        km2 = (a.x_max_m - a.x_min_m) * (a.y_max_m - a.y_min_m) / 1e6
        segs = len(plan.segments) if plan.segments else 1
        print(f"{mission.name:24} {km2:5.2f} {mission.nominal_duration_s / 60:4.0f} {segs:5d} "
              f"{plan.solver.evaluations:6d} {elapsed:7.1f} {plan.objective:7.4f} {lawn:7.4f} "
              f"{plan.objective / lawn:6.3f}  {result.success} ({how}; {plan.solver.initial_guess})", flush=True)


if __name__ == "__main__":
    main()
