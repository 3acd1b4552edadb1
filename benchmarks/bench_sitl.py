"""Flying the real autopilots: tracking, lag, stream jitter and time to take-off.

Run from the repository root (needs the SITL builds; see ``sitl_fixtures.real_sitl``)::

    .venv/bin/python -m benchmarks.bench_sitl [--autopilot px4 ardupilot] [--sitl-dir ../shared/sitl]
                                              [--speedup 1] [--runs 1] [--json out.json]

For each autopilot it plans detection scenario 2 with a vehicle block inside
that vehicle's default limits, boots a fresh SITL (PX4 v1.15 SIH in real time,
ArduCopter at ``--speedup``), runs ``gcs fly`` right after the autopilot's first
heartbeat (so the flight waits out the pre-arm checks itself), which flies the
plan to the end and holds, and prints one row per run from its summary and .tlog:

- cross-track error (distance from each LOCAL_POSITION_NED to the planned path)
  and on-time error (distance to the plan at the time of the report), p50 / p95
  / max, from the flight's own tracking statistics;
- lag: the time shift that best aligns the vehicle's positions with the
  setpoints sent (positive: the vehicle is behind);
- setpoint interval jitter: p99 and max of |interval - period| between
  consecutive SET_POSITION_TARGET_* sends during the plan, and overruns;
- boot to take-off: from starting the SITL process to the arming ack;
- goal: distance from the final position to the plan's end; clearance: the
  least distance from the flown positions to an obstacle's edge, against the
  scenario's safety distance (1 m). The plan is made with that safety distance
  plus ``TRACKING_MARGIN_M`` (1 m, above the largest cross-track error seen), as
  an operator should: the certificate holds for the planned curve, and the
  vehicle flies within its tracking error of it.

PX4's SIH quadrotor has linear drag SIH_KDV / SIH_MASS = 1 1/s and a 45 deg tilt
limit, so it cannot hold more than about 9.8 m/s in level flight although
MPC_XY_VEL_MAX is 12: its plan is limited to 7 m/s and flown with the drag
feed-forward (``FlightOptions.drag_per_s = 1``). ArduCopter's GUIDED follows
WPNAV_SPEED 10 m/s and WPNAV_ACCEL 2.5 m/s^2.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from pymavlink import mavutil

from planner.formats import parse_mission, save_plan
from planner.planning import plan_mission
from sitl_fixtures import real_sitl

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SITL = ROOT.parent / "shared" / "sitl"
SCENARIO = ROOT / "gcs" / "scenarios" / "detection-2-beta.json"
GCS = Path(sys.executable).with_name("gcs")
TRACKING_MARGIN_M = 1.0
PROFILES = {
    # v_max (m/s), turn rate (deg/s, under MPC_YAWRAUTO_MAX 45 / ArduCopter's 60 deg/s yaw slew),
    # duration (s), drag feed-forward (1/s)
    "px4": {"v_max_m_s": 7.0, "turn_rate_max_deg_s": 40.0, "duration_s": 40.0, "drag_per_s": 1.0},
    "ardupilot": {"v_max_m_s": 10.0, "turn_rate_max_deg_s": 40.0, "duration_s": 30.0, "drag_per_s": 0.0},
}


def mission_for(flavor: str) -> dict:
    data = json.loads(SCENARIO.read_text())
    prof = PROFILES[flavor]
    data["name"] = f"detection-2-{flavor}-limits"
    data["vehicle"] = {"v_min_m_s": 0.0, "v_max_m_s": prof["v_max_m_s"], "turn_rate_max_deg_s": prof["turn_rate_max_deg_s"]}
    data["duration_s"] = prof["duration_s"]
    data["safety_distance_m"] = data.get("safety_distance_m", 1.0) + TRACKING_MARGIN_M
    return data


def tlog_series(path: Path) -> dict[str, np.ndarray]:
    """Setpoints sent ``(t, n, e, vn, ve, mask)`` and positions ``(t, n, e)`` from a .tlog."""
    log = mavutil.mavlink_connection(str(path))
    sent, pos = [], []
    while True:
        msg = log.recv_match(type=["SET_POSITION_TARGET_LOCAL_NED", "LOCAL_POSITION_NED"])
        if msg is None:
            break
        if msg.get_type() == "LOCAL_POSITION_NED":
            pos.append((msg._timestamp, msg.x, msg.y))
        else:
            sent.append((msg._timestamp, msg.x, msg.y, msg.vx, msg.vy, msg.type_mask))
    return {"sent": np.array(sent), "pos": np.array(pos)}


def lag_and_jitter(series: dict[str, np.ndarray], rate_hz: float) -> tuple[float, float, float]:
    """(lag s, jitter p99 ms, jitter max ms) over the moving part of the plan."""
    sent, pos = series["sent"], series["pos"]
    moving = (sent[:, 5] == 0) & (np.hypot(sent[:, 3], sent[:, 4]) > 0.5)
    t_sent = sent[moving, 0]
    t0, t1 = t_sent.min() + 1.0, t_sent.max() - 1.0
    keep = (pos[:, 0] > t0) & (pos[:, 0] < t1)
    shifts = np.linspace(-0.5, 1.5, 201)
    rms = []
    for shift in shifts:
        ex = pos[keep, 1] - np.interp(pos[keep, 0] - shift, sent[:, 0], sent[:, 1])
        ey = pos[keep, 2] - np.interp(pos[keep, 0] - shift, sent[:, 0], sent[:, 2])
        rms.append(float(np.sqrt(np.mean(ex**2 + ey**2))))
    lag = float(shifts[int(np.argmin(rms))])
    intervals = np.diff(t_sent)
    jitter_ms = np.abs(intervals - 1.0 / rate_hz) * 1e3
    return lag, float(np.percentile(jitter_ms, 99)), float(jitter_ms.max())


def clearance_m(mission, xy: np.ndarray) -> float:
    best = np.inf
    for cx, cy, r in mission.circles():
        best = min(best, float(np.min(np.hypot(xy[:, 0] - cx, xy[:, 1] - cy) - r)))
    for poly in mission.polygons():
        # distance to a convex polygon: max over edges of the signed distance, floored at 0 outside
        d = _polygon_distance(poly, xy)
        best = min(best, float(d.min()))
    return best


def _polygon_distance(poly: np.ndarray, xy: np.ndarray) -> np.ndarray:
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("mkd,kd->mk", xy[:, None, :] - a, ab) / np.einsum("kd,kd->k", ab, ab), 0, 1)
    near = a + t[..., None] * ab
    return np.min(np.linalg.norm(xy[:, None, :] - near, axis=2), axis=1)


def run_one(flavor: str, sitl_dir: Path, speedup: float, workdir: Path) -> dict:
    mission_data = mission_for(flavor)
    mission = parse_mission(mission_data)
    result = plan_mission(mission)
    if not result.success:
        raise SystemExit(f"{flavor}: planning failed: {result.message}")
    plan = result.plan
    mission_path, plan_path = workdir / "mission.json", workdir / "plan.json"
    mission_path.write_text(json.dumps(mission_data))
    save_plan(plan, plan_path)
    prof = PROFILES[flavor]
    started = time.monotonic()
    sitl = real_sitl.start(flavor, sitl_dir, workdir / "sitl", speedup=speedup if flavor == "ardupilot" else 1.0)
    logs = workdir / "logs"
    try:
        # the operator's command, started right after the autopilot's first heartbeat
        fly_started = time.monotonic()
        proc = subprocess.run(
            [str(GCS), "fly", str(plan_path), "--mission", str(mission_path), "--connect", sitl.gcs_url,
             "--time-scale", f"{sitl.speedup:g}", "--drag-ff", f"{prof['drag_per_s']:g}",
             "--ready-timeout", "180", "--log-dir", str(logs)],
            capture_output=True, text=True, timeout=600,
        )
    finally:
        sitl.stop()
    summaries = sorted(logs.glob("*.summary.json"))
    if not summaries:
        raise SystemExit(f"{flavor}: gcs fly wrote no summary (exit {proc.returncode}):\n{proc.stderr[-2000:]}")
    summary = json.loads(summaries[-1].read_text())
    armed = [e["time_s"] for e in summary["events"] if e["kind"] == "armed"]
    boot_to_takeoff = (fly_started + armed[0] - started) if armed else float("nan")
    series = tlog_series(Path(summary["tlog_path"]))
    lag, jit99, jitmax = lag_and_jitter(series, 20.0)
    traj = plan.trajectory()
    end = traj.position(np.array([traj.duration_s]))[0]
    pos = series["pos"]
    final = pos[-1]
    goal_m = float(np.hypot(final[2] - end[0], final[1] - end[1]))
    flown_xy = np.column_stack([pos[:, 2], pos[:, 1]])  # NED north/east -> mission x east, y north
    tr = summary["tracking"] or {}
    return {
        "autopilot": flavor, "outcome": summary["outcome"], "exit": proc.returncode, "message": summary["message"],
        "plan_v_max_m_s": plan.certificate.speed_max_m_s, "plan_duration_s": plan.duration_s,
        "cross_p50_m": tr.get("path_median_m"), "cross_p95_m": tr.get("path_p95_m"), "cross_max_m": tr.get("path_max_m"),
        "ontime_p50_m": tr.get("median_m"), "ontime_p95_m": tr.get("p95_m"), "ontime_max_m": tr.get("max_m"),
        "lag_s": lag, "jitter_p99_ms": jit99, "jitter_max_ms": jitmax, "overruns": summary["stream_overruns"],
        "boot_to_takeoff_s": boot_to_takeoff, "boot_s": sitl.boot_wall_s, "goal_m": goal_m,
        "clearance_min_m": clearance_m(mission, flown_xy),
        "safety_m": mission.safety_distance_m - TRACKING_MARGIN_M, "speedup": sitl.speedup,
    }


def sitl_missing(sitl_dir: Path, flavors: list[str]) -> bool:
    """True (having said which, on stderr) when a SITL of ``flavors`` is not under ``sitl_dir``."""
    missing = [f for f in flavors if not real_sitl.binaries_present(sitl_dir, f)]
    for flavor in missing:
        print(f"no {flavor} SITL under {sitl_dir}: nothing to measure", file=sys.stderr)
    return bool(missing)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--autopilot", nargs="+", default=["px4", "ardupilot"], choices=["px4", "ardupilot"])
    ap.add_argument("--sitl-dir", type=Path, default=DEFAULT_SITL)
    ap.add_argument("--speedup", type=float, default=1.0, help="ArduCopter --speedup (PX4 SIH: real time)")
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    if sitl_missing(args.sitl_dir, args.autopilot):
        return 2
    rows = []
    for flavor in args.autopilot:
        for run in range(args.runs):
            with tempfile.TemporaryDirectory(prefix=f"bench-sitl-{flavor}-") as tmp:
                row = run_one(flavor, args.sitl_dir, args.speedup, Path(tmp))
            row["run"] = run
            rows.append(row)
            print(f"{flavor} run {run}: {row['outcome']}", file=sys.stderr, flush=True)
    cols = [
        ("autopilot", "{}"), ("outcome", "{}"), ("plan_v_max_m_s", "{:.1f}"),
        ("cross_p50_m", "{:.2f}"), ("cross_p95_m", "{:.2f}"), ("cross_max_m", "{:.2f}"),
        ("ontime_p50_m", "{:.2f}"), ("ontime_p95_m", "{:.2f}"), ("ontime_max_m", "{:.2f}"),
        ("lag_s", "{:.3f}"), ("jitter_p99_ms", "{:.1f}"), ("jitter_max_ms", "{:.1f}"), ("overruns", "{}"),
        ("boot_to_takeoff_s", "{:.1f}"), ("goal_m", "{:.2f}"), ("clearance_min_m", "{:.2f}"), ("safety_m", "{:.1f}"),
    ]
    print("| " + " | ".join(c for c, _ in cols) + " |")
    print("|" + "---|" * len(cols))
    for row in rows:
        print("| " + " | ".join("-" if row[c] is None else fmt.format(row[c]) for c, fmt in cols) + " |")
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=2))
    return 0 if all(r["outcome"] == "completed" for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
