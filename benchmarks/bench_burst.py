"""Bursts of concurrent GETs of one mission during a flight, with new connections per burst.

The case of issue 21 item 4: ``gcs serve`` (a child process: real uvicorn on 127.0.0.1,
a temporary SQLite file unless ``--db``), the fake PX4 flying a planned detection-2 mission
in real time, and ``--bursts`` bursts of ``--burst`` concurrent ``GET /missions/{id}``, each
burst from a new client (so every request of a burst opens its own TCP connection, as
browsers arriving at once do). Prints p50 / p99 / max latency over all bursts, the 5xx and
transport errors, the flight's setpoint overruns (from its report), and what the client
itself cost the shared cores (its CPU time during the bursts: on a 2-core machine the
client competes with the service it measures).

    .venv/bin/python -m benchmarks.bench_burst [--bursts 3] [--burst 200] [--client aiohttp|httpx]
"""

from __future__ import annotations

import argparse
import asyncio
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from benchmarks.bench_load import API, AUTH, TOKEN, FakeVehicle, flight_mission, get_json, wait_for
from benchmarks.bench_reads import cpu_s
from gcs.api.server import ServiceProcess

GOAL_P99_MS = 500.0


async def one_burst(base_url: str, path: str, n: int, client_kind: str) -> tuple[list[float], Counter[str], float]:
    """``n`` concurrent GETs from a new client: latencies (ms), status counts, client CPU (s)."""
    codes: Counter[str] = Counter()
    cpu0 = time.process_time()
    if client_kind == "aiohttp":
        import aiohttp

        connector = aiohttp.TCPConnector(limit=n, force_close=True)
        async with aiohttp.ClientSession(base_url, connector=connector,
                                         timeout=aiohttp.ClientTimeout(total=60.0)) as session:
            async def one_aio() -> float:
                start = time.perf_counter()
                try:
                    async with session.get(path) as response:
                        await response.read()
                        codes[str(response.status)] += 1
                except (aiohttp.ClientError, TimeoutError) as exc:
                    codes[type(exc).__name__] += 1
                return 1e3 * (time.perf_counter() - start)
            lat = await asyncio.gather(*(one_aio() for _ in range(n)))
    else:
        limits = httpx.Limits(max_connections=n, max_keepalive_connections=0)
        async with httpx.AsyncClient(base_url=base_url, timeout=60.0, limits=limits) as client:
            async def one() -> float:
                start = time.perf_counter()
                try:
                    response = await client.get(path)
                    codes[str(response.status_code)] += 1
                except httpx.HTTPError as exc:
                    codes[type(exc).__name__] += 1
                return 1e3 * (time.perf_counter() - start)
            lat = await asyncio.gather(*(one() for _ in range(n)))
    return list(lat), codes, time.process_time() - cpu0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bursts", type=int, default=3)
    parser.add_argument("--burst", type=int, default=200, help="concurrent GETs per burst")
    parser.add_argument("--pause", type=float, default=2.0, help="seconds between bursts")
    parser.add_argument("--duration", type=float, default=40.0, help="the flight's plan duration, s")
    parser.add_argument("--client", choices=["aiohttp", "httpx"], default="aiohttp")
    parser.add_argument("--db", default=None, help="SQLAlchemy URL [default: a temporary SQLite file]")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-burst-") as tmp:
        db_url = args.db or f"sqlite:///{Path(tmp) / 'gcs.db'}"
        service = ServiceProcess(db_url=db_url, token=TOKEN, data_dir=Path(tmp) / "data",
                                 log_path=Path(tmp) / "service.log")
        with service, FakeVehicle() as vehicle, \
                httpx.Client(base_url=service.url, timeout=60.0, headers=AUTH) as client:
            mid = client.post(f"{API}/missions", json=flight_mission(args.duration)).json()["id"]
            job = client.post(f"{API}/missions/{mid}/plan").json()
            job = wait_for(lambda: (j := get_json(client, f"{API}/jobs/{job['id']}"))["status"]
                           not in ("queued", "running") and j, 300, "the plan")
            if job["status"] != "succeeded":
                raise SystemExit(f"planning failed: {job['message']}")
            vid = client.post(f"{API}/vehicles", json={"url": vehicle.url, "name": "fake"}).json()["id"]
            wait_for(lambda: get_json(client, f"{API}/vehicles/{vid}")["connected"], 60, "the heartbeat")
            fid = client.post(f"{API}/flights", json={"mission_id": mid, "vehicle_id": vid}).json()["id"]
            wait_for(lambda: get_json(client, f"{API}/flights/{fid}")["progress"] > 0, 120, "the plan to stream")
            latencies: list[float] = []
            codes: Counter[str] = Counter()
            client_cpu = 0.0
            server_cpu = cpu_s(service.pid)
            for _ in range(args.bursts):
                lat, got, cpu = asyncio.run(one_burst(service.url, f"{API}/missions/{mid}", args.burst,
                                                      args.client))
                latencies += lat
                codes += got
                client_cpu += cpu
                time.sleep(args.pause)
            server_cpu = cpu_s(service.pid) - server_cpu
            flight = wait_for(lambda: (f := get_json(client, f"{API}/flights/{fid}"))["report"] is not None and f,
                              args.duration * 3 + 120, "the flight's report")
    lat = np.asarray(latencies)
    five_xx = sum(n for code, n in codes.items() if code.isdigit() and int(code) >= 500)
    errors = sum(n for code, n in codes.items() if not code.isdigit())
    report: dict[str, Any] = flight["report"]
    p99 = float(np.percentile(lat, 99))
    print(f"{args.bursts} bursts of {args.burst} concurrent GET /missions/{{id}} ({args.client}, new "
          f"connections per burst) during a flight:")
    print(f"  p50 {np.percentile(lat, 50):.0f} ms  p99 {p99:.0f} ms  max {lat.max():.0f} ms")
    print(f"  status {dict(codes)}; 5xx {five_xx}; transport errors {errors}")
    print(f"  flight {flight['status']}: setpoint overruns {report['stream_overruns']}")
    print(f"  CPU during the bursts: client {1e3 * client_cpu / args.bursts:.0f} ms/burst, service "
          f"{1e3 * server_cpu / args.bursts:.0f} ms/burst (incl. the flight and the pauses)")
    ok = p99 < GOAL_P99_MS and five_xx == 0 and errors == 0 and report["stream_overruns"] == 0
    print(f"  goal (p99 < {GOAL_P99_MS:.0f} ms, zero 5xx, zero overruns): {'met' if ok else 'NOT met'}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
