"""Plan-job latencies of the job runner (real planning processes, real SQLite file): prints a table.

Run from the repository root: ``.venv/bin/python -m benchmarks.bench_jobs [--runs 3]``.

- replan: a small replan job submitted while a long survey plan runs, until it succeeded;
- cancel: ``cancel()`` of a computing survey job until its worker is released;
- cancel, frozen worker: the same with the worker SIGSTOPped (it is terminated);
- worker CPU after cancel: CPU seconds the survey worker used in the second after.
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from gcs.api.jobs import JobRunner
from gcs.cli.demo_cmd import scenario_mission
from gcs.db.engine import make_engine, make_session_factory
from gcs.db.models import Base, Job, Mission

HEAVY = {"grid_points": 81, "time_samples": 201, "degree": "auto", "time_budget_s": 60, "max_evaluations": 20000}
SMALL = {"grid_points": 21, "time_samples": 21, "elevation_degree": 20}


def _mission(**planner: Any) -> dict[str, Any]:
    m = scenario_mission()
    m["planner"].update(planner)
    return m


def _cpu_s(pid: int) -> float:
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except FileNotFoundError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _wait(predicate: Any, timeout_s: float = 120.0) -> float:
    t0 = time.monotonic()
    while not predicate():
        if time.monotonic() - t0 > timeout_s:
            raise RuntimeError("timed out")
        time.sleep(0.005)
    return time.monotonic() - t0


class Bench:
    def __init__(self, db: Path) -> None:
        self.engine = make_engine(f"sqlite:///{db}")
        Base.metadata.create_all(self.engine)  # the runner alone: no app startup to build the schema
        self.sessions = make_session_factory(self.engine)
        self.runner = JobRunner(self.sessions, kind="process")
        self.runner.start()

    def job(self, kind: str, mission: dict[str, Any]) -> int:
        with self.sessions.begin() as s:
            row = Mission(name="bench", body=mission)
            s.add(row)
            s.flush()
            job = Job(mission_id=row.id, kind=kind, status="queued", request=mission, message="queued")
            s.add(job)
        self.runner.submit(job.id, mission)
        return job.id

    def status(self, job_id: int) -> str:
        with self.sessions() as s:
            return s.get(Job, job_id).status

    def heavy_running(self) -> tuple[int, int]:
        jid = self.job("plan", _mission(**HEAVY))
        _wait(lambda: self.status(jid) == "running")
        (pid,) = self.runner.worker_pids()["survey"]
        c0 = _cpu_s(pid)
        _wait(lambda: _cpu_s(pid) - c0 > 0.3)
        return jid, pid

    def close(self) -> None:
        self.runner.shutdown()
        self.engine.dispose()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    args = parser.parse_args()
    rows: dict[str, list[float]] = {"replan beside a survey (s)": [], "cancel (s)": [],
                                    "cancel, frozen worker (s)": [], "worker CPU after cancel (s/s)": []}
    with tempfile.TemporaryDirectory() as tmp:
        bench = Bench(Path(tmp) / "bench.db")
        try:
            for _ in range(args.runs):
                survey, pid = bench.heavy_running()
                replan = bench.job("replan", _mission(**SMALL))
                rows["replan beside a survey (s)"].append(_wait(lambda r=replan: bench.status(r) == "succeeded"))
                assert bench.status(survey) == "running"
                t0 = time.monotonic()
                bench.runner.cancel(survey)
                _wait(lambda: bench.runner.health()["running"] == 0)
                rows["cancel (s)"].append(time.monotonic() - t0)
                c0 = _cpu_s(pid)
                time.sleep(1.0)
                rows["worker CPU after cancel (s/s)"].append(_cpu_s(pid) - c0)

                survey, pid = bench.heavy_running()
                os.kill(pid, signal.SIGSTOP)
                t0 = time.monotonic()
                bench.runner.cancel(survey)
                _wait(lambda: bench.runner.health()["running"] == 0)
                rows["cancel, frozen worker (s)"].append(time.monotonic() - t0)
        finally:
            bench.close()
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} cores, {args.runs} runs")
    print(f"{'measure':32} {'median':>8} {'max':>8}")
    for name, values in rows.items():
        print(f"{name:32} {statistics.median(values):8.3f} {max(values):8.3f}")


if __name__ == "__main__":
    main()
