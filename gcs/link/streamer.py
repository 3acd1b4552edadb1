"""The setpoint streamer: a dedicated thread sending position targets at a fixed rate.

Scheduling is drift-free: tick ``k`` is due at ``t0 + k / rate_hz`` on
``time.monotonic()``, so a late tick never delays the ones after it; ticks
missed by more than a period are skipped (counted in ``overruns``, and told to
``on_overrun``), never sent in a burst. Before every send the streamer reads the latest heartbeat:
if the link is lost, or the vehicle's mode is not one of ``expected_modes``
(the pilot or a failsafe took over), it sends nothing more and stops with a
:class:`StreamStop` saying why (docs/architecture.md#the-link-to-a-vehicle; PX4 also
needs this stream above 2 Hz to stay in OFFBOARD).

A *source* maps elapsed clock seconds since it was installed to a one-row
:class:`Setpoints` and a ``finished`` flag; :class:`PlanSource` plays a BP at
``time_scale`` plan seconds per clock second and then holds its last point. The clock is
``time.monotonic()`` unless the streamer is given another: a flight gives it a
:class:`gcs.link.VehicleClock`, so the plan is played on the vehicle's own time (a simulator
that lags behind its speed-up is commanded the plan at its own pace); ticks stay on
``time.monotonic()``. :meth:`SetpointStreamer.switch_at` installs a source at a given instant
of that clock (a team's common start), its time counted from the instant, not from the tick.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal, Protocol

import numpy as np

from gcs.link.connection import VehicleLink
from gcs.link.errors import LinkError
from gcs.link.playback import TimeWarp
from gcs.link.setpoints import SetpointEncoder, Setpoints, hold_setpoint, plan_setpoints

_log = logging.getLogger(__name__)

StopReason = Literal["finished", "mode_changed", "heartbeat_lost", "stopped", "error"]


class SetpointSource(Protocol):
    def __call__(self, elapsed_s: float) -> tuple[Setpoints, bool]: ...  # clock seconds since installed


class PlanSource:
    """The BP on the flight clock ``tau = elapsed_s * time_scale + lead_s``, warped by a
    :class:`~gcs.link.playback.TimeWarp` (ramps from and to a standstill, on the path: the
    plan's own, or ``ramps_s`` = ``(ramp_in_s, ramp_out_s)``, a team's common ones);
    after the end, a hold at its last point. ``drag_per_s`` (1/s, or a callable giving it
    at each tick, e.g. :meth:`gcs.link.drag.DragEstimator.per_s`) adds ``k v`` to the
    acceleration setpoint."""

    def __init__(
        self,
        trajectory: Any,
        *,
        altitude_m: float,
        time_scale: float = 1.0,
        ramp_accel_m_s2: float | None = 2.0,
        lead_s: float = 0.0,
        drag_per_s: float | Callable[[], float] = 0.0,
        ramps_s: tuple[float, float] | None = None,
    ) -> None:
        if not (math.isfinite(time_scale) and time_scale > 0):
            raise ValueError(f"time_scale must be a finite number > 0, got {time_scale}")
        if not (math.isfinite(lead_s) and lead_s >= 0):
            raise ValueError(f"lead_s must be a finite number >= 0, got {lead_s}")
        self.lead_s = float(lead_s)
        if callable(drag_per_s):
            self._drag: Callable[[], float] = drag_per_s
        else:
            if not (math.isfinite(drag_per_s) and drag_per_s >= 0):
                raise ValueError(f"drag_per_s must be a finite number >= 0, got {drag_per_s}")
            fixed = float(drag_per_s)
            self._drag = lambda: fixed
        self.trajectory = trajectory
        self.altitude_m = float(altitude_m)
        self.time_scale = float(time_scale)
        self.duration_s = float(trajectory.duration_s)
        # ramps_s: a team's common ramps (TimeWarp.common_ramps), else the plan's own
        self.warp = (TimeWarp.for_plan(trajectory, accel_m_s2=ramp_accel_m_s2) if ramps_s is None
                     else TimeWarp(self.duration_s, float(ramps_s[0]), float(ramps_s[1])))
        end = plan_setpoints(trajectory, np.array([self.duration_s]), altitude_m=altitude_m)
        self.final = hold_setpoint(end.position_ned_m[0], yaw_rad=float(end.yaw_rad[0]))

    @property
    def drag_per_s(self) -> float:
        """The drag fed forward now (1/s): the fixed value, or the estimator's latest."""
        return float(self._drag())

    @property
    def flight_duration_s(self) -> float:
        """Flight-clock seconds to play the plan (plan duration plus half the ramps)."""
        return self.warp.total_s

    def plan_time_s(self, elapsed_s: float) -> float:
        """Plan time t being flown ``elapsed_s`` clock seconds after the start."""
        return float(self.warp.evaluate(np.array([elapsed_s * self.time_scale]))[0][0])

    def __call__(self, elapsed_s: float) -> tuple[Setpoints, bool]:
        # lead_s (flight-clock seconds) commands the plan that far ahead of the clock the
        # tracking is judged on, cancelling the autopilot's systematic lag
        tau = elapsed_s * self.time_scale + self.lead_s
        if tau >= self.warp.total_s:
            return self.final, True
        t, rate, rate_dot = self.warp.evaluate(np.array([tau]))
        sp = plan_setpoints(self.trajectory, t, altitude_m=self.altitude_m, rate=rate, rate_dot_per_s=rate_dot)
        drag = self.drag_per_s
        if drag > 0 and math.isfinite(drag):
            # the airframe's linear drag (a = -k v) as acceleration feed-forward: the autopilot's
            # velocity integrator would otherwise carry it, and lag whenever the velocity turns
            sp = dataclasses.replace(sp, accel_ned_m_s2=sp.accel_ned_m_s2 + drag * sp.velocity_ned_m_s)
        return sp, False


