"""A campaign of 1,000 simulated searches on 1, 2 and 4 local Dask workers: wall time, speed-up, overhead.

Run from the repository root: ``.venv/bin/python -m benchmarks.bench_campaign [--runs 250] [--batch 50]``.

The campaign: scenario detection-2-beta with a camera frame every 0.15 s (201 time
samples), flown by two planners (the optimiser, the best ``auto`` search pattern), two
seeds, ``--runs`` searches per (planner, seed): 4 x 250 = 1,000 searches in batches of
``--batch`` (50: 20 tasks; one Dask task per batch). The two plans are made once, before the clock
starts; what is timed is the simulation stage (:func:`planner.run_campaign` with the plans
given), on this process (no Dask) and on a ``LocalCluster`` of 1, 2 and 4 single-threaded
worker processes on 127.0.0.1 (workers started, and the project imported on them, before
the clock starts; building each mission's context on a worker is counted).

- speed-up: wall time on 1 worker / on n workers;
- per-task overhead: (n x wall - sum of the tasks' own compute times) / tasks, i.e. the
  time a worker slot is not computing a task, per task (scheduling, transfer, idle tails);
- overhead CPU/task: CPU time the workers, the scheduler and the client spent beyond the
  tasks' own CPU time (``time.thread_time`` inside each task) and beyond the cluster's idle
  background (its CPU rate over 2 s idle, times the wall time), per task: unlike wall times,
  this hardly depends on what else runs on the machine;
- same result: the campaign's rows equal, bit for bit, those computed on this process.

On a 2-core machine 4 workers share 2 cores: their speed-up is bounded by 2. Wall times
on a shared machine are distorted by the other load; the per-task compute sum shows it.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from typing import Any

import dask

from gcs.campaigns import dask_client_mapper
from gcs.cli.demo_cmd import scenario_mission
from planner import parse_campaign, plan_all, run_campaign


def _spec(runs: int, batch: int) -> Any:
    mission = scenario_mission("detection-2-beta")
    mission["planner"].update({"time_samples": 201})
    return parse_campaign({
        "name": "bench", "missions": [mission], "seeds": [0, 1], "runs": runs, "batch_runs": batch,
        "planners": [{"label": "optimised", "planner": {}},
                     {"label": "auto pattern", "planner": {"pattern": {"kind": "auto"}}}],
    })


def _cpu_s() -> float:
    """User + system CPU seconds of this process (a Dask worker, or the scheduler's and client's)."""
    t = os.times()
    return t.user + t.system


def _warm() -> bool:
    import planner
    from estimator import run_monte_carlo  # noqa: F401

    planner.run_campaign  # noqa: B018  (loads the evaluation layer, the campaign tasks' module)

    return True


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=250, help="searches per (planner, seed); 4 cells")
    ap.add_argument("--batch", type=int, default=50, help="searches per task")
    ap.add_argument("--workers", default="1,2,4")
    args = ap.parse_args()
    import os

    from distributed import Client, LocalCluster

    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (other work on the machine distorts wall times)")
    spec = _spec(args.runs, args.batch)
    t0 = time.perf_counter()
    plans = plan_all(spec)
    print(f"plans made in {time.perf_counter() - t0:.1f} s (not timed below)")
    t0 = time.perf_counter()
    here = run_campaign(spec, plans=plans)
    serial = time.perf_counter() - t0
    searches = sum(r["runs"] for r in here["rows"])
    reference = json.dumps(here["rows"], sort_keys=True)
    print(f"{searches} searches, {here['tasks']} tasks of {args.batch}; this process, no Dask: {serial:.2f} s "
          f"(task compute {here['timing']['task_compute_s_sum']:.2f} s)")
    print(f"{'workers':>7} {'wall s':>8} {'speed-up':>9} {'overhead/task ms':>17} {'overhead CPU/task ms':>21} "
          f"{'compute s':>10} {'same result':>12}")
    base: float | None = None
    for n in [int(v) for v in args.workers.split(",")]:
        with dask.config.set({"distributed.scheduler.allowed-failures": 1}), LocalCluster(
                n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address="127.0.0.1:0",
                worker_dashboard_address=None, silence_logs=40) as cluster, Client(cluster) as client:
            client.run(_warm)
            idle0, idle_here0, t_idle = sum(client.run(_cpu_s).values()), _cpu_s(), time.perf_counter()
            time.sleep(2.0)  # the cluster's background CPU (heartbeats, monitors) while idle
            idle_rate = (sum(client.run(_cpu_s).values()) - idle0 + _cpu_s() - idle_here0) / (time.perf_counter() - t_idle)
            cpu0, here0 = sum(client.run(_cpu_s).values()), _cpu_s()
            t0 = time.perf_counter()
            out = run_campaign(spec, mapper=dask_client_mapper(client), plans=plans)
            wall = time.perf_counter() - t0
            cpu = sum(client.run(_cpu_s).values()) - cpu0 + _cpu_s() - here0
        compute = out["timing"]["task_compute_s_sum"]
        base = wall if base is None else base
        overhead_ms = 1000 * (n * wall - compute) / out["tasks"]
        overhead_cpu_ms = 1000 * (cpu - idle_rate * wall - out["timing"]["task_cpu_s_sum"]) / out["tasks"]
        same = json.dumps(out["rows"], sort_keys=True) == reference
        print(f"{n:>7} {wall:>8.2f} {base / wall:>8.2f}x {overhead_ms:>17.1f} {overhead_cpu_ms:>21.1f} "
              f"{compute:>10.2f} {'yes' if same else 'NO':>12}")


if __name__ == "__main__":
    main()
