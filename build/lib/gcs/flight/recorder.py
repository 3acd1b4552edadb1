"""What a flight records while it runs: events, mode transitions and position reports.

Fed from the link's reader thread (``on_state``) and the flight thread
(``event``); turned into :class:`~gcs.flight.report.TrackingStats` at the end
(docs/architecture.md#the-link-to-a-vehicle, tracking error). Position reports are kept
raw, ``(receive_s, boot_s, x_east_m | lon_deg, y_north_m | lat_deg, alt_m, clock_s)``
(``clock_s``: the flight clock's time at which the report was measured, NaN without one),
and projected in one vectorised call at the end.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np

from gcs.flight.report import FlightEvent, TrackingStats, flight_clock_times, tracking_stats
from gcs.link import LocalTangentPlane, TimeWarp, VehicleClock, VehicleState


class FlightRecorder:
    """Thread-safe event log and position-report buffer of one flight."""

    def __init__(self, *, plane: LocalTangentPlane | None, clock: VehicleClock | None = None) -> None:
        self.plane = plane
        self.clock = clock
        self._lock = threading.Lock()
        self._events: list[FlightEvent] = []
        self._samples: list[tuple[float, float, float, float, float, float]] = []
        self._last_mode: str | None = None
        self.t0 = time.monotonic()
        self.recording = False

    def restart(self) -> None:
        self.t0 = time.monotonic()

    @property
    def events(self) -> tuple[FlightEvent, ...]:
        with self._lock:
            return tuple(self._events)

    def event(self, kind: str, detail: str) -> None:
        with self._lock:
            self._events.append(FlightEvent(round(time.monotonic() - self.t0, 3), kind, detail))

    def on_state(self, state: VehicleState) -> None:
        """Telemetry subscriber: logs mode transitions; buffers position reports while recording."""
        if state.mode != self._last_mode and state.heartbeat_time_s is not None:
            if self._last_mode is not None:
                self.event("mode", f"{self._last_mode} -> {state.mode}")
            self._last_mode = state.mode
        if not self.recording:
            return
        if self.plane is None:
            stamp, boot_ms = state.position_time_s, state.position_boot_ms
            if stamp is None or state.position_ned_m is None:
                return
            n, e, d = (float(v) for v in state.position_ned_m)
            row = (stamp, math.nan if boot_ms is None else boot_ms / 1000.0, e, n, -d, self._clock_at(boot_ms, stamp))
        else:
            stamp, boot_ms = state.global_time_s, state.global_boot_ms
            if stamp is None or state.lat_deg is None or state.lon_deg is None or state.alt_rel_m is None:
                return
            row = (stamp, math.nan if boot_ms is None else boot_ms / 1000.0, state.lon_deg, state.lat_deg,
                   state.alt_rel_m, self._clock_at(boot_ms, stamp))
        with self._lock:
            if not self._samples or self._samples[-1][0] != stamp:
                self._samples.append(row)

    def _clock_at(self, boot_ms: int | None, stamp: float) -> float:
        return math.nan if self.clock is None else self.clock.at_report(boot_ms, stamp)

    def tracking(
        self,
        trajectory: Any,
        *,
        plan_start_s: float | None,
        time_scale: float,
        warp: TimeWarp | None,
        altitude_m: float,
        clock_start_s: float | None = None,
    ) -> TrackingStats | None:
        """Tracking statistics of the reports since ``plan_start_s`` (monotonic).

        With ``clock_start_s`` (the flight clock when the plan started: it was played on the
        vehicle's clock) each report's flight-clock time is its measurement time on that same
        clock, ``(clock_s - clock_start_s) * time_scale``; without it, the receive times mapped
        through the vehicle's boot stamps (:func:`~gcs.flight.report.flight_clock_times`).

        With a ``warp`` (streamed plan) each report is compared with the BP at
        ``warp(tau)``; without one (AUTO mission, flown at the autopilot's own pace)
        only the path statistics mean anything.
        """
        with self._lock:
            if not self._samples or plan_start_s is None:
                return None
            arr = np.array(self._samples, dtype=float)
        if clock_start_s is not None and np.isfinite(arr[:, 5]).all():
            tau = (arr[:, 5] - clock_start_s) * time_scale
        else:
            tau = flight_clock_times(arr[:, 0], arr[:, 1], plan_start_s=plan_start_s, time_scale=time_scale)
        xy = arr[:, 2:4] if self.plane is None else self.plane.to_mission(arr[:, 3], arr[:, 2])
        if warp is None:
            keep = tau >= 0
            plan_t = np.clip(tau, 0.0, trajectory.duration_s)
        else:
            keep = (tau >= 0) & (tau <= warp.total_s)
            plan_t = warp.evaluate(tau)[0]
        if not keep.any():
            return None
        return tracking_stats(
            trajectory, plan_time_s=plan_t[keep], position_m=xy[keep], altitude_m=arr[keep, 4],
            target_altitude_m=altitude_m,
        )
