"""Typed, immutable vehicle state built from the vehicle's telemetry (docs/formats.md#frames-and-units).

:class:`Telemetry` folds LOCAL_POSITION_NED, GLOBAL_POSITION_INT, ATTITUDE,
SYS_STATUS, HEARTBEAT and HOME_POSITION into one :class:`VehicleState`
snapshot. Readers take ``telemetry.state`` (never a half-updated value), block
on :meth:`Telemetry.wait_for`, or :meth:`Telemetry.subscribe` a callback; the
callback runs on the link's reader thread, so a web service hands it on with
``loop.call_soon_threadsafe`` (see :meth:`Telemetry.subscribe`).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs.link.flavors import Flavor, flavor_from_autopilot, is_armed

_log = logging.getLogger(__name__)


def _vec3(values: Any) -> np.ndarray:
    arr = np.array(values, dtype=float).reshape(3)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class VehicleState:
    """One snapshot of the vehicle. NED metres and m/s; yaw radians, clockwise from north.

    ``position_ned_m`` / ``velocity_ned_m_s`` are ``(3,)`` read-only arrays (None
    before the first LOCAL_POSITION_NED); ``lat_deg``/``lon_deg``/``alt_amsl_m``/
    ``alt_rel_m`` come from GLOBAL_POSITION_INT; ``roll_rad``/``pitch_rad``/``yaw_rad`` from
    ATTITUDE; ``*_boot_ms`` are the vehicle's own
    ``time_boot_ms`` stamps of those reports. ``mode`` is the flavour's mode name
    ("OFFBOARD", "GUIDED", ...), ``flavor`` "px4" or "ardupilot". ``*_time_s`` are
    ``time.monotonic()`` stamps of receipt. ``sensors_present``/``sensors_health`` are
    SYS_STATUS's bit fields (MAV_SYS_STATUS_SENSOR), ``gps_fix_type`` GPS_RAW_INT's
    (GPS_FIX_TYPE, 3 = 3D), ``ekf_flags`` EKF_STATUS_REPORT's (ArduPilot's EKF_STATUS_FLAGS),
    ``landed_state`` EXTENDED_SYS_STATE's (MAV_LANDED_STATE: 1 on ground, 2 in air).
    """

    flavor: str | None = None
    system_id: int | None = None
    component_id: int | None = None
    mode: str = "UNKNOWN"
    custom_mode: int = 0
    armed: bool = False
    system_status: int = 0
    position_ned_m: np.ndarray | None = None
    velocity_ned_m_s: np.ndarray | None = None
    position_time_s: float | None = None
    position_boot_ms: int | None = None
    lat_deg: float | None = None
    lon_deg: float | None = None
    alt_amsl_m: float | None = None
    alt_rel_m: float | None = None
    global_time_s: float | None = None
    global_boot_ms: int | None = None
    yaw_rad: float | None = None
    roll_rad: float | None = None
    pitch_rad: float | None = None
    attitude_boot_ms: int | None = None
    battery_voltage_v: float | None = None
    battery_remaining_pct: int | None = None
    home_lat_deg: float | None = None
    home_lon_deg: float | None = None
    home_alt_amsl_m: float | None = None
    home_position_ned_m: np.ndarray | None = None
    heartbeat_time_s: float | None = None
    heartbeat_count: int = 0
    sensors_present: int | None = None
    sensors_health: int | None = None
    gps_fix_type: int | None = None
    gps_satellites: int | None = None
    ekf_flags: int | None = None
    landed_state: int | None = None

    def heartbeat_age_s(self, now_s: float | None = None) -> float:
        """Seconds since the last vehicle heartbeat (``inf`` before the first)."""
        if self.heartbeat_time_s is None:
            return math.inf
        return (time.monotonic() if now_s is None else now_s) - self.heartbeat_time_s

    @property
    def altitude_m(self) -> float | None:
        """Height above the local origin (``-down``), metres."""
        return None if self.position_ned_m is None else float(-self.position_ned_m[2])


StateCallback = Callable[[VehicleState], None]


class Telemetry:
    """Holds the latest :class:`VehicleState` of one vehicle; fed by the link's reader thread."""

    def __init__(self, *, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._state = VehicleState()
        self._flavor: Flavor | None = None
        self._cond = threading.Condition()
        self._subscribers: list[StateCallback] = []

    @property
    def state(self) -> VehicleState:
        """The latest snapshot (immutable)."""
        return self._state

    @property
    def flavor(self) -> Flavor | None:
        return self._flavor

    def subscribe(self, callback: StateCallback) -> Callable[[], None]:
        """Call ``callback(state)`` after every update, on the reader thread; returns an
        unsubscribe function. Keep it short: an asyncio service should do
        ``lambda s: loop.call_soon_threadsafe(queue.put_nowait, s)``."""
        with self._cond:
            self._subscribers.append(callback)

        def unsubscribe() -> None:
            with self._cond:
                if callback in self._subscribers:
                    self._subscribers.remove(callback)

        return unsubscribe

    def wait_for(
        self, predicate: Callable[[VehicleState], bool], *, timeout_s: float
    ) -> VehicleState | None:
        """Block until ``predicate(state)`` holds; the state, or None after ``timeout_s``."""
        deadline = self._clock() + timeout_s
        with self._cond:
            while not predicate(self._state):
                remaining = deadline - self._clock()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)
            return self._state

    def handle(self, msg: Any) -> None:
        """Fold one decoded MAVLink message into the state (reader thread)."""
        kind = msg.get_type()
        now = self._clock()
        st = self._state
        if kind == "HEARTBEAT":
            flavor = flavor_from_autopilot(msg.autopilot)
            if flavor is None:
                return  # a GCS or a companion component: not the vehicle
            if st.system_id is not None and (msg.get_srcSystem(), msg.get_srcComponent()) != (st.system_id, st.component_id):
                return  # locked onto the first autopilot heard (a router may carry several)
            self._flavor = flavor
            new = dataclasses.replace(
                st,
                flavor=flavor.name,
                system_id=msg.get_srcSystem(),
                component_id=msg.get_srcComponent(),
                mode=flavor.decode_mode(msg.custom_mode),
                custom_mode=msg.custom_mode,
                armed=is_armed(msg.base_mode),
                system_status=msg.system_status,
                heartbeat_time_s=now,
                heartbeat_count=st.heartbeat_count + 1,
            )
        elif (msg.get_srcSystem(), msg.get_srcComponent()) != (st.system_id, st.component_id):
            return  # only the autopilot we locked onto: not a camera or another vehicle on the port
        elif kind == "LOCAL_POSITION_NED":
            new = dataclasses.replace(
                st,
                position_ned_m=_vec3((msg.x, msg.y, msg.z)),
                velocity_ned_m_s=_vec3((msg.vx, msg.vy, msg.vz)),
                position_time_s=now,
                position_boot_ms=int(msg.time_boot_ms),
            )
        elif kind == "GLOBAL_POSITION_INT":
            new = dataclasses.replace(
                st,
                lat_deg=msg.lat * 1e-7,
                lon_deg=msg.lon * 1e-7,
                alt_amsl_m=msg.alt * 1e-3,
                alt_rel_m=msg.relative_alt * 1e-3,
                global_time_s=now,
                global_boot_ms=int(msg.time_boot_ms),
            )
        elif kind == "ATTITUDE":
            new = dataclasses.replace(st, yaw_rad=float(msg.yaw), roll_rad=float(msg.roll), pitch_rad=float(msg.pitch),
                                      attitude_boot_ms=int(msg.time_boot_ms))
        elif kind == "SYS_STATUS":
            volt = None if msg.voltage_battery == 65535 else msg.voltage_battery * 1e-3
            pct = None if msg.battery_remaining < 0 else int(msg.battery_remaining)
            new = dataclasses.replace(
                st, battery_voltage_v=volt, battery_remaining_pct=pct,
                sensors_present=int(msg.onboard_control_sensors_present),
                sensors_health=int(msg.onboard_control_sensors_health),
            )
        elif kind == "GPS_RAW_INT":
            new = dataclasses.replace(st, gps_fix_type=int(msg.fix_type), gps_satellites=int(msg.satellites_visible))
        elif kind == "EKF_STATUS_REPORT":
            new = dataclasses.replace(st, ekf_flags=int(msg.flags))
        elif kind == "EXTENDED_SYS_STATE":
            new = dataclasses.replace(st, landed_state=int(msg.landed_state))
        elif kind == "HOME_POSITION":
            new = dataclasses.replace(
                st,
                home_lat_deg=msg.latitude * 1e-7,
                home_lon_deg=msg.longitude * 1e-7,
                home_alt_amsl_m=msg.altitude * 1e-3,
                home_position_ned_m=_vec3((msg.x, msg.y, msg.z)),
            )
        else:
            return
        with self._cond:
            self._state = new
            self._cond.notify_all()
            subscribers = list(self._subscribers)
        for callback in subscribers:
            try:
                callback(new)
            except Exception:  # noqa: BLE001 - a subscriber's bug must not kill the reader thread
                _log.exception("telemetry subscriber %r failed", callback)
