"""Tracking at cruise speed with the default ``gcs fly`` options on the real autopilots (slow).

The stored 10-minute wide-area plan (``tests/data/wide-tracking-10min.*``: the 1 km x 1 km
mission of ``gcs/scenarios/wide/wide-1km-beta-10min.json`` at 9 m/s, flown as a
parallel-track pattern whose turns keep to 2 m/s^2) is flown by ``gcs fly PLAN --mission M
--connect URL --time-scale S`` and nothing else, on a freshly booted PX4 SIH at speed-up 2
(its lockstep ``PX4_SIM_SPEED_FACTOR``; linear drag 1/s: the flight must estimate it and feed it
forward) and ArduCopter SITL at speed-up 4. PX4 at speed-up 2 on an idle machine: cross-track
p95 0.55 m, on-time p95 0.99 m (real time: 0.55 and 0.7-0.9 m); at speed-up 4 on-time p95 was
1.58 m in three flights, above the bound (the stream's wall-clock latencies count four times in
plan time), so 2 it is. Issue 18's bounds: cross-track p95 <= 1 m, on-time p95 <= 1.5 m. Those two are
timing figures: a miss that a stall of the machine explains (``sitl_fixtures.stalls``) is
flown again, and so is a ``tracking_exceeded`` that a stall of the simulator itself explains
(its own clock, in the .tlog, fell behind the speed-up for long enough: measured on
ArduCopter at speed-up 4 under a load average of 15-20, 2.5 vehicle seconds lost within 3 s,
an 18 m excursion at 9 m/s); everything else is a plain assert. ``benchmarks/bench_tracking.py`` prints the
same flight as a table.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from planner import load_plan
from sitl_fixtures import real_sitl
from sitl_fixtures.stalls import Gap, MachineStalled, StallMeter, simulator_lag_gap, tracking_gap_s
from tests.real_sitl import HEAVY_SITL_GROUP, SITL_DIR, require_sitl

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data"
PLAN, MISSION = DATA / "wide-tracking-10min.plan.json", DATA / "wide-tracking-10min.mission.json"
GCS = Path(sys.executable).with_name("gcs")
CROSS_P95_M, ONTIME_P95_M = 1.0, 1.5
SPEEDUP = {"px4": 2.0, "ardupilot": 4.0}

# the two autopilots fly one after the other, with the SITL team flights (tests/real_sitl.HEAVY_SITL_GROUP)
pytestmark = pytest.mark.xdist_group(HEAVY_SITL_GROUP)


def _simulator_stall(tlog: Path, speedup: float) -> Gap | None:
    """The longest stall of the SITL process, measured on its own clock in the .tlog."""
    log = mavutil.mavlink_connection(str(tlog))
    recv, boot = [], []
    while (msg := log.recv_match(type="LOCAL_POSITION_NED")) is not None:
        recv.append(msg._timestamp)
        boot.append(msg.time_boot_ms / 1000.0)
    log.close()
    return simulator_lag_gap(recv, boot, speedup=speedup)


def _blame_the_simulator(what: str, gap: Gap | None, needs_s: float) -> None:
    """A miss that the simulator's own stall explains is a machine stall: flown again."""
    if gap is not None and gap.duration_s >= needs_s:
        raise MachineStalled(f"{what}: {gap.describe()}; a miss like this needs {needs_s * 1000:.0f} ms", gap)


@pytest.mark.slow
# three reruns, each only for a stall measured on the simulator's own clock: PX4 SIH at speed-up 2 fell behind
# by 0.5-1.5 s in one piece in all three attempts of ci30 (a machine 23 % slower than the run before)
@pytest.mark.flaky(reruns=3, only_rerun=["MachineStalled"])
@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_a_ten_minute_wide_area_plan_tracks_within_a_metre_with_the_default_options(flavor: str, tmp_path: Path) -> None:
    require_sitl(flavor)
    sitl = real_sitl.start(flavor, SITL_DIR, tmp_path / "sitl", speedup=SPEEDUP[flavor])  # type: ignore[arg-type]
    logs = tmp_path / "logs"
    try:
        with StallMeter() as meter:
            proc = subprocess.run(
                [str(GCS), "fly", str(PLAN), "--mission", str(MISSION), "--connect", sitl.gcs_url,
                 "--time-scale", f"{sitl.speedup:g}", "--ready-timeout", "240", "--log-dir", str(logs)],
                capture_output=True, text=True, timeout=1800,
            )
    finally:
        sitl.stop()
    (summary_path,) = logs.glob("*.summary.json")
    summary = json.loads(summary_path.read_text())
    speed = float(load_plan(PLAN).trajectory().speed(np.linspace(0.0, 600.0, 2001)).max())
    sim_gap = _simulator_stall(Path(summary["tlog_path"]), sitl.speedup)
    if summary["outcome"] == "tracking_exceeded":
        # ArduCopter at speed-up 4 on a loaded 2-core machine: a starved SITL falls seconds behind
        margin = float(summary["options"]["tracking_margin_m"])
        _blame_the_simulator(summary["message"], sim_gap, tracking_gap_s(margin, speed_m_s=speed, time_scale=sitl.speedup))
    assert summary["outcome"] == "completed", (summary["message"], proc.stderr[-2000:])
    assert proc.returncode == 0
    ff = summary["options"]["drag_ff"]
    assert ff["mode"] == "estimated" and ff["estimate"] is not None
    assert "ATTITUDE" in ff["estimate"]["source"]
    if flavor == "px4":  # SIH_KDV / SIH_MASS = 1 1/s
        assert ff["estimate"]["per_s"] == pytest.approx(1.0, abs=0.15)
    tr = summary["tracking"]
    assert tr["samples"] > 1000
    for what, value, bound in (("cross-track p95", tr["path_p95_m"], CROSS_P95_M), ("on-time p95", tr["p95_m"], ONTIME_P95_M)):
        needs_s = tracking_gap_s(bound, speed_m_s=speed, time_scale=sitl.speedup)
        if value > bound:
            _blame_the_simulator(f"{flavor} {what} {value:.2f} m above {bound} m", sim_gap, needs_s)
        meter.check_timing(f"{flavor} {what} (m)", value, at_most=bound, detail=tr, explain_s=needs_s)

