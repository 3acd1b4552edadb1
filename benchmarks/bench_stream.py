"""Setpoint stream timing: does the streamer hold its rate? (gcs.link.streamer)

Run from the repository root::

    .venv/bin/python -m benchmarks.bench_stream [--seconds 60] [--rate 20] [--flavor px4] [--fake process|thread]

Streams SET_POSITION_TARGET_LOCAL_NED at ``--rate`` Hz for ``--seconds`` to a
FakeAutopilot on 127.0.0.1 (time scale 1; by default in its own process, as a
real autopilot is, ``--fake thread`` runs it in this process and so shares
the GIL with the streamer), through a timestamping UDP relay,
and prints a table of the intervals between consecutive setpoints, as sent
(streamer clock) and as received on the loopback socket: median, p99, max,
p99 jitter (|interval - period|), plus the drift of the last send against
its absolute deadline and the count of skipped (overrun) ticks.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import platform
import re
import select
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator

import numpy as np

from gcs.link import (
    ConstantSource,
    SetpointEncoder,
    SetpointStreamer,
    UdpOutTransport,
    VehicleLink,
    hold_setpoint,
)
from sitl_fixtures import FakeAutopilot

SETPOINT_MSG_IDS = {84, 86}  # SET_POSITION_TARGET_LOCAL_NED, _GLOBAL_INT


class TimestampingRelay:
    """GCS <-> relay <-> fake on loopback; stamps every setpoint datagram on arrival."""

    def __init__(self, fake_port: int) -> None:
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", 0))
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.bind(("127.0.0.1", 0))
        self.fake_addr = ("127.0.0.1", fake_port)
        self.gcs_addr: tuple[str, int] | None = None
        self.arrivals: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    @property
    def port(self) -> int:
        return self.front.getsockname()[1]

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.front.close()
        self.back.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self.front, self.back], [], [], 0.05)
            for sock in ready:
                data, addr = sock.recvfrom(65535)
                if sock is self.front:
                    now = time.monotonic()
                    self.gcs_addr = addr
                    if len(data) > 9 and data[0] == 0xFD and int.from_bytes(data[7:10], "little") in SETPOINT_MSG_IDS:
                        self.arrivals.append(now)
                    self.back.sendto(data, self.fake_addr)
                elif self.gcs_addr is not None:
                    self.front.sendto(data, self.gcs_addr)


@contextlib.contextmanager
def fake_autopilot(flavor: str, mode: str) -> Iterator[int]:
    """A fake autopilot on 127.0.0.1; yields its UDP port."""
    if mode == "thread":
        with FakeAutopilot(flavor=flavor, listen="udpin:127.0.0.1:0", time_scale=1.0, seed=0,
                           ready_after_s=2.0) as fake:
            yield fake.address[1]
        return
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl_fixtures", "--flavor", flavor, "--listen", "udpin:127.0.0.1:0",
         "--ready-after", "2"],
        stdout=subprocess.PIPE, text=True,
    )
    try:
        line = proc.stdout.readline() if proc.stdout else ""
        match = re.search(r"udpin:127\.0\.0\.1:(\d+)", line)
        if match is None:
            raise RuntimeError(f"fake autopilot did not announce its port, printed {line!r}")
        yield int(match.group(1))
    finally:
        proc.terminate()
        proc.wait(5.0)


def interval_stats(times_s: list[float], period_s: float) -> dict[str, float]:
    intervals = np.diff(np.asarray(times_s, dtype=float)) * 1e3
    jitter = np.abs(intervals - period_s * 1e3)
    return {
        "n": float(intervals.size),
        "median": float(np.median(intervals)),
        "p99": float(np.percentile(intervals, 99)),
        "max": float(intervals.max()),
        "jitter_p99": float(np.percentile(jitter, 99)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="streaming time (default 60)")
    parser.add_argument("--rate", type=float, default=20.0, help="setpoint rate, Hz (default 20)")
    parser.add_argument("--flavor", choices=["px4", "ardupilot"], default="px4")
    parser.add_argument("--fake", choices=["process", "thread"], default="process",
                        help="run the fake in its own process (default) or in this one")
    args = parser.parse_args()
    period = 1.0 / args.rate

    with fake_autopilot(args.flavor, args.fake) as fake_port:
        relay = TimestampingRelay(fake_port)
        relay.start()
        link = VehicleLink(UdpOutTransport("127.0.0.1", relay.port))
        link.start()
        link.wait_heartbeat(timeout_s=5.0)
        streamer = SetpointStreamer(link, SetpointEncoder(link.mav), rate_hz=args.rate, record_send_times=True)
        source = ConstantSource(hold_setpoint(np.array([0.0, 0.0, -10.0]), yaw_rad=0.0))
        streamer.start(source, expected_modes=None)  # PX4 keeps a stream alive before OFFBOARD
        t_start = streamer.source_t0
        time.sleep(args.seconds)
        stop = streamer.stop()
        time.sleep(0.2)
        link.close()
        relay.stop()

    sent = streamer.send_times_s or []
    last_deadline = t_start + (len(sent) - 1 + streamer.overruns) * period
    rows = [("sent (streamer clock)", interval_stats(sent, period)),
            ("received on loopback", interval_stats(relay.arrivals, period))]
    print(f"# bench_stream: {args.seconds:.0f} s at {args.rate:g} Hz to a {args.flavor} fake on 127.0.0.1 ({args.fake})")
    print(f"# {platform.python_implementation()} {platform.python_version()}, {os.cpu_count()} CPUs, {platform.machine()}")
    print(f"# stream stop: {stop.reason}; setpoints sent {len(sent)}, received {len(relay.arrivals)}, "
          f"overruns (skipped ticks) {streamer.overruns}")
    print(f"# drift of the last send against its absolute deadline: {(sent[-1] - last_deadline) * 1e3:+.3f} ms")
    print()
    print("| where | intervals | median ms | p99 ms | max ms | p99 jitter ms |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    for name, st in rows:
        print(f"| {name} | {st['n']:.0f} | {st['median']:.3f} | {st['p99']:.3f} | {st['max']:.3f} | {st['jitter_p99']:.3f} |")
    ok = all(st["jitter_p99"] < 5.0 for _, st in rows)
    print()
    print(f"target p99 jitter < 5 ms: {'met' if ok else 'NOT met'}")


if __name__ == "__main__":
    main()
