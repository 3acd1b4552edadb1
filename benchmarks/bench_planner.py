"""Planner benchmark: every scenario of the thesis, timed, certified, against the thesis and a lawnmower.

Run from the repository root::

    .venv/bin/python -m benchmarks.bench_planner [--runs 3] [--auto] [--cold] [--segments-auto]
        [--join-times] [--budget S] [--scenarios DIR] [--only SUBSTRING]

For each mission file it prints the median planning time over ``--runs`` runs
(each run plans from scratch), the speed-up against the thesis's MATLAB time
(docs/architecture.md#reference-numbers-from-the-thesis), J, the certificate, and J of the best
lawnmower pattern flown by the same vehicle for the same duration
(``planner.patterns.lawnmower``). With ``--auto`` each detection scenario is planned a
second time with ``degree: "auto"`` and its J compared with the lawnmower.

``--cold`` times every scenario as a fresh ``gcs plan`` process (start-up and
imports count) and prints the wall time, the planning time inside that cold
process, and both speed-ups against the thesis. ``--segments-auto`` plans the
detection scenarios with ``segments: "auto"``, ``degree: "auto"`` and a 5 s
budget, and states J/lawnmower against the targets (at most 0.9 on the
uniform prior, at most 0.8 on every informative one), beside the lower bound
on J of any path of the same length (``planner.evaluation.bounds``, docs/maths.md#a-lower-bound-on-j)
over the lawnmower's J: a target below that column is out of reach.
``--join-times`` plans the same rows twice, with the segment durations held
equal and with the join times free (``planner.planning.composite_times``), and prints
J before and after; with ``--same-start`` it solves the composite program
from each of its first three starts instead (no single-curve stage), with
equal durations and with free join times, ``--budget`` seconds each.
``--budget`` changes the 5 s budget of these tables.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from planner.evaluation import detection_bound
from planner.formats import parse_mission
from planner.patterns import lawnmower
from planner.planning import composite_plan, plan_mission

# docs/architecture.md#reference-numbers-from-the-thesis (seconds, MATLAB fmincon SQP, Xeon W-2123)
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
    parser.add_argument("--cold", action="store_true", help="time each scenario as a cold `gcs plan` process")
    parser.add_argument("--segments-auto", action="store_true", help="J/lawnmower with segments auto, 5 s budget")
    parser.add_argument("--join-times", action="store_true", help="J with equal segment durations and free join times")
    parser.add_argument("--budget", type=float, default=5.0, help="time budget (s) of --segments-auto and --join-times")
    parser.add_argument("--same-start", action="store_true", help="--join-times from the same composite starts")
    args = parser.parse_args()
    folder = args.scenarios or default_scenarios()
    if args.cold:
        cold_table(folder, args.only, args.runs)
        return
    if args.segments_auto:
        segments_table(folder, args.only, args.budget)
        return
    if args.join_times:
        (same_start_table if args.same_start else join_times_table)(folder, args.only, args.budget)
        return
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


def cold_table(folder: Path, only: str, runs: int) -> None:
    """Each seed row as ``gcs plan`` in a new process: wall time (imports included) and in-process plan time."""
    gcs = Path(sys.executable).with_name("gcs")
    if not gcs.exists():
        raise SystemExit(f"no gcs entry point beside {sys.executable}; pip install -e . first")
    probe = [sys.executable, "-c", "import numpy, scipy.optimize, pydantic"]
    floor = statistics.median(_wall(probe) for _ in range(runs))
    print(f"# cold `gcs plan` processes, median of {runs}; interpreter + numpy + scipy.optimize + pydantic "
          f"alone: {floor:.3f} s")
    header = f"{'scenario':34s} {'seed s':>7s} {'wall s':>7s} {'x wall':>7s} {'plan s':>7s} {'x plan':>7s} {'feas':>5s}"
    print(header)
    print("-" * len(header))
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "plan.json"
        for path in sorted(folder.glob("*.json")):
            name = json.loads(path.read_text())["name"]
            if name not in SEED_TIME_S or only not in name:
                continue
            walls, plans = [], []
            for _ in range(runs):
                walls.append(_wall([str(gcs), "plan", str(path), "-o", str(out), "--quiet"], ok=(0, 1)))
                plan = json.loads(out.read_text())
                plans.append(plan["solver"]["time_s"])
            seed = SEED_TIME_S[name]
            wall, inner = statistics.median(walls), statistics.median(plans)
            print(f"{name:34s} {seed:7.4g} {wall:7.3f} {seed / wall:7.1f} {inner:7.3f} {seed / inner:7.1f} "
                  f"{str(plan['feasible']):>5s}")


def _wall(cmd: list[str], ok: tuple[int, ...] = (0,)) -> float:
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode not in ok:
        raise SystemExit(f"{' '.join(cmd)} failed ({done.returncode}): {done.stderr[-500:]}")
    return wall


SEGMENT_ROWS = {  # scenario -> J/lawnmower target with segments "auto" and a 5 s budget
    "detection-3-unknown-tf30-ks41": 0.9, "detection-3-unknown-tf40-ks41": 0.9,
    "detection-1-known": 0.8, "detection-1-free-goal": 0.8, "detection-2-beta": 0.8,
    "detection-2-beta-area": 0.8, "detection-4-grid-two-blobs": 0.8,
}


def _segments_mission(folder: Path, name: str, budget_s: float):
    data = json.loads((folder / f"{name}.json").read_text())
    data["planner"].update(segments="auto", degree="auto", time_budget_s=budget_s)
    return parse_mission(data)


def segments_table(folder: Path, only: str, budget_s: float = 5.0) -> None:
    print(f"# segments 'auto', degree 'auto', time_budget_s {budget_s:g}; one run each")
    header = (f"{'scenario':34s} {'ours s':>7s} {'plan':>14s} {'J':>8s} {'lawn J':>7s} {'J/lawn':>6s} "
              f"{'target':>6s} {'met':>4s} {'feas':>5s} {'J bound':>7s} {'bnd/lawn':>8s}")
    print(header)
    print("-" * len(header))
    for name, target in SEGMENT_ROWS.items():
        path = folder / f"{name}.json"
        if only not in name or not path.exists():
            continue
        mission = _segments_mission(folder, name, budget_s)
        t0 = time.perf_counter()
        result = plan_mission(mission)
        dt = time.perf_counter() - t0
        plan = result.plan
        shape = f"{len(plan.segments)} x deg {plan.max_degree}" if plan.segments else f"1 x deg {plan.degree}"
        lm = lawnmower(mission, duration_s=plan.duration_s)
        ratio = result.objective / lm.objective
        low = detection_bound(mission, duration_s=plan.duration_s).j_lower
        print(f"{name:34s} {dt:7.2f} {shape:>14s} {result.objective:8.4f} {lm.objective:7.4f} {ratio:6.3f} "
              f"{target:6.2f} {'yes' if ratio <= target else 'NO':>4s} {str(result.success):>5s} "
              f"{low:7.4f} {low / lm.objective:8.3f}")


def join_times_table(folder: Path, only: str, budget_s: float) -> None:
    """J with the segment durations equal (before) and with the join times free (after), same budget."""
    print(f"# segments 'auto', degree 'auto', time_budget_s {budget_s:g}; one run each")
    header = (f"{'scenario':34s} {'plan':>14s} {'J equal':>8s} {'J free':>8s} {'change':>8s} "
              f"{'lawn J':>7s} {'equal/l':>7s} {'free/l':>7s} {'durations s (free)':>s}")
    print(header)
    print("-" * len(header))
    for name in SEGMENT_ROWS:
        if only not in name or not (folder / f"{name}.json").exists():
            continue
        mission = _segments_mission(folder, name, budget_s)
        try:
            composite_plan.FREE_JOIN_TIMES = False
            before = plan_mission(mission)
        finally:
            composite_plan.FREE_JOIN_TIMES = True
        after = plan_mission(mission)
        plan = after.plan
        shape = f"{len(plan.segments)} x deg {plan.max_degree}" if plan.segments else f"1 x deg {plan.degree}"
        durations = " ".join(f"{s.duration_s:.1f}" for s in plan.segments or [])
        lm = lawnmower(mission, duration_s=plan.duration_s).objective
        print(f"{name:34s} {shape:>14s} {before.objective:8.4f} {after.objective:8.4f} "
              f"{after.objective - before.objective:+8.4f} {lm:7.4f} {before.objective / lm:7.3f} "
              f"{after.objective / lm:7.3f} {durations}")


def same_start_table(folder: Path, only: str, budget_s: float) -> None:
    """The composite program from the same starts, equal durations against free join times, ``budget_s`` each."""
    from planner.program import build_context, solve

    print(f"# composite starts (segments 'auto', degree 6), {budget_s:g} s each; J (feasible)")
    print(f"{'scenario':34s} {'start':>22s} {'J equal':>14s} {'J free':>14s}")
    for name in SEGMENT_ROWS:
        if only not in name or not (folder / f"{name}.json").exists():
            continue
        mission = _segments_mission(folder, name, budget_s)
        ctx = build_context(mission)
        layout = composite_plan.make_layout(ctx, composite_plan.auto_composite_count(ctx), composite_plan.segment_degree(ctx))
        program = composite_plan.composite_program(ctx, layout)
        for label, z0 in composite_plan.starts(ctx, layout, single=None, warm=None)[:3]:
            out = solve(program, z0, max_evaluations=100_000, deadline=time.perf_counter() + budget_s)
            equal = composite_plan.candidate(ctx, program, label, out)
            free = composite_plan.free_join_candidate(ctx, program, z0, label=label, should_stop=None,
                                                      deadline=time.perf_counter() + budget_s)
            print(f"{name:34s} {label:>22s} {equal.objective:8.4f} ({'y' if equal.feasible else 'n'}) "
                  f"{free.objective:8.4f} ({'y' if free.feasible else 'n'})")


if __name__ == "__main__":
    main()
