"""A flight on the fake PX4 while the service is hammered with concurrent GETs.

Starts ``gcs serve`` (real uvicorn on 127.0.0.1, temporary SQLite file), the fake PX4 as a
child process, plans scenario 2 on a small grid, flies it, and meanwhile ``--clients``
threads GET mission, vehicle, state, flight and health endpoints without pause. Prints the
GET latencies (median / p99 / max), the 5xx count, the flight's outcome, stream overruns and
mode changes, and the setpoint interval jitter (|interval - period|, from the vehicle's
.tlog: the send time of every SET_POSITION_TARGET the vehicle process wrote).

    .venv/bin/python -m benchmarks.bench_fleet [--clients 50] [--time-scale 2]
"""

from __future__ import annotations

import argparse
import copy
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np

from gcs.api.server import ServiceProcess, wait_until
from gcs.cli.demo_cmd import scenario_mission
from gcs.link.codec import read_tlog

API = "/api/v1"
TOKEN = "bench-token-0123456789"
RATE_HZ = 20.0  # the flight's setpoint rate (FlightOptions.rate_hz)


def _hammer(url: str, paths: list[str], stop: threading.Event, out: list[tuple[float, int]]) -> None:
    with httpx.Client(base_url=url, timeout=60) as c:
        k = 0
        while not stop.is_set():
            t0 = time.perf_counter()
            try:
                code = c.get(paths[k % len(paths)]).status_code
            except httpx.HTTPError:
                code = -1
            out.append((time.perf_counter() - t0, code))
            k += 1


def _fake(time_scale: float) -> tuple[subprocess.Popen[str], int]:
    args = [sys.executable, "-m", "sitl_fixtures", "--flavor", "px4", "--listen", "udpin:127.0.0.1:0",
            "--time-scale", str(time_scale), "--seed", "0", "--ready-after", "2",
            "--param", "MPC_XY_VEL_MAX=17", "--param", f"COM_OF_LOSS_T={time_scale:g}"]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    match = re.search(r"127\.0\.0\.1:(\d+)", proc.stdout.readline() if proc.stdout else "")
    if match is None:
        proc.kill()
        raise RuntimeError("the fake autopilot did not start")
    return proc, int(match.group(1))


def run(clients: int, time_scale: float) -> None:
    mission = copy.deepcopy(scenario_mission())
    mission["planner"].update({"grid_points": 21, "time_samples": 21, "elevation_degree": 20})
    with tempfile.TemporaryDirectory(prefix="bench-fleet-") as tmp:
        data = Path(tmp) / "data"
        service = ServiceProcess(db_url=f"sqlite:///{Path(tmp) / 'gcs.db'}", token=TOKEN, data_dir=data,
                                 log_path=Path(tmp) / "service.log", plan_executor="thread")
        fake, port = _fake(time_scale)
        try:
            with service, httpx.Client(base_url=service.url, headers={"Authorization": f"Bearer {TOKEN}"},
                                       timeout=60) as c:
                mid = c.post(f"{API}/missions", json=mission).json()["id"]
                job = c.post(f"{API}/missions/{mid}/plan").json()["id"]
                wait_until(lambda: c.get(f"{API}/jobs/{job}").json()["status"] == "succeeded", timeout_s=120)
                vid = c.post(f"{API}/vehicles", json={"url": f"udpout:127.0.0.1:{port}"}).json()["id"]
                wait_until(lambda: c.get(f"{API}/vehicles/{vid}").json()["connected"], timeout_s=10)
                fid = c.post(f"{API}/flights", json={"mission_id": mid, "vehicle_id": vid,
                                                     "time_scale": time_scale}).json()["id"]
                paths = [f"{API}/missions/{mid}", f"{API}/vehicles/{vid}", f"{API}/vehicles/{vid}/state",
                         f"{API}/flights/{fid}", f"{API}/health"]
                stop, samples = threading.Event(), []
                threads = [threading.Thread(target=_hammer, args=(service.url, paths[k % 5:] + paths[:k % 5],
                                                                  stop, samples), daemon=True)
                           for k in range(clients)]
                for t in threads:
                    t.start()
                wait_until(lambda: c.get(f"{API}/flights/{fid}").json()["status"]
                           not in ("starting", "running", "holding"), timeout_s=300, interval_s=0.5)
                stop.set()
                for t in threads:
                    t.join(timeout=60)
                flight = c.get(f"{API}/flights/{fid}").json()
        finally:
            fake.kill()
            fake.wait(timeout=10)
        sends = [stamp for stamp, msg in read_tlog(data / f"vehicle-{vid}.tlog")
                 if msg.get_type().startswith("SET_POSITION_TARGET") and msg.get_srcSystem() == 255]
    lat = np.array([s[0] for s in samples]) * 1e3
    codes = np.array([s[1] for s in samples])
    intervals = np.diff(np.array(sends, dtype=float)) / 1e3
    jitter = np.abs(intervals - 1e3 / RATE_HZ)
    report = flight["report"] or {}
    print(f"{clients} clients, time scale {time_scale:g}: {len(samples)} GETs during the flight")
    if len(lat):
        print("| GET median ms | GET p99 ms | GET max ms | 5xx | errors |")
        print("| --- | --- | --- | --- | --- |")
        print(f"| {np.median(lat):.1f} | {np.percentile(lat, 99):.1f} | {lat.max():.1f} | "
              f"{int(np.sum((codes >= 500) & (codes < 600)))} | {int(np.sum(codes < 0))} |")
    modes = [e for e in report.get("events", []) if e["kind"] == "mode_changed"]
    print(f"flight {flight['status']}: {report.get('setpoints_sent')} setpoints, "
          f"{report.get('stream_overruns')} overruns, {len(modes)} mode changes")
    print(f"setpoint intervals {len(intervals)}: p99 jitter {np.percentile(jitter, 99):.2f} ms, "
          f"max jitter {jitter.max():.2f} ms")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clients", type=int, default=50)
    parser.add_argument("--time-scale", type=float, default=2.0)
    args = parser.parse_args()
    run(args.clients, args.time_scale)


if __name__ == "__main__":
    main()
