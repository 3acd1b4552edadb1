"""Tracking at cruise speed with the default ``gcs fly`` options, on the real autopilots.

Run from the repository root (needs the SITL builds; see ``sitl_fixtures.real_sitl``)::

    .venv/bin/python -m benchmarks.bench_tracking [--autopilot px4 ardupilot] [--sitl-dir ../shared/sitl]
                                                  [--speedup 4] [--px4-speedup 1]
                                                  [--plan PLAN.json --mission MISSION.json]
                                                  [--fly-arg=--drag-ff=0 ...] [--runs N] [--json out.json]
                                                  [--keep DIR]

By default it flies the stored 10-minute wide-area plan (``tests/data/wide-tracking-10min.*``:
the 1 km x 1 km, 10 min mission of ``gcs/scenarios/wide/wide-1km-beta-10min.json`` at 9 m/s,
as a parallel-track pattern whose turns keep to 2 m/s^2, ArduCopter's WPNAV_ACCEL being 2.5)
on PX4 v1.15 SIH at ``--px4-speedup`` (1: real time; lockstep ``PX4_SIM_SPEED_FACTOR``, the
tests fly it at 2) and on ArduCopter SITL at ``--speedup`` (4), each booted fresh,
with ``gcs fly PLAN --mission MISSION --connect URL --time-scale SPEEDUP`` and nothing else
(``--fly-arg`` adds options, e.g. ``--fly-arg=--drag-ff=0`` for the flight without the drag
feed-forward). It prints a table per autopilot: outcome, cross-track (distance to the
planned path) and on-time (distance to the plan at the report's time) p50 / p95 / max, the
drag the flight estimated and where from, the machine's load average at the start and end
of the flight, and the longest stall the stall meter (``sitl_fixtures.stalls``) measured
during it: on a loaded machine a simulator at a speed-up lags, and the figures say so.

The must-reach figures (issue 18): cross-track p95 <= 1 m and on-time p95 <= 1.5 m; the exit
status is 0 when every flight completed within them.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink import mavutil

from benchmarks.bench_sitl import sitl_missing
from sitl_fixtures import real_sitl
from sitl_fixtures.stalls import StallMeter

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SITL = ROOT.parent / "shared" / "sitl"
PLAN = ROOT / "tests" / "data" / "wide-tracking-10min.plan.json"
MISSION = ROOT / "tests" / "data" / "wide-tracking-10min.mission.json"
GCS = Path(sys.executable).with_name("gcs")
CROSS_P95_M = 1.0
ONTIME_P95_M = 1.5


def fly_once(flavor: str, sitl_dir: Path, speedup: float, workdir: Path, *, plan: Path, mission: Path,
             fly_args: list[str], px4_speedup: float = 1.0) -> dict[str, Any]:
    """Boot ``flavor``'s SITL, fly ``plan`` with ``gcs fly`` (plus ``fly_args``) and summarise the flight."""
    speed = speedup if flavor == "ardupilot" else px4_speedup
    sitl = real_sitl.start(flavor, sitl_dir, workdir / "sitl", speedup=speed)  # type: ignore[arg-type]
    logs = workdir / "logs"
    load_start = os.getloadavg()
    try:
        with StallMeter() as meter:
            proc = subprocess.run(
                [str(GCS), "fly", str(plan), "--mission", str(mission), "--connect", sitl.gcs_url,
                 "--time-scale", f"{sitl.speedup:g}", "--ready-timeout", "240", "--log-dir", str(logs), *fly_args],
                capture_output=True, text=True, timeout=3600,
            )
    finally:
        sitl.stop()
    load_end = os.getloadavg()
    logs.mkdir(parents=True, exist_ok=True)
    (logs / "gcs-fly.stderr.txt").write_text(proc.stderr)  # kept with --keep: the flight's own words
    summaries = sorted(logs.glob("*.summary.json"))
    if not summaries:
        raise SystemExit(f"{flavor}: gcs fly wrote no summary (exit {proc.returncode}):\n{proc.stderr[-2000:]}")
    summary = json.loads(summaries[-1].read_text())
    tr = summary.get("tracking") or {}
    ff = summary["options"].get("drag_ff") or {}
    est = ff.get("estimate") or {}
    gap = meter.longest_gap
    sim_rate, sim_rate_min = simulator_rate(Path(summary["tlog_path"])) if summary.get("tlog_path") else (None, None)
    return {
        "autopilot": flavor, "speedup": sitl.speedup, "outcome": summary["outcome"], "exit": proc.returncode,
        "message": summary["message"], "fly_args": " ".join(fly_args) or "(defaults)",
        "samples": tr.get("samples"),
        "cross_p50_m": tr.get("path_median_m"), "cross_p95_m": tr.get("path_p95_m"), "cross_max_m": tr.get("path_max_m"),
        "ontime_p50_m": tr.get("median_m"), "ontime_p95_m": tr.get("p95_m"), "ontime_max_m": tr.get("max_m"),
        "drag_mode": ff.get("mode"), "drag_at_plan_start": ff.get("per_s_at_plan_start"),
        "drag_final": ff.get("per_s_final"), "drag_seconds": est.get("seconds"), "drag_source": est.get("source"),
        "overruns": summary.get("stream_overruns"), "wall_s": summary.get("duration_wall_s"),
        "load_start": round(load_start[0], 2), "load_end": round(load_end[0], 2),
        "stall_ms": None if gap is None else round(gap.duration_s * 1000.0), "stall_says": meter.describe(),
        "sim_rate": sim_rate, "sim_rate_min_2s": sim_rate_min, "events": [
            e for e in summary["events"] if e["kind"] in ("drag_ff", "tracking_exceeded", "airframe_limit")],
    }


