"""Service responsiveness while plan jobs run: request latencies (median / p99 / max).

Starts ``gcs serve`` (a child process, real uvicorn on 127.0.0.1, temporary SQLite
file), creates detection scenario 3 at K_s 81, and plans it ``--jobs`` times back to
back through the API while a client measures other requests every ``--period-ms``:

- ``GET /api/v1/health``          answered on the event loop itself;
- ``GET /api/v1/missions/{id}``   a threadpool endpoint reading the database;
- ``GET /api/v1/jobs/{id}``       the job being polled.

Once with plan jobs in the process pool (the default) and once in a thread pool, for
comparison. Target: every latency under 50 ms while planning.

    .venv/bin/python -m benchmarks.bench_service [--jobs 10] [--executor process|thread|both]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

from gcs.api.server import ServiceProcess

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_MISSION = ROOT.parent / "shared" / "scenarios" / "detection-3-unknown-tf30-ks81.json"
TARGET_MS = 50.0


def measure(executor: str, mission: dict, *, jobs: int, period_s: float) -> tuple[dict[str, list[float]], float]:
    with tempfile.TemporaryDirectory(prefix="bench-service-") as tmp:
        service = ServiceProcess(db_url=f"sqlite:///{Path(tmp) / 'gcs.db'}", token="bench-token",
                                 data_dir=Path(tmp) / "data", log_path=Path(tmp) / "service.log",
                                 plan_executor=executor)
        with service, httpx.Client(base_url=service.url, timeout=30.0,
                                   headers={"Authorization": "Bearer bench-token"}) as client:
            mid = client.post("/api/v1/missions", json=mission).json()["id"]
            warm = client.post(f"/api/v1/missions/{mid}/plan").json()["id"]  # spawns and warms the pool
            while client.get(f"/api/v1/jobs/{warm}").json()["status"] in ("queued", "running"):
                time.sleep(0.1)
            lat: dict[str, list[float]] = {"GET /health": [], "GET /missions/{id}": [], "GET /jobs/{id}": []}
            t0 = time.perf_counter()
            job_ids = [client.post(f"/api/v1/missions/{mid}/plan").json()["id"] for _ in range(jobs)]
            last = job_ids[-1]
            done = False
            while not done:
                for name, path in (("GET /health", "/api/v1/health"), ("GET /missions/{id}", f"/api/v1/missions/{mid}"),
                                   ("GET /jobs/{id}", f"/api/v1/jobs/{last}")):
                    start = time.perf_counter()
                    response = client.get(path)
                    lat[name].append(1e3 * (time.perf_counter() - start))
                    if name == "GET /jobs/{id}" and response.json()["status"] not in ("queued", "running"):
                        done = True
                time.sleep(period_s)
            planning_s = time.perf_counter() - t0
            statuses = {client.get(f"/api/v1/jobs/{j}").json()["status"] for j in job_ids}
            if statuses != {"succeeded"}:
                raise SystemExit(f"plan jobs ended {statuses}; see {service.log_path}")
    return lat, planning_s


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mission", type=Path, default=DEFAULT_MISSION)
    parser.add_argument("--jobs", type=int, default=10, help="plan jobs queued back to back")
    parser.add_argument("--period-ms", type=float, default=20.0, help="pause between request rounds")
    parser.add_argument("--executor", choices=["process", "thread", "both"], default="both")
    args = parser.parse_args()
    mission = json.loads(args.mission.read_text())
    executors = ["process", "thread"] if args.executor == "both" else [args.executor]
    print(f"mission {mission['name']} (grid {mission['planner']['grid_points']}^2), {args.jobs} plan jobs, "
          f"target < {TARGET_MS:.0f} ms")
    print(f"{'executor':8} {'request':20} {'n':>5} {'median ms':>10} {'p99 ms':>8} {'max ms':>8}  ok")
    for executor in executors:
        lat, planning_s = measure(executor, mission, jobs=args.jobs, period_s=args.period_ms / 1e3)
        for name, values in lat.items():
            arr = np.asarray(values)
            mx = float(arr.max())
            print(f"{executor:8} {name:20} {arr.size:5d} {np.median(arr):10.2f} {np.percentile(arr, 99):8.2f} "
                  f"{mx:8.2f}  {'yes' if mx < TARGET_MS else 'NO'}")
        print(f"{executor:8} {'(planning wall time)':20} {'':5} {planning_s:10.2f} s")


if __name__ == "__main__":
    main()
