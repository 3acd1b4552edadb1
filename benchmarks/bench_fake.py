"""Fake autopilot throughput and fidelity: does it keep its time scale, and at what cost?

Run from the repository root::

    .venv/bin/python -m benchmarks.bench_fake [--seconds 4] [--scales 1,5,10,20] [--flavor px4]

For each time scale, starts ``python -m sitl_fixtures`` in its own process on
127.0.0.1 (as a real autopilot would be), connects a pymavlink GCS, measures
COMMAND_LONG -> COMMAND_ACK round trips (REQUEST_MESSAGE, 50 samples), then
flies OFFBOARD (PX4) / GUIDED (ArduPilot) along a 20 m circle at 5 m/s of
simulated time, streaming position + velocity + acceleration setpoints at
50 Hz wall, and prints one table row per scale:

- achieved time scale: simulated seconds (LOCAL_POSITION_NED time_boot_ms)
  per wall second, against the requested one;
- LOCAL_POSITION_NED rate received (Hz, wall);
- tracking error on the wire: RMS and max distance between the reported
  position and the circle at the reported time, after an 8 s (sim) settle
  (the GCS extrapolates the fake's clock from its last report; at high
  scales each 50 Hz wall setpoint covers scale / 50 s of simulated time, so
  the error grows with the scale: that is the link, not the controller);
- the fake process's CPU use (utime + stime from /proc, % of one core);
- command round trip: median and p99 (ms).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import socket
import subprocess
import sys
import time

import numpy as np
from pymavlink import mavutil

mavlink = mavutil.mavlink
RADIUS_M, OMEGA_RAD_S, ALT_M = 20.0, 0.25, 5.0


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _circle(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    c, s = math.cos(OMEGA_RAD_S * t), math.sin(OMEGA_RAD_S * t)
    pos = np.array([RADIUS_M * c - RADIUS_M, RADIUS_M * s, -ALT_M])
    vel = np.array([-RADIUS_M * OMEGA_RAD_S * s, RADIUS_M * OMEGA_RAD_S * c, 0.0])
    acc = np.array([-RADIUS_M * OMEGA_RAD_S**2 * c, -RADIUS_M * OMEGA_RAD_S**2 * s, 0.0])
    return pos, vel, acc


def _ack(conn, command: int, timeout_s: float = 2.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        m = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=end - time.monotonic())
        if m is not None and m.command == command:
            return m
    return None


def _command(conn, command: int, *params: float) -> int | None:
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(1, 1, command, 0, *p)
    ack = _ack(conn, command)
    return None if ack is None else ack.result


def run_one(flavor: str, scale: float, seconds: float) -> dict[str, float]:
    port = _free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl_fixtures", "--flavor", flavor, "--listen",
         f"udpin:127.0.0.1:{port}", "--time-scale", str(scale), "--ready-after", "0",
         # ArduCopter streams only what is asked for: configure its position stream at 10 Hz.
         *(["--param", "MAV1_POSITION=10"] if flavor == "ardupilot" else [])],
        stdout=subprocess.PIPE, text=True)
    try:
        proc.stdout.readline()
        conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255)
        conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        conn.recv_match(type="HEARTBEAT", blocking=True, timeout=3)
        rtts = []
        for _ in range(50):
            t0 = time.perf_counter()
            _command(conn, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
            rtts.append(time.perf_counter() - t0)
        mask = 0b100000000000  # position, velocity, acceleration, yaw

        def send(t: float) -> None:
            pos, vel, acc = _circle(t)
            conn.mav.set_position_target_local_ned_send(
                0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, mask, *pos, *vel, *acc,
                math.atan2(vel[1], vel[0]), 0.0)

        custom = {"px4": (6, 0), "ardupilot": (4, 0)}[flavor]
        if flavor == "px4":
            for _ in range(20):
                send(0.0)
                time.sleep(0.02)
            _command(conn, mavlink.MAV_CMD_DO_SET_MODE, 1, *custom)
            _command(conn, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        else:
            _command(conn, mavlink.MAV_CMD_DO_SET_MODE, 1, *custom)
            _command(conn, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            _command(conn, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, ALT_M)
        samples: list[tuple[float, float, np.ndarray]] = []  # (wall, sim, position)
        latest_sim, latest_wall = 0.0, time.monotonic()
        mode_names = {6 << 16: "OFFBOARD", (4 << 16) | (3 << 24): "HOLD", 4: "GUIDED", 5: "LOITER"}
        final_mode = "?"
        cpu0, wall0 = _cpu_s(proc.pid), time.monotonic()
        while time.monotonic() - wall0 < seconds:
            # The fake's clock now, extrapolated from its last report.
            send(latest_sim + (time.monotonic() - latest_wall) * scale)
            tick = time.monotonic() + 0.02
            while time.monotonic() < tick:
                m = conn.recv_match(type=["LOCAL_POSITION_NED", "HEARTBEAT"], blocking=True,
                                    timeout=max(tick - time.monotonic(), 0.0))
                if m is not None and m.get_type() == "HEARTBEAT":
                    final_mode = mode_names.get(m.custom_mode, str(m.custom_mode))
                elif m is not None:
                    latest_sim, latest_wall = m.time_boot_ms / 1000.0, time.monotonic()
                    samples.append((time.monotonic(), latest_sim, np.array([m.x, m.y, m.z])))
        wall = time.monotonic() - wall0
        cpu = _cpu_s(proc.pid) - cpu0
        conn.close()
    finally:
        proc.terminate()
        proc.wait(timeout=5)
    walls = np.array([s[0] for s in samples])
    sims = np.array([s[1] for s in samples])
    start_sim = sims[0]
    settled = sims > start_sim + 8.0
    errors = np.array([np.linalg.norm(p - _circle(t)[0]) for (_, t, p) in samples])[settled]
    achieved = (sims[-1] - sims[0]) / (walls[-1] - walls[0])
    return {
        "achieved": achieved,
        "rate_hz": len(samples) / wall,
        "rms_m": float(np.sqrt(np.mean(errors**2))) if errors.size else math.nan,
        "max_m": float(errors.max()) if errors.size else math.nan,
        "cpu_pct": 100.0 * cpu / wall,
        "rtt_med_ms": 1000.0 * float(np.median(rtts)),
        "rtt_p99_ms": 1000.0 * float(np.percentile(rtts, 99)),
        "mode": final_mode,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=4.0, help="wall seconds of flight per scale")
    parser.add_argument("--scales", default="1,5,10,20")
    parser.add_argument("--flavor", choices=["px4", "ardupilot"], default="px4")
    args = parser.parse_args(argv)
    scales = [float(s) for s in args.scales.split(",")]
    print(f"# fake autopilot benchmark: flavour {args.flavor}, {args.seconds:g} s per scale, "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} cpus, "
          f"load {os.getloadavg()[0]:.2f}")
    print("| time scale | achieved | LOCAL_POSITION_NED Hz | track RMS m | track max m "
          "| fake CPU % | cmd RTT median ms | cmd RTT p99 ms | mode at end |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for scale in scales:
        r = run_one(args.flavor, scale, max(args.seconds, 8.0 / scale + 3.0))
        print(f"| {scale:g} | {r['achieved']:.2f} | {r['rate_hz']:.1f} | {r['rms_m']:.3f} "
              f"| {r['max_m']:.3f} | {r['cpu_pct']:.1f} | {r['rtt_med_ms']:.2f} | {r['rtt_p99_ms']:.2f} "
              f"| {r['mode']} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
