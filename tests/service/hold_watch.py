"""Watch a real autopilot after its ground station died: our own passive pymavlink
connection on the GCS port (it sends nothing, so it cannot stand in for the dead service
or feed a GCS failsafe), and the figures that say "holding" rather than "drifting".

Also: the service's vehicle processes (its spawn-context children) and when they die.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link import flavor_from_autopilot, is_armed


@dataclass
class Sample:
    t: float  # time.monotonic()
    north: float
    east: float
    down: float
    v_north: float
    v_east: float

    @property
    def speed_h(self) -> float:
        return math.hypot(self.v_north, self.v_east)


@dataclass
class Watch:
    """What one autopilot did after ``t0`` (the kill): its modes and its local position."""

    t0: float
    modes: list[tuple[float, str, bool]] = field(default_factory=list)  # (t, mode, armed)
    samples: list[Sample] = field(default_factory=list)

    def mode_changes(self) -> str:
        """``"OFFBOARD@0.00 -> AUTO.LOITER@1.12"``: each mode seen, from when (s after the kill)."""
        seen: list[str] = []
        last = None
        for t, mode, armed in self.modes:
            if (mode, armed) != last:
                seen.append(f"{mode}{'' if armed else '(disarmed)'}@{t - self.t0:.2f}")
                last = (mode, armed)
        return " -> ".join(seen)


def watch_autopilot(port: int, *, t0: float, duration_s: float) -> Watch:
    """Listen on 127.0.0.1:``port`` (the GCS port the autopilot sends to) until ``t0 +
    duration_s``: HEARTBEAT and LOCAL_POSITION_NED of the autopilot (component 1), parsed with
    pymavlink's MAVLink codec. Sends nothing; closes the port before returning."""
    out = Watch(t0=t0)
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", port))
        sock.settimeout(0.1)
        while time.monotonic() < t0 + duration_s:
            try:
                data, _ = sock.recvfrom(65535)
            except TimeoutError:
                continue
            now = time.monotonic()
            for msg in mav.parse_buffer(data) or []:
                if msg.get_srcComponent() != 1:
                    continue
                if msg.get_type() == "HEARTBEAT":
                    flavor = flavor_from_autopilot(int(msg.autopilot))
                    if flavor is not None:
                        out.modes.append((now, flavor.decode_mode(int(msg.custom_mode)),
                                          is_armed(int(msg.base_mode))))
                elif msg.get_type() == "LOCAL_POSITION_NED":
                    out.samples.append(Sample(now, float(msg.x), float(msg.y), float(msg.z),
                                              float(msg.vx), float(msg.vy)))
    return out


@dataclass(frozen=True)
class HoldFigures:
    """``hold_mode_after_s``: kill -> first heartbeat in a hold mode; ``settled_after_s``:
    kill -> the horizontal speed stays under the threshold to the end of the watch;
    then, over ``window_s``: the largest horizontal speed, horizontal and vertical drift."""

    hold_mode_after_s: float | None
    settled_after_s: float | None
    window_s: float
    max_speed_m_s: float
    drift_h_m: float
    drift_v_m: float
    final_mode: str | None
    armed: bool
    altitude_m: float
    modes: str

    def row(self, label: str) -> str:
        def f(v: float | None) -> str:
            return "-" if v is None else f"{v:.2f}"
        return (f"{label:<22} {f(self.hold_mode_after_s):>8} {f(self.settled_after_s):>8} {self.window_s:>6.1f} "
                f"{self.max_speed_m_s:>7.3f} {self.drift_h_m:>7.3f} {self.drift_v_m:>7.3f} "
                f"{self.final_mode or '-':>12} {self.altitude_m:>6.1f}")


HEADER = (f"{'autopilot / backend':<22} {'hold s':>8} {'settle s':>8} {'win s':>6} "
          f"{'vmax':>7} {'drift_h':>7} {'drift_v':>7} {'mode':>12} {'alt m':>6}")


def hold_figures(watch: Watch, *, hold_modes: set[str], settle_speed_m_s: float) -> HoldFigures:
    """The figures of ``watch`` (see :class:`HoldFigures`); raises AssertionError when the
    watch saw no heartbeat or no position at all (a silent autopilot is not holding)."""
    assert watch.modes, "no HEARTBEAT from the autopilot after the kill"
    assert watch.samples, "no LOCAL_POSITION_NED from the autopilot after the kill"
    hold_at = next((t for t, mode, _ in watch.modes if mode in hold_modes), None)
    settled_at: float | None = None
    for s in reversed(watch.samples):
        if s.speed_h >= settle_speed_m_s:
            break
        settled_at = s.t
    window = [s for s in watch.samples if settled_at is not None and s.t >= settled_at]
    if not window:
        window = watch.samples[-1:]
    first = window[0]
    drift_h = max(math.hypot(s.north - first.north, s.east - first.east) for s in window)
    drift_v = max(abs(s.down - first.down) for s in window)
    _, final_mode, armed = watch.modes[-1]
    return HoldFigures(
        hold_mode_after_s=None if hold_at is None else hold_at - watch.t0,
        settled_after_s=None if settled_at is None else settled_at - watch.t0,
        window_s=window[-1].t - window[0].t, max_speed_m_s=max(s.speed_h for s in window),
        drift_h_m=drift_h, drift_v_m=drift_v, final_mode=final_mode, armed=armed,
        altitude_m=-window[-1].down, modes=watch.mode_changes(),
    )


# the service's vehicle processes ------------------------------------------------------
def vehicle_pids(service_pid: int) -> list[int]:
    """The service's own processes (vehicles, planners): the children of its forkserver."""
    pids: list[int] = []
    for child in _children(service_pid):
        if "multiprocessing.forkserver" in _cmdline(child):
            pids.extend(_children(child))
    return sorted(set(pids))


def _children(pid: int) -> list[int]:
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        out.extend(int(c) for c in (task / "children").read_text().split())
    return out


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def is_dead(pid: int) -> bool:
    """Gone, or a zombie waiting for its new parent to reap it."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat.rsplit(")", 1)[1].split()[0] in ("Z", "X")


class DeathClock:
    """Started just before a kill: polls ``pids`` every millisecond and keeps when each died."""

    def __init__(self, pids: list[int], *, timeout_s: float = 5.0) -> None:
        self.pids = pids
        self.died_after_s: dict[int, float] = {}
        self._timeout_s = timeout_s
        self.t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="death-clock", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while time.monotonic() < self.t0 + self._timeout_s and len(self.died_after_s) < len(self.pids):
            for pid in self.pids:
                if pid not in self.died_after_s and is_dead(pid):
                    self.died_after_s[pid] = time.monotonic() - self.t0
            time.sleep(0.001)

    def join(self) -> dict[int, float]:
        self._thread.join()
        return dict(self.died_after_s)
