"""The service under load while it flies: 5xx, GET latency, setpoint timing, mode changes.

Run from the repository root::

    .venv/bin/python -m benchmarks.bench_load [--autopilot fake sitl-px4] [--duration 60]
                                              [--sitl-dir ../shared/sitl] [--json out.json]

For each autopilot it starts ``gcs serve`` (a child process: real uvicorn on
127.0.0.1, a temporary SQLite file), a vehicle (the fake PX4 as a child process,
or PX4 v1.15 SIH from ``--sitl-dir``), plans detection scenario 2 stretched to
``--duration`` seconds within the vehicle's limits (7 m/s), and flies it. While the
plan streams it keeps 50 websocket clients on ``/api/v1/stream`` and submits 20
plan jobs (detection scenario 3 at K_s 41), and every ``--burst-period`` seconds it
sends a burst of 200 concurrent GETs (missions, flights, vehicles, jobs, health),
with aiohttp by default: ``--client httpx`` shows what the httpx pool itself costs
the shared cores (about 2.5 s of CPU per burst here; benchmarks/bench_reads.py).

Goals: zero 5xx; p99 GET latency under 1 s; zero setpoint-stream
overruns and p99 setpoint jitter under 5 ms (from the flight's .tlog, where each
SET_POSITION_TARGET_LOCAL_NED is stamped as it is sent); no mode change, and the
flight completes.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import re
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import websockets

from benchmarks.bench_sitl import lag_and_jitter, tlog_series
from gcs.api.server import ServiceProcess

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SITL = ROOT.parent / "shared" / "sitl"
FLIGHT_SCENARIO = ROOT / "gcs" / "scenarios" / "detection-2-beta.json"
JOB_SCENARIO = ROOT / "gcs" / "scenarios" / "detection-3-unknown-tf30-ks41.json"
TOKEN = "bench-load-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
API = "/api/v1"
SETPOINT_RATE_HZ = 20.0
GOALS = {"p99_ms": 1000.0, "jitter_p99_ms": 5.0}


def flight_mission(duration_s: float) -> dict[str, Any]:
    data = json.loads(FLIGHT_SCENARIO.read_text())
    data["name"] = f"detection-2-load-{duration_s:g}s"
    # Inside PX4's default limits (MPC_XY_VEL_MAX 12, SIH holds about 9.8 m/s) and turn rate.
    data["vehicle"] = {"v_min_m_s": 0.0, "v_max_m_s": 7.0, "turn_rate_max_deg_s": 40.0}
    data["duration_s"] = duration_s
    data["safety_distance_m"] = data.get("safety_distance_m", 1.0) + 1.0
    return data


class FakeVehicle:
    """The fake PX4 as a child process (``python -m sitl_fixtures``), in real time."""

    def __init__(self) -> None:
        self.proc: subprocess.Popen[str] | None = None
        self.url = ""

    def __enter__(self) -> FakeVehicle:
        args = [sys.executable, "-m", "sitl_fixtures", "--flavor", "px4", "--listen", "udpin:127.0.0.1:0",
                "--time-scale", "1", "--seed", "0", "--ready-after", "2"]
        self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        line = self.proc.stdout.readline() if self.proc.stdout else ""
        match = re.search(r"127\.0\.0\.1:(\d+)", line)
        if match is None:
            self.proc.kill()
            raise SystemExit(f"the fake autopilot did not start: {line!r}")
        self.url = f"udpout:127.0.0.1:{match.group(1)}"
        return self

    def __exit__(self, *exc: object) -> None:
        if self.proc is not None:
            self.proc.terminate()
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(timeout=10)
            if self.proc.poll() is None:
                self.proc.kill()


class SitlVehicle:
    """PX4 v1.15 SIH from ``sitl_dir``; the service listens on the port PX4 sends to."""

    def __init__(self, sitl_dir: Path, workdir: Path) -> None:
        self.sitl_dir, self.workdir = sitl_dir, workdir
        self.sitl: Any = None
        self.url = ""

    def __enter__(self) -> SitlVehicle:
        from sitl_fixtures import real_sitl

        self.sitl = real_sitl.start("px4", self.sitl_dir, self.workdir)
        self.url = self.sitl.gcs_url  # the launcher let go of the port after the first heartbeat
        return self

    def __exit__(self, *exc: object) -> None:
        if self.sitl is not None:
            self.sitl.stop()


class Load:
    """The three loads, on an asyncio loop in a thread of their own: bursts, plan jobs, websockets."""

    def __init__(self, base_url: str, *, mission_id: int, flight_id: int, vehicle_id: int,
                 job_mission: dict[str, Any], burst_size: int, burst_period_s: float,
                 jobs: int, ws_clients: int, client_kind: str = "aiohttp") -> None:
        self.base_url = base_url
        self.client_kind = client_kind
        self.paths = [f"{API}/missions/{mission_id}", f"{API}/flights/{flight_id}", f"{API}/vehicles/{vehicle_id}",
                      f"{API}/flights", f"{API}/health", f"{API}/missions"]
        self.job_mission = job_mission
        self.burst_size, self.burst_period_s = burst_size, burst_period_s
        self.jobs, self.ws_clients = jobs, ws_clients
        self.status: Counter[str] = Counter()
        self.latencies_ms: list[float] = []
        self.job_ids: list[int] = []
        self.ws_messages = 0
        self.ws_errors: Counter[str] = Counter()
        self.bursts = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._main()), name="load", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=120)

    def _record(self, code: int | str) -> None:
        self.status[str(code)] += 1

    async def _get(self, client: Any, path: str) -> None:
        start = time.perf_counter()
        if self.client_kind == "aiohttp":
            import aiohttp

            try:
                async with client.get(path) as response:
                    await response.read()
                    self._record(response.status)
            except (aiohttp.ClientError, TimeoutError) as exc:
                self._record(type(exc).__name__)
        else:
            try:
                response = await client.get(path)
                self._record(response.status_code)
            except httpx.HTTPError as exc:
                self._record(type(exc).__name__)
        self.latencies_ms.append(1e3 * (time.perf_counter() - start))

    async def _websocket(self, index: int) -> None:
        url = self.base_url.replace("http://", "ws://") + f"{API}/stream"
        try:
            async with websockets.connect(url, open_timeout=30) as ws:
                while not self._stop.is_set():
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(ws.recv(), timeout=1.0)
                        self.ws_messages += 1
        except Exception as exc:  # noqa: BLE001 - every failure is counted and shown
            self.ws_errors[type(exc).__name__] += 1

    async def _submit_jobs(self, client: httpx.AsyncClient) -> None:
        response = await client.post(f"{API}/missions", json=self.job_mission)
        self._record(response.status_code)
        if response.status_code != 201:
            return
        mid = response.json()["id"]
        for _ in range(self.jobs):
            response = await client.post(f"{API}/missions/{mid}/plan")
            self._record(response.status_code)
            if response.status_code < 300:
                self.job_ids.append(response.json()["id"])

    async def _main(self) -> None:
        limits = httpx.Limits(max_connections=20, max_keepalive_connections=20)
        async with httpx.AsyncClient(base_url=self.base_url, timeout=60.0, limits=limits,
                                     headers=AUTH) as jobs_client, \
                contextlib.AsyncExitStack() as stack:
            if self.client_kind == "aiohttp":
                import aiohttp

                client: Any = await stack.enter_async_context(aiohttp.ClientSession(
                    self.base_url, connector=aiohttp.TCPConnector(limit=self.burst_size),
                    timeout=aiohttp.ClientTimeout(total=60.0)))
            else:
                client = await stack.enter_async_context(httpx.AsyncClient(
                    base_url=self.base_url, timeout=60.0,
                    limits=httpx.Limits(max_connections=self.burst_size, max_keepalive_connections=self.burst_size)))
            sockets = [asyncio.create_task(self._websocket(i)) for i in range(self.ws_clients)]
            await self._submit_jobs(jobs_client)
            while not self._stop.is_set():
                started = time.monotonic()
                paths = [self.paths[i % len(self.paths)] for i in range(self.burst_size)]
                await asyncio.gather(*(self._get(client, p) for p in paths))
                self.bursts += 1
                pause = self.burst_period_s - (time.monotonic() - started)
                while pause > 0 and not self._stop.is_set():
                    await asyncio.sleep(min(pause, 0.2))
                    pause -= 0.2
            await asyncio.gather(*sockets)


MONITOR_FAILURES: Counter[str] = Counter()  # the benchmark's own polls that got no JSON answer


def wait_for(predicate: Any, timeout_s: float, what: str) -> Any:
    """Poll ``predicate()`` until it is truthy; a poll answered with an error counts and is retried."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            value = predicate()
        except (httpx.HTTPError, ValueError) as exc:
            MONITOR_FAILURES[type(exc).__name__] += 1
            value = None
        if value:
            return value
        time.sleep(0.25)
    raise SystemExit(f"timed out after {timeout_s:.0f} s waiting for {what}")


