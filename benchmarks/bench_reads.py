"""What a GET costs the service: server CPU per request, and a burst's latency, per endpoint.

Starts ``gcs serve`` (a child process, real uvicorn on 127.0.0.1, a temporary SQLite
file) with a planned detection-2 mission, the fake PX4 registered and a flight on it,
then, for each endpoint that ``benchmarks/bench_load.py`` bursts:

- ``sequential``: ``--requests`` GETs one after another on one connection; the
  service's own CPU time (user + system, from ``/proc/<pid>/stat``) divided by the
  requests, and the client's median round trip;
- ``burst``: ``--burst`` concurrent GETs of the same endpoint, their p50 / p99.

Server CPU per request is the figure to lower: it is what a burst of 200 costs the
core it runs on, whatever else the machine does (the burst latencies depend on that).

    .venv/bin/python -m benchmarks.bench_reads [--requests 300] [--burst 200]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from benchmarks.bench_load import API, AUTH, TOKEN, FakeVehicle, flight_mission, get_json, wait_for
from gcs.api.server import ServiceProcess

TICKS = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of ``pid`` and its threads."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS


async def burst(base_url: str, path: str, n: int, client_kind: str) -> tuple[np.ndarray, float]:
    """``n`` concurrent GETs of ``path`` (connections opened first): latencies (ms), client CPU (s)."""
    if client_kind == "aiohttp":
        import aiohttp

        connector = aiohttp.TCPConnector(limit=n)
        async with aiohttp.ClientSession(base_url, connector=connector) as session:
            async def one_aio() -> float:
                start = time.perf_counter()
                async with session.get(path) as response:
                    await response.read()
                    response.raise_for_status()
                return 1e3 * (time.perf_counter() - start)
            await asyncio.gather(*(one_aio() for _ in range(n)))
            cpu0 = time.process_time()
            lat = await asyncio.gather(*(one_aio() for _ in range(n)))
            return np.asarray(lat), time.process_time() - cpu0
    limits = httpx.Limits(max_connections=n, max_keepalive_connections=n)
    async with httpx.AsyncClient(base_url=base_url, timeout=60.0, limits=limits) as client:
        async def one() -> float:
            start = time.perf_counter()
            response = await client.get(path)
            response.raise_for_status()
            return 1e3 * (time.perf_counter() - start)
        await asyncio.gather(*(one() for _ in range(n)))
        cpu0 = time.process_time()
        lat = await asyncio.gather(*(one() for _ in range(n)))
        return np.asarray(lat), time.process_time() - cpu0


def setup(client: httpx.Client, vehicle_url: str) -> dict[str, int]:
    response = client.post(f"{API}/missions", json=flight_mission(120.0))
    response.raise_for_status()
    mid = response.json()["id"]
    job = client.post(f"{API}/missions/{mid}/plan").json()
    wait_for(lambda: get_json(client, f"{API}/jobs/{job['id']}")["status"] not in ("queued", "running"),
             300, "the plan")
    response = client.post(f"{API}/vehicles", json={"url": vehicle_url, "name": "fake"})
    response.raise_for_status()
    vid = response.json()["id"]
    wait_for(lambda: get_json(client, f"{API}/vehicles/{vid}")["connected"], 60, "the vehicle's heartbeat")
    response = client.post(f"{API}/flights", json={"mission_id": mid, "vehicle_id": vid})
    response.raise_for_status()
    fid = response.json()["id"]
    wait_for(lambda: get_json(client, f"{API}/flights/{fid}")["progress"] > 0, 120, "the plan to stream")
    return {"mission": mid, "vehicle": vid, "flight": fid}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--requests", type=int, default=300, help="sequential GETs per endpoint")
    parser.add_argument("--burst", type=int, default=200, help="concurrent GETs per endpoint")
    parser.add_argument("--client", choices=["aiohttp", "httpx"], default="aiohttp",
                        help="the burst's HTTP client (aiohttp costs the shared cores less)")
    args = parser.parse_args(argv)
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="bench-reads-") as tmp:
        service = ServiceProcess(db_url=f"sqlite:///{Path(tmp) / 'gcs.db'}", token=TOKEN,
                                 data_dir=Path(tmp) / "data", log_path=Path(tmp) / "service.log")
        with service, FakeVehicle() as vehicle, \
                httpx.Client(base_url=service.url, timeout=60.0, headers=AUTH) as client:
            ids = setup(client, vehicle.url)
            paths = [f"{API}/missions/{ids['mission']}", f"{API}/flights/{ids['flight']}",
                     f"{API}/vehicles/{ids['vehicle']}", f"{API}/flights", f"{API}/health", f"{API}/missions"]
            idle = cpu_s(service.pid)
            time.sleep(2.0)
            idle_rate = (cpu_s(service.pid) - idle) / 2.0  # the flight's own work, subtracted below
            for path in paths:
                client.get(path).raise_for_status()
                trips = []
                start_cpu, start = cpu_s(service.pid), time.perf_counter()
                for _ in range(args.requests):
                    t0 = time.perf_counter()
                    client.get(path).raise_for_status()
                    trips.append(1e3 * (time.perf_counter() - t0))
                wall = time.perf_counter() - start
                cpu = cpu_s(service.pid) - start_cpu - idle_rate * wall
                burst_cpu = cpu_s(service.pid)
                lat, client_cpu = asyncio.run(burst(service.url, path, args.burst, args.client))
                burst_cpu = cpu_s(service.pid) - burst_cpu
                rows.append({"path": path, "cpu_ms": 1e3 * cpu / args.requests,
                             "burst_server_ms": 1e3 * burst_cpu, "burst_client_ms": 1e3 * client_cpu,
                             "trip_ms": float(np.median(trips)), "p50": float(np.percentile(lat, 50)),
                             "p99": float(np.percentile(lat, 99))})
    print(f"{'endpoint':<28} {'server CPU ms/GET':>18} {'sequential median ms':>21} "
          f"{'burst p50 ms':>13} {'burst p99 ms':>13} {'burst CPU server/client ms':>27}")
    for r in rows:
        print(f"{r['path']:<28} {r['cpu_ms']:>18.2f} {r['trip_ms']:>21.2f} {r['p50']:>13.0f} {r['p99']:>13.0f} "
              f"{r['burst_server_ms']:>17.0f} / {r['burst_client_ms']:<7.0f}")
    print(f"(burst: {args.burst} concurrent GETs of one endpoint with {args.client}, two bursts, the "
          "second measured (the first opens the connections); burst server CPU includes the connections' "
          "own work and the idle flight; server CPU net of the idle flight's "
          f"{1e3 * idle_rate:.0f} ms/s; clock tick {1e3 / TICKS:.0f} ms)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
