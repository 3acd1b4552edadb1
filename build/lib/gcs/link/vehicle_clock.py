"""The flight clock on the vehicle's own time: plans are paced by the vehicle's ``time_boot_ms``.

A simulator run at a speed-up falls behind its nominal speed on a loaded machine (ArduCopter
SITL at ``--speedup 4``: 2.5 vehicle seconds lost within 3 wall seconds, measured), and a plan
played on the ground station's wall clock then runs ahead of the vehicle: it ends on its path
but 13-21 m behind the plan in time. :class:`VehicleClock` is the clock plans are played on
instead (docs/architecture.md#the-link-to-a-vehicle, the flight clock):

- its unit is the wall-equivalent second (vehicle seconds divided by ``time_scale``), so a
  source keeps mapping ``elapsed_s * time_scale`` to plan time and, on a real vehicle
  (time scale 1, a boot clock that runs in real time), it agrees with ``time.monotonic()``;
- it advances with the newest ``time_boot_ms`` of LOCAL_POSITION_NED, GLOBAL_POSITION_INT and
  ATTITUDE (a telemetry subscriber, :meth:`on_state`), extrapolated at the time scale from the
  report that brought it, and never goes back. A simulator that stalls while it still reports
  (a position report whose stamp has not advanced since the previous one of its kind) stops
  the clock within ``extrapolate_max_s`` vehicle seconds. While no report arrives at all, the
  ground station may be reading its socket late (a loaded machine: measured, 100 ms and more,
  then the backlog within a millisecond) or the vehicle may have stalled; holding the plan in
  the first case slows a vehicle that flies on (measured on ArduCopter SITL: 7 m behind, more
  than its speed limit lets it catch up), running it on in the second commands a stalled
  vehicle the plan ahead of its time. ``pending`` (the transport's ``pending()``: unread bytes
  wait) tells them apart: the clock goes on past ``extrapolate_max_s`` vehicle seconds only for
  as long as bytes have been seen waiting without a break (up to ``late_reader_max_s`` wall
  seconds), so a heartbeat caught unread for a millisecond while the position streams are
  silent moves it a millisecond, not the whole gap (the clock never goes back); the backlog,
  once read, brings it to the vehicle's time. Without ``pending`` it goes on for
  ``gap_extrapolate_s`` wall seconds;
- it falls back to wall time (continuously, without a jump) while the vehicle sends no usable
  boot time: before two increasing stamps have arrived, when the stamps are 0 (a vehicle that
  does not fill them), after a reboot (stamps going back) or a jump, and when the boot time
  has not advanced for ``silent_max_s`` wall seconds.

:meth:`at_report` gives the clock time at which a report was *measured* (its boot stamp on
the same clock), which the tracking watch and the flight's on-time statistics use: a
position is compared with the plan at the vehicle's own time.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Literal

from gcs.link.telemetry import VehicleState

ClockSource = Literal["wall", "vehicle"]
REBOOT_BACK_S = 1.0  # a boot stamp this many vehicle seconds older than the newest: a reboot
JUMP_SLACK_S = 5.0  # vehicle seconds a stamp may run ahead of what the wall time since the last one allows


class VehicleClock:
    """Wall-equivalent seconds that advance with the vehicle's ``time_boot_ms`` (see the module).

    ``now()`` may be called from any thread; ``on_state`` is a
    :meth:`gcs.link.Telemetry.subscribe` callback (the link's reader thread).
    """

    def __init__(
        self,
        *,
        time_scale: float = 1.0,
        extrapolate_max_s: float = 0.25,
        gap_extrapolate_s: float = 0.3,
        late_reader_max_s: float = 1.0,
        silent_max_s: float = 5.0,
        pending: Callable[[], bool] | None = None,
        wall: Callable[[], float] = time.monotonic,
    ) -> None:
        for name, value in (("time_scale", time_scale), ("extrapolate_max_s", extrapolate_max_s),
                            ("gap_extrapolate_s", gap_extrapolate_s), ("late_reader_max_s", late_reader_max_s),
                            ("silent_max_s", silent_max_s)):
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        self.time_scale = float(time_scale)
        self.extrapolate_max_s = float(extrapolate_max_s)  # vehicle seconds, once a report came frozen
        self.gap_extrapolate_s = float(gap_extrapolate_s)  # wall seconds, while no report comes
        self.late_reader_max_s = float(late_reader_max_s)  # wall seconds, while unread bytes wait
        self._pending = pending
        self.silent_max_s = float(silent_max_s)  # wall seconds
        self._wall = wall
        self._lock = threading.Lock()
        start = wall()
        self._mode: ClockSource = "wall"
        self._wall_offset = 0.0  # in wall mode: value = wall + _wall_offset
        self._offset = 0.0  # in vehicle mode: value = boot_s / time_scale + _offset
        self._boot_s: float | None = None  # the newest boot stamp (vehicle seconds)
        self._advanced_at = start  # wall time of the report that brought it
        self._frozen = False  # a report of the same kind came since with a stamp that had not advanced
        self._stream_boot: dict[str, float] = {}  # the latest stamp of each kind of report
        self._seen: dict[str, tuple[int, float]] = {}  # on_state: the latest (stamp, receipt) of each kind
        self._last = -math.inf  # the latest value returned (the clock never goes back)
        self._pending_since: float | None = None  # wall time unread bytes were first seen waiting, without a break
        self.fallbacks = 0  # times the clock went back to wall time after running on the vehicle's
        self.why_wall = "no boot time from the vehicle yet"

    # reading -------------------------------------------------------------------------
    @property
    def source(self) -> ClockSource:
        """"vehicle" while the clock follows the vehicle's boot time, else "wall"."""
        with self._lock:
            self._check_silence(self._wall())
            return self._mode

    def now(self) -> float:
        """The clock now (monotonic, wall-equivalent seconds)."""
        with self._lock:
            return self._now(self._wall())

    def __call__(self) -> float:
        return self.now()

    def at_report(self, boot_ms: int | None, receive_s: float) -> float:
        """The clock time at which a report stamped ``boot_ms`` (received at ``receive_s``,
        ``time.monotonic()``) was measured; without a usable stamp, the clock at its receipt."""
        with self._lock:
            if self._mode == "vehicle" and self._boot_s is not None:
                if boot_ms is not None and boot_ms > 0 and boot_ms / 1000.0 >= self._boot_s - REBOOT_BACK_S:
                    return boot_ms / 1000.0 / self.time_scale + self._offset
                return self._vehicle_estimate(receive_s)
            return receive_s + self._wall_offset

    # feeding -------------------------------------------------------------------------
    def on_state(self, state: VehicleState) -> None:
        """Telemetry subscriber: each new LOCAL_POSITION_NED, GLOBAL_POSITION_INT and ATTITUDE stamp."""
        for kind, boot_ms, receive_s in (("local", state.position_boot_ms, state.position_time_s),
                                         ("global", state.global_boot_ms, state.global_time_s),
                                         ("attitude", state.attitude_boot_ms, None)):
            if boot_ms is None:
                continue
            seen = self._seen.get(kind)
            if receive_s is None:  # ATTITUDE has no receipt stamp: a new stamp is a new report
                if seen is not None and seen[0] == boot_ms:
                    continue
                receive_s = self._wall()
            elif seen is not None and seen[1] == receive_s:
                continue  # the same report (the state changed for another message)
            self._seen[kind] = (boot_ms, receive_s)
            self.report(boot_ms, receive_s, kind=kind)

    def report(self, boot_ms: int, receive_s: float, *, kind: str = "") -> None:
        """One report stamped ``boot_ms`` (the vehicle's milliseconds) received at ``receive_s``
        (``time.monotonic()``); ``kind`` names its message, for the frozen-stamp check."""
        with self._lock:
            boot_s = boot_ms / 1000.0
            last_of_kind = self._stream_boot.get(kind)
            self._stream_boot[kind] = boot_s
            if boot_ms <= 0:
                if self._mode == "vehicle":
                    self._to_wall(receive_s, "the vehicle's boot time is 0")
                return
            prev = self._boot_s
            if prev is None:
                self._boot_s, self._advanced_at, self._frozen = boot_s, receive_s, False
                return
            if boot_s < prev - REBOOT_BACK_S:
                if self._mode == "vehicle":
                    self._to_wall(receive_s, f"the vehicle's boot time went back {prev - boot_s:.1f} s (a reboot)")
                self._boot_s, self._advanced_at, self._frozen = boot_s, receive_s, False
                return
            if boot_s <= prev:
                # a report of a kind whose stamp has not moved: the simulator has stalled (a report a
                # little older than the newest of another kind, e.g. ATTITUDE after a position, is not)
                if last_of_kind is not None and boot_s <= last_of_kind:
                    self._frozen = True
                return
            allowed = (max(0.0, receive_s - self._advanced_at) * self.time_scale) * 2.0 + JUMP_SLACK_S
            if self._mode == "vehicle" and boot_s - prev > allowed:
                self._to_wall(receive_s, f"the vehicle's boot time jumped {boot_s - prev:.1f} s")
            if self._mode == "wall":
                # enter (again) without a jump: the clock goes on from where it is
                here = max(self._last, receive_s + self._wall_offset)
                self._offset = here - boot_s / self.time_scale
                self._mode = "vehicle"
                self.why_wall = ""
            self._boot_s, self._advanced_at, self._frozen = boot_s, receive_s, False
            self._pending_since = None

    # internals (under the lock) --------------------------------------------------------
    def _vehicle_estimate(self, wall_s: float, late_s: float = 0.0) -> float:
        """The clock at ``wall_s`` from the newest report; ``late_s``: how long unread bytes have waited."""
        assert self._boot_s is not None
        short = self.extrapolate_max_s / self.time_scale
        gap = max(0.0, wall_s - self._advanced_at)
        if self._frozen or gap <= short:
            cap = short
        elif self._pending is None:
            cap = self.gap_extrapolate_s
        else:  # unread bytes for late_s: the ground station reads late, the vehicle flies on meanwhile
            cap = min(self.late_reader_max_s, short + late_s)
        ahead = min(gap, cap)
        return self._boot_s / self.time_scale + self._offset + ahead

    def _check_silence(self, wall_s: float) -> None:
        if self._mode == "vehicle" and wall_s - self._advanced_at > self.silent_max_s:
            self._to_wall(self._advanced_at + self.silent_max_s,
                          f"the vehicle's boot time did not advance for {self.silent_max_s:g} s")

    def _to_wall(self, wall_s: float, why: str) -> None:
        """Go on at wall rate from the value the clock has at ``wall_s`` (continuous)."""
        here = max(self._last, self._vehicle_estimate(wall_s)) if self._mode == "vehicle" else self._last
        self._wall_offset = here - wall_s
        self._mode = "wall"
        self.fallbacks += 1
        self.why_wall = why

    def _late_s(self, wall_s: float) -> float:
        """Wall seconds unread bytes have waited without a break (0 when none wait now). The transport
        is asked only in a gap past the stall hold: a select() on every read of the clock lets other
        threads take the interpreter lock from the setpoint stream's loop."""
        if self._pending is None or self._boot_s is None or self._frozen \
                or wall_s - self._advanced_at <= self.extrapolate_max_s / self.time_scale or not self._pending():
            self._pending_since = None
            return 0.0
        if self._pending_since is None:
            self._pending_since = wall_s
        return wall_s - self._pending_since

    def _now(self, wall_s: float) -> float:
        self._check_silence(wall_s)
        est = self._vehicle_estimate(wall_s, self._late_s(wall_s)) if self._mode == "vehicle" \
            else wall_s + self._wall_offset
        self._last = max(self._last, est)
        return self._last