def get_json(client: httpx.Client, path: str) -> Any:
    response = client.get(path)
    if response.status_code != 200:
        MONITOR_FAILURES[str(response.status_code)] += 1
        raise ValueError(f"GET {path}: {response.status_code}")
    return response.json()


def run_one(autopilot: str, args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    service = ServiceProcess(db_url=f"sqlite:///{tmp / 'gcs.db'}", token=TOKEN, data_dir=tmp / "data",
                             log_path=tmp / "service.log")
    vehicle: Any = FakeVehicle() if autopilot == "fake" else SitlVehicle(args.sitl_dir, tmp / "sitl")
    job_mission = json.loads(JOB_SCENARIO.read_text())
    with service, vehicle, httpx.Client(base_url=service.url, timeout=60.0, headers=AUTH) as client:
        response = client.post(f"{API}/missions", json=flight_mission(args.duration))
        response.raise_for_status()
        mid = response.json()["id"]
        job = client.post(f"{API}/missions/{mid}/plan").json()
        job = wait_for(lambda: (j := get_json(client, f"{API}/jobs/{job['id']}"))["status"]
                       not in ("queued", "running") and j, 300, "the flight's plan")
        if job["status"] != "succeeded":
            raise SystemExit(f"planning the flight failed: {job['message']}")
        response = client.post(f"{API}/vehicles", json={"url": vehicle.url, "name": autopilot})
        if response.status_code != 201:
            raise SystemExit(f"registering {vehicle.url}: {response.status_code} {response.text}")
        vid = response.json()["id"]
        wait_for(lambda: get_json(client, f"{API}/vehicles/{vid}")["connected"], 60, "the vehicle's heartbeat")
        response = client.post(f"{API}/flights", json={"mission_id": mid, "vehicle_id": vid})
        if response.status_code != 201:
            raise SystemExit(f"starting the flight: {response.status_code} {response.text}")
        fid = response.json()["id"]
        print(f"[{autopilot}] flight {fid} started; waiting for the plan to stream ...", flush=True)
        boot_s = 600.0 if autopilot != "fake" else 120.0
        wait_for(lambda: (f := get_json(client, f"{API}/flights/{fid}"))["progress"] > 0
                 or f["status"] not in ("starting", "running"), boot_s, "the plan to start streaming")
        load = Load(service.url, mission_id=mid, flight_id=fid, vehicle_id=vid, job_mission=job_mission,
                    burst_size=args.burst, burst_period_s=args.burst_period, jobs=args.jobs,
                    ws_clients=args.websockets, client_kind=args.client)
        print(f"[{autopilot}] plan streaming: load on ({args.burst} GETs every {args.burst_period:g} s, "
              f"{args.jobs} plan jobs, {args.websockets} websocket clients)", flush=True)
        load.start()
        flight = wait_for(lambda: (f := get_json(client, f"{API}/flights/{fid}"))["report"] is not None and f,
                          args.duration * 3 + 120, "the flight's report")
        load.stop()
        report = flight["report"]
        jobs = Counter(wait_for(lambda j=j: get_json(client, f"{API}/jobs/{j}"), 60, f"job {j}")["status"]
                       for j in load.job_ids)
    lat = np.asarray(load.latencies_ms) if load.latencies_ms else np.asarray([np.nan])
    jitter_p99 = jitter_max = float("nan")
    tlog = report.get("tlog_path")
    if tlog and Path(tlog).exists():
        _lag, jitter_p99, jitter_max = lag_and_jitter(tlog_series(Path(tlog)), SETPOINT_RATE_HZ)
    mode_changes = [e for e in report.get("events", []) if e.get("kind") in ("mode_changed", "mode_change")]
    five_xx = sum(n for code, n in load.status.items() if code.isdigit() and int(code) >= 500)
    errors = sum(n for code, n in load.status.items() if not code.isdigit())
    return {
        "autopilot": autopilot, "outcome": report["outcome"], "requests": int(sum(load.status.values())),
        "bursts": load.bursts, "status": dict(load.status), "5xx": five_xx, "transport_errors": errors,
        "p50_ms": float(np.percentile(lat, 50)), "p99_ms": float(np.percentile(lat, 99)),
        "max_ms": float(lat.max()), "overruns": report["stream_overruns"],
        "jitter_p99_ms": jitter_p99, "jitter_max_ms": jitter_max, "mode_changes": len(mode_changes),
        "ws_messages": load.ws_messages, "ws_errors": dict(load.ws_errors), "jobs": dict(jobs),
        "monitor_failures": dict(MONITOR_FAILURES), "service_log": str(tmp / "service.log"),
    }


def verdict(row: dict[str, Any]) -> str:
    ok = (row["5xx"] == 0 and row["transport_errors"] == 0 and row["p99_ms"] < GOALS["p99_ms"]
          and row["overruns"] == 0 and row["jitter_p99_ms"] < GOALS["jitter_p99_ms"]
          and row["mode_changes"] == 0 and row["outcome"] == "completed")
    return "yes" if ok else "NO"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--autopilot", nargs="+", choices=["fake", "sitl-px4"], default=["fake", "sitl-px4"])
    parser.add_argument("--duration", type=float, default=60.0, help="plan duration, seconds")
    parser.add_argument("--burst", type=int, default=200, help="concurrent GETs per burst")
    parser.add_argument("--burst-period", type=float, default=5.0, help="seconds between burst starts")
    parser.add_argument("--jobs", type=int, default=20, help="plan jobs submitted during the flight")
    parser.add_argument("--websockets", type=int, default=50, help="websocket clients during the flight")
    parser.add_argument("--client", choices=["aiohttp", "httpx"], default="aiohttp",
                        help="the bursts' HTTP client: httpx's pool costs ~2.5 s of CPU per burst of 200 "
                             "on this machine, on the cores the service needs (benchmarks/bench_reads.py)")
    parser.add_argument("--sitl-dir", type=Path, default=DEFAULT_SITL)
    parser.add_argument("--json", type=Path, default=None, help="write the rows here too")
    args = parser.parse_args(argv)
    rows = []
    for autopilot in args.autopilot:
        if autopilot == "sitl-px4" and not (args.sitl_dir / "px4" / "bin" / "px4").exists():
            print(f"[sitl-px4] skipped: no PX4 build in {args.sitl_dir} (give --sitl-dir)")
            continue
        with tempfile.TemporaryDirectory(prefix=f"bench-load-{autopilot}-") as tmp:
            try:
                rows.append(run_one(autopilot, args, Path(tmp)))
            except SystemExit as exc:
                log = Path(tmp) / "service.log"
                tail = log.read_text()[-3000:] if log.exists() else ""
                print(f"[{autopilot}] FAILED: {exc}\n--- service log (tail) ---\n{tail}")
                return 1
    cols = [("autopilot", "{}"), ("outcome", "{}"), ("requests", "{}"), ("5xx", "{}"),
            ("transport_errors", "{}"), ("p50_ms", "{:.0f}"), ("p99_ms", "{:.0f}"), ("max_ms", "{:.0f}"),
            ("overruns", "{}"), ("jitter_p99_ms", "{:.2f}"), ("jitter_max_ms", "{:.1f}"),
            ("mode_changes", "{}"), ("ws_messages", "{}")]
    print("  ".join(f"{name:>12}" for name, _ in cols) + "  goals met")
    for row in rows:
        print("  ".join(f"{fmt.format(row[name]):>12}" for name, fmt in cols) + f"  {verdict(row)}")
    for row in rows:
        print(f"[{row['autopilot']}] status codes {row['status']}; plan jobs {row['jobs']}; "
              f"websocket errors {row['ws_errors'] or 'none'}; "
              f"the benchmark's own polls that failed {row['monitor_failures'] or 'none'}")
    print(f"goals: zero 5xx and transport errors, p99 GET < {GOALS['p99_ms']:.0f} ms, zero overruns, "
          f"jitter p99 < {GOALS['jitter_p99_ms']:.0f} ms, no mode change, flight completed")
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=2))
    return 0 if all(verdict(r) == "yes" for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