class ConstantSource:
    """One fixed setpoint, forever (never finishes)."""

    def __init__(self, setpoint: Setpoints) -> None:
        self.setpoint = setpoint

    def __call__(self, elapsed_s: float) -> tuple[Setpoints, bool]:
        return self.setpoint, False


@dataclass(frozen=True)
class StreamStop:
    """Why the stream ended; ``mode`` is the vehicle's mode at that moment."""

    reason: StopReason
    detail: str
    mode: str
    sent: int


TickCallback = Callable[[float, Setpoints], None]
OverrunCallback = Callable[[int, float], None]  # (ticks skipped, seconds the tick ended past its successor's due time)


class SetpointStreamer:
    """Streams the current source at ``rate_hz`` until stopped or a check fails."""

    def __init__(
        self,
        link: VehicleLink,
        encoder: SetpointEncoder,
        *,
        rate_hz: float = 20.0,
        on_tick: TickCallback | None = None,
        on_overrun: OverrunCallback | None = None,
        record_send_times: bool = False,
        heartbeat_timeout_s: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not (math.isfinite(rate_hz) and 2.0 < rate_hz <= 200.0):
            raise ValueError(f"rate_hz must be in (2, 200] (PX4 leaves OFFBOARD below 2 Hz), got {rate_hz}")
        self._link = link
        self._encoder = encoder
        self.rate_hz = float(rate_hz)
        self._on_tick = on_tick
        self._on_overrun = on_overrun
        self.clock = clock
        self.heartbeat_timeout_s = link.heartbeat_timeout_s if heartbeat_timeout_s is None else heartbeat_timeout_s
        self._lock = threading.Lock()
        self._source: SetpointSource | None = None
        self._source_t0 = 0.0
        self._pending: tuple[SetpointSource, float, frozenset[str] | None] | None = None  # switch_at's
        self._expected: frozenset[str] | None = None
        self._stop_evt = threading.Event()
        self._finished_evt = threading.Event()
        self._done_evt = threading.Event()
        self._thread: threading.Thread | None = None
        self._result: StreamStop | None = None
        self._boot_t0 = time.monotonic()
        self.sent = 0
        self.overruns = 0
        self.send_times_s: list[float] | None = [] if record_send_times else None

    # control (any thread) --------------------------------------------------------
    def start(self, source: SetpointSource, *, expected_modes: set[str] | frozenset[str] | None) -> None:
        """Start streaming ``source``; ``expected_modes`` None means "do not check the mode yet"."""
        if self._thread is not None:
            raise RuntimeError("streamer already started")
        self.switch(source, expected_modes=expected_modes)
        self._thread = threading.Thread(target=self._run, name="setpoint-streamer", daemon=True)
        self._thread.start()

    def switch(self, source: SetpointSource, *, expected_modes: set[str] | frozenset[str] | None) -> None:
        """Replace the source (its clock restarts at 0) and the allowed modes, atomically."""
        with self._lock:
            self._source = source
            self._source_t0 = self.clock()
            self._pending = None
            self._expected = None if expected_modes is None else frozenset(m.upper() for m in expected_modes)
            self._finished_evt.clear()

    def switch_at(self, source: SetpointSource, at: float, *,
                  expected_modes: set[str] | frozenset[str] | None) -> None:
        """Replace the source at ``at`` on the streamer's clock (``clock()``): until then the current
        source is streamed; from the first tick at or after ``at`` the new one, its elapsed time
        counted from ``at`` itself (not from that tick), so two streamers given one instant play
        their sources on one clock. ``at`` already past: from the next tick, counted from ``at``.
        :meth:`switch` before then cancels it."""
        if not math.isfinite(at):
            raise ValueError(f"switch_at needs a finite clock time, got {at!r}")
        modes = None if expected_modes is None else frozenset(m.upper() for m in expected_modes)
        with self._lock:
            self._pending = (source, float(at), modes)

    @property
    def switch_pending(self) -> bool:
        """A :meth:`switch_at` source waits for its instant."""
        with self._lock:
            return self._pending is not None

    def expect_modes(self, expected_modes: set[str] | frozenset[str] | None) -> None:
        """Change the allowed modes without touching the source."""
        with self._lock:
            self._expected = None if expected_modes is None else frozenset(m.upper() for m in expected_modes)

    @property
    def source_t0(self) -> float:
        """The streamer's clock (``clock()``) when the current source started."""
        return self._source_t0

    def stop(self) -> StreamStop:
        """Stop (idempotent) and return why the stream ended."""
        self._stop_evt.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._result is None:
            self._result = StreamStop("stopped", "never started", self._link.state.mode, self.sent)
        return self._result

    @property
    def result(self) -> StreamStop | None:
        """Why the stream ended, or None while it runs."""
        return self._result

    @property
    def running(self) -> bool:
        return self._thread is not None and not self._done_evt.is_set()

    def wait_finished(self, timeout_s: float) -> bool:
        """True once the current source reports finished."""
        return self._finished_evt.wait(timeout_s)

    def wait_stopped(self, timeout_s: float) -> StreamStop | None:
        return self._result if self._done_evt.wait(timeout_s) else None

    # thread ---------------------------------------------------------------------
    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        t0 = time.monotonic()
        k = 0
        try:
            while True:
                delay = t0 + k * period - time.monotonic()
                if delay > 0 and self._stop_evt.wait(delay):
                    self._finish("stopped", "stopped by the ground station")
                    return
                if self._stop_evt.is_set():
                    self._finish("stopped", "stopped by the ground station")
                    return
                if not self._tick():
                    return
                k += 1
                behind = time.monotonic() - (t0 + k * period)
                if behind > period:
                    skipped = int(behind // period)
                    self.overruns += skipped
                    k += skipped
                    if self._on_overrun is not None:
                        try:
                            self._on_overrun(skipped, behind)
                        except Exception:  # noqa: BLE001 - a log's bug must not stop the vehicle's stream
                            _log.exception("streamer overrun callback failed")
        except (LinkError, ValueError, ArithmeticError) as exc:
            self._finish("error", f"{type(exc).__name__}: {exc}")

    def _tick(self) -> bool:
        with self._lock:
            if self._pending is not None and self.clock() >= self._pending[1]:
                self._source, self._source_t0, self._expected = self._pending
                self._pending = None
                self._finished_evt.clear()
            source, t_src0, expected = self._source, self._source_t0, self._expected
        state = self._link.state
        if self._link.heartbeat_lost or state.heartbeat_age_s() > self.heartbeat_timeout_s:
            self._finish("heartbeat_lost", f"no vehicle heartbeat for more than {self.heartbeat_timeout_s:.1f} s")
            return False
        if expected is not None and state.mode not in expected:
            self._finish("mode_changed", f"vehicle switched to {state.mode} (expected {'/'.join(sorted(expected))})")
            return False
        if source is None:  # unreachable: start() installs a source before the thread exists
            return True
        now = time.monotonic()
        elapsed = self.clock() - t_src0
        setpoint, finished = source(elapsed)
        msg = self._encoder.encode(
            setpoint,
            time_boot_ms=int((now - self._boot_t0) * 1000),
            target_system=state.system_id or 1,
            target_component=state.component_id or 1,
        )
        self._link.send(msg)
        self.sent += 1
        if self.send_times_s is not None:
            self.send_times_s.append(now)
        if finished:
            self._finished_evt.set()
        if self._on_tick is not None:
            try:
                self._on_tick(elapsed, setpoint)
            except Exception:  # noqa: BLE001 - a progress bar's bug must not stop the vehicle's stream
                _log.exception("streamer tick callback failed")
        return True

    def _finish(self, reason: StopReason, detail: str) -> None:
        self._result = StreamStop(reason, detail, self._link.state.mode, self.sent)
        self._done_evt.set()
