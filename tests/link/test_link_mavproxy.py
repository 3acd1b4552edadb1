"""MAVProxy as a router between the fake autopilot and the ground station (a real third-party GCS).

``mavproxy.py --master=udpout:127.0.0.1:FAKE --out=udpin:127.0.0.1:OUT --non-interactive``
runs as a subprocess; it must see the vehicle's heartbeat, and the ground station
then flies the plan through MAVProxy's forwarded port.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from link_support import ALTITUDE_M, TRACKING_RATE_HZ, TRACKING_TIME_SCALE, plan_speed_max_m_s

from gcs.flight import fly_plan
from sitl_fixtures.stalls import StallMeter, tracking_gap_s


def _mavproxy() -> str | None:
    local = Path(sys.executable).with_name("mavproxy.py")
    return str(local) if local.exists() else shutil.which("mavproxy.py")


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _wait_for_text(path: Path, text: str, proc: subprocess.Popen, timeout_s: float) -> str:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        out = path.read_text(errors="replace") if path.exists() else ""
        if text in out:
            return out
        if proc.poll() is not None:
            pytest.fail(f"MAVProxy exited with {proc.returncode}:\n{out}")
        time.sleep(0.1)
    pytest.fail(f"MAVProxy did not print {text!r} within {timeout_s} s:\n{path.read_text(errors='replace')}")


@pytest.mark.slow
@pytest.mark.flaky(reruns=2, only_rerun=["MachineStalled"])
def test_flight_through_mavproxy_router(make_fake, make_link, trajectory, tmp_path):
    exe = _mavproxy()
    if exe is None:
        pytest.skip("mavproxy.py not installed (pip install -e '.[dev]' installs MAVProxy)")
    # the tracking tests' time scale: MAVProxy, a Python router on a loaded machine, adds a few tens of
    # ms each way, which time scale 12 turned into 2 m of on-time error (its path error 0.02 m)
    fake = make_fake("px4", time_scale=TRACKING_TIME_SCALE)
    out_port = _free_udp_port()
    log = tmp_path / "mavproxy.out"
    with log.open("w") as stdout:
        proc = subprocess.Popen(
            [sys.executable, exe, f"--master=udpout:127.0.0.1:{fake.address[1]}",
             f"--out=udpin:127.0.0.1:{out_port}", "--non-interactive",
             f"--state-basedir={tmp_path}", f"--logfile={tmp_path / 'mavproxy.tlog'}"],
            stdout=stdout, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=tmp_path,
        )
    try:
        _wait_for_text(log, "Detected vehicle 1:1", proc, timeout_s=30.0)  # MAVProxy saw the heartbeat
        _wait_for_text(log, "online system 1", proc, timeout_s=10.0)
        link = make_link(f"udpout:127.0.0.1:{out_port}")
        with StallMeter() as meter:
            report = fly_plan(link, trajectory, altitude_m=ALTITUDE_M, rate_hz=TRACKING_RATE_HZ,
                              time_scale=TRACKING_TIME_SCALE)
        assert report.outcome == "completed", (report.message, report.events)
        print(f"through MAVProxy: on-time p95 {report.tracking.p95_m:.2f} m, path p95 {report.tracking.path_p95_m:.2f} m")
        # a miss that a measured gap explains is flown again (test_link_flight)
        meter.check_timing("tracking p95 (m)", report.tracking.p95_m, below=2.0, detail=report.tracking,
                           explain_s=tracking_gap_s(2.0, speed_m_s=plan_speed_max_m_s(trajectory),
                                                    time_scale=TRACKING_TIME_SCALE))
        assert fake.state.mode == "HOLD" and fake.state.armed
        assert (tmp_path / "mavproxy.tlog").stat().st_size > 0  # MAVProxy logged the traffic it routed
    finally:
        proc.terminate()
        try:
            proc.wait(10.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5.0)