def simulator_rate(tlog: Path) -> tuple[float | None, float | None]:
    """Vehicle seconds per wall second, on average and over the slowest 2 s: the vehicle's ``time_boot_ms`` against the
    .tlog's receive stamps over LOCAL_POSITION_NED (a simulator that cannot keep its speed-up
    on a loaded machine runs below it, and a plan streamed at the speed-up then runs ahead)."""
    log = mavutil.mavlink_connection(str(tlog))
    stamps = []
    while True:
        msg = log.recv_match(type="LOCAL_POSITION_NED")
        if msg is None:
            break
        stamps.append((msg._timestamp, msg.time_boot_ms / 1000.0))
    log.close()
    if len(stamps) < 20:
        return None, None
    arr = np.array(stamps[len(stamps) // 10:])
    (w0, b0), (w1, b1) = arr[0], arr[-1]
    mean = round(float((b1 - b0) / (w1 - w0)), 3) if w1 > w0 else None
    # the slowest 2 wall seconds: where the simulator fell behind its speed-up for a while
    idx = np.searchsorted(arr[:, 0], arr[:, 0] + 2.0)
    ok = idx < len(arr)
    rates = (arr[idx[ok], 1] - arr[ok, 1]) / (arr[idx[ok], 0] - arr[ok, 0])
    return mean, (round(float(rates.min()), 3) if len(rates) else None)


def meets(row: dict[str, Any]) -> bool:
    return (row["outcome"] == "completed" and row["cross_p95_m"] is not None and row["cross_p95_m"] <= CROSS_P95_M
            and row["ontime_p95_m"] is not None and row["ontime_p95_m"] <= ONTIME_P95_M)


def table(rows: list[dict[str, Any]]) -> str:
    cols = [
        ("autopilot", "{}"), ("speedup", "{:g}"), ("fly_args", "{}"), ("outcome", "{}"),
        ("cross_p50_m", "{:.2f}"), ("cross_p95_m", "{:.2f}"), ("cross_max_m", "{:.2f}"),
        ("ontime_p50_m", "{:.2f}"), ("ontime_p95_m", "{:.2f}"), ("ontime_max_m", "{:.2f}"),
        ("drag_mode", "{}"), ("drag_at_plan_start", "{:.3f}"), ("drag_final", "{:.3f}"), ("drag_seconds", "{:.0f}"),
        ("overruns", "{}"), ("sim_rate", "{:.2f}"), ("sim_rate_min_2s", "{:.2f}"), ("load_start", "{:.1f}"), ("load_end", "{:.1f}"), ("stall_ms", "{}"),
    ]
    lines = ["| " + " | ".join(c for c, _ in cols) + " |", "|" + "---|" * len(cols)]
    for row in rows:
        lines.append("| " + " | ".join("-" if row[c] is None else fmt.format(row[c]) for c, fmt in cols) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--autopilot", nargs="+", default=["px4", "ardupilot"], choices=["px4", "ardupilot"])
    ap.add_argument("--sitl-dir", type=Path, default=DEFAULT_SITL)
    ap.add_argument("--speedup", type=float, default=4.0, help="ArduCopter SITL's --speedup")
    ap.add_argument("--px4-speedup", type=float, default=1.0,
                    help="PX4 SIH's lockstep speed factor (1: real time; at 4 its on-time p95 passes 1.5 m)")
    ap.add_argument("--plan", type=Path, default=PLAN)
    ap.add_argument("--mission", type=Path, default=MISSION)
    ap.add_argument("--fly-arg", action="append", default=[], help="an extra `gcs fly` option (repeat)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--keep", type=Path, default=None,
                    help="keep each flight's .tlog, summary, gcs fly's stderr and the SITL log here")
    ap.add_argument("--runs", type=int, default=1, help="flights per autopilot, each on a freshly booted SITL")
    args = ap.parse_args(argv)
    fly_args = [part for arg in args.fly_arg for part in arg.split("=", 1)] if args.fly_arg else []
    if sitl_missing(args.sitl_dir, args.autopilot):
        return 2
    if args.runs < 1:
        ap.error(f"--runs must be at least 1, got {args.runs}")
    rows = []
    for flavor, run in ((f, r) for f in args.autopilot for r in range(1, args.runs + 1)):
        started = time.monotonic()
        with tempfile.TemporaryDirectory(prefix=f"bench-tracking-{flavor}-") as tmp:
            row = fly_once(flavor, args.sitl_dir, args.speedup, Path(tmp), plan=args.plan, mission=args.mission,
                           fly_args=fly_args, px4_speedup=args.px4_speedup)
            row["run"] = run
            if args.keep is not None:
                args.keep.mkdir(parents=True, exist_ok=True)
                for path in [*(Path(tmp) / "logs").glob("*"), *(Path(tmp) / "sitl").glob("*.log")]:
                    shutil.copy(path, args.keep / f"{flavor}-{run}-{path.name}")
        rows.append(row)
        print(f"{flavor}: {row['outcome']} in {time.monotonic() - started:.0f} s wall; {row['stall_says']}",
              file=sys.stderr, flush=True)
        print(f"\n### {flavor}\n\n{table([row])}\n", flush=True)
        if row["drag_source"]:
            print(f"drag estimated from {row['drag_source']}\n", flush=True)
        if args.json is not None:  # after every flight: a long series interrupted keeps what it flew
            args.json.write_text(json.dumps(rows, indent=2))
    for flavor in args.autopilot:
        mine = [r for r in rows if r["autopilot"] == flavor]
        print(f"{flavor}: {sum(meets(r) for r in mine)} of {len(mine)} flights completed within cross-track p95 "
              f"<= {CROSS_P95_M:g} m and on-time p95 <= {ONTIME_P95_M:g} m", flush=True)
    return 0 if all(meets(r) for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
