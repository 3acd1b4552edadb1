"""Telemetry messages built from the simulated vehicle, and their stream schedule.

Stream intervals are wall-clock (what the link sees); the values inside are
simulated (time_boot_ms is simulated milliseconds since start). Defaults:
HEARTBEAT 1 Hz (fixed, so link-loss detection keeps its meaning at any
time_scale), LOCAL_POSITION_NED / GLOBAL_POSITION_INT / ATTITUDE 10 Hz,
SYS_STATUS / EXTENDED_SYS_STATE / MISSION_CURRENT 1 Hz, HOME_POSITION 0.2 Hz.
MAV_CMD_SET_MESSAGE_INTERVAL changes any of them except HEARTBEAT.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_fixtures import modes
from sitl_fixtures.dynamics import attitude_rad
from sitl_fixtures.vehicle import Vehicle

Msg = mavlink.MAVLink_message

DEFAULT_INTERVALS_S: dict[int, float] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.1,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.1,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 0.1,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 5.0,
}
# Messages a GCS may ask for once (MAV_CMD_REQUEST_MESSAGE) but that do not stream by default.
ON_REQUEST = frozenset({mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION})
FIXED_RATE = frozenset({mavlink.MAVLINK_MSG_ID_HEARTBEAT})

_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
)
_CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)


def time_boot_ms(vehicle: Vehicle) -> int:
    """Simulated milliseconds since start, wrapped to uint32."""
    return int(vehicle.time_s * 1000.0) & 0xFFFFFFFF


def heartbeat(vehicle: Vehicle) -> Msg:
    """HEARTBEAT: quadrotor, flavour autopilot, custom mode in the flavour's encoding."""
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    if vehicle.mode in ("OFFBOARD", "GUIDED", "AUTO", "RTL", "LAND", "TAKEOFF", "HOLD", "LOITER"):
        base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    if vehicle.mode in ("AUTO", "RTL", "LAND", "TAKEOFF", "HOLD") and vehicle.is_px4:
        base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED
    if vehicle.armed:
        base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    if vehicle.is_px4:
        status = mavlink.MAV_STATE_ACTIVE if vehicle.armed else mavlink.MAV_STATE_STANDBY
        autopilot = mavlink.MAV_AUTOPILOT_PX4
    else:
        # ArduCopter reports STANDBY while land_complete, ACTIVE in the air.
        status = mavlink.MAV_STATE_STANDBY if vehicle.landed else mavlink.MAV_STATE_ACTIVE
        autopilot = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, autopilot, base,
        modes.encode_custom_mode(vehicle.flavor, vehicle.mode), status, 3,
    )


def local_position_ned(vehicle: Vehicle) -> Msg:
    """LOCAL_POSITION_NED about home, metres and m/s."""
    p, v = vehicle.body.position_ned_m, vehicle.body.velocity_ned_m_s
    return mavlink.MAVLink_local_position_ned_message(
        time_boot_ms(vehicle), *(float(c) for c in p), *(float(c) for c in v)
    )


def global_position_int(vehicle: Vehicle) -> Msg:
    """GLOBAL_POSITION_INT: degE7, mm AMSL and relative, cm/s, heading cdeg."""
    lat, lon, alt = vehicle.origin.to_geodetic(vehicle.body.position_ned_m)
    v_cm = np.round(vehicle.body.velocity_ned_m_s * 100.0).astype(int)
    heading_cdeg = int(round(math.degrees(vehicle.body.yaw_rad) * 100.0)) % 36000
    return mavlink.MAVLink_global_position_int_message(
        time_boot_ms(vehicle), int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)),
        int(round(float(alt) * 1000.0)),
        int(round(-float(vehicle.body.position_ned_m[2]) * 1000.0)),
        int(v_cm[0]), int(v_cm[1]), int(v_cm[2]), heading_cdeg,
    )


def attitude(vehicle: Vehicle) -> Msg:
    """ATTITUDE: roll and pitch from the commanded acceleration, yaw from the body."""
    roll, pitch = attitude_rad(vehicle.body)
    return mavlink.MAVLink_attitude_message(
        time_boot_ms(vehicle), roll, pitch, vehicle.body.yaw_rad, 0.0, 0.0,
        vehicle.body.yaw_rate_rad_s,
    )


def sys_status(vehicle: Vehicle, *, drop_rate_pct: float) -> Msg:
    """SYS_STATUS: healthy sensors, a 4S battery draining slowly with flight time."""
    remaining = max(0, 100 - int(vehicle.time_s / 36.0))
    current_ca = 1500 if vehicle.armed else 50
    return mavlink.MAVLink_sys_status_message(
        _SENSORS, _SENSORS, _SENSORS, 200, 16200, current_ca, remaining,
        int(round(drop_rate_pct * 100)), 0, 0, 0, 0, 0,
    )


def extended_sys_state(vehicle: Vehicle) -> Msg:
    """EXTENDED_SYS_STATE: landed state (on ground, takeoff, in air, landing)."""
    if vehicle.landed:
        state = mavlink.MAV_LANDED_STATE_ON_GROUND
    elif vehicle.plan.phase == "land":
        state = mavlink.MAV_LANDED_STATE_LANDING
    elif vehicle.plan.phase == "takeoff" or vehicle.mode == "TAKEOFF":
        state = mavlink.MAV_LANDED_STATE_TAKEOFF
    else:
        state = mavlink.MAV_LANDED_STATE_IN_AIR
    return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_MC, state)


def mission_current(vehicle: Vehicle) -> Msg:
    """MISSION_CURRENT: the active item and the mission size."""
    return mavlink.MAVLink_mission_current_message(vehicle.mission_current, len(vehicle.mission))


def home_position(vehicle: Vehicle) -> Msg:
    """HOME_POSITION at the NED origin."""
    o = vehicle.origin
    return mavlink.MAVLink_home_position_message(
        int(round(o.lat0_deg * 1e7)), int(round(o.lon0_deg * 1e7)), int(round(o.alt0_m * 1000)),
        0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(vehicle.time_s * 1e6),
    )


def autopilot_version(vehicle: Vehicle, *, system_id: int) -> Msg:
    """AUTOPILOT_VERSION with capabilities, including how parameters are encoded."""
    caps = _CAPABILITIES | (
        mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE if vehicle.is_px4
        else mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    )
    # Semantic version packed major.minor.patch.type (0xFF = official release).
    version = (1 << 24 | 14 << 16 | 0 << 8 | 0xFF) if vehicle.is_px4 else (4 << 24 | 5 << 16 | 7 << 8 | 0xFF)
    return mavlink.MAVLink_autopilot_version_message(
        caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, system_id,
    )


def builders(vehicle: Vehicle, *, system_id: int,
             drop_rate: Callable[[], float]) -> dict[int, Callable[[], Msg]]:
    """Message id -> zero-argument builder, for streams and MAV_CMD_REQUEST_MESSAGE."""
    return {
        mavlink.MAVLINK_MSG_ID_HEARTBEAT: lambda: heartbeat(vehicle),
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: lambda: local_position_ned(vehicle),
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: lambda: global_position_int(vehicle),
        mavlink.MAVLINK_MSG_ID_ATTITUDE: lambda: attitude(vehicle),
        mavlink.MAVLINK_MSG_ID_SYS_STATUS: lambda: sys_status(vehicle, drop_rate_pct=drop_rate()),
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: lambda: extended_sys_state(vehicle),
        mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: lambda: mission_current(vehicle),
        mavlink.MAVLINK_MSG_ID_HOME_POSITION: lambda: home_position(vehicle),
        mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: lambda: autopilot_version(vehicle, system_id=system_id),
    }


class StreamSchedule:
    """Wall-clock schedule of the telemetry streams (interval <= 0: stream off)."""

    def __init__(self) -> None:
        self.intervals_s: dict[int, float] = dict(DEFAULT_INTERVALS_S)
        self._next_s: dict[int, float] = {}

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        """SET_MESSAGE_INTERVAL semantics: -1 off, 0 default, else microseconds; False if refused."""
        if msg_id in FIXED_RATE:
            return False
        if msg_id not in DEFAULT_INTERVALS_S and msg_id not in ON_REQUEST:
            return False
        if interval_us == -1:
            self.intervals_s[msg_id] = -1.0
        elif interval_us == 0:
            self.intervals_s[msg_id] = DEFAULT_INTERVALS_S.get(msg_id, -1.0)
        elif interval_us > 0:
            self.intervals_s[msg_id] = max(interval_us * 1e-6, 0.005)
        else:
            return False
        self._next_s.pop(msg_id, None)
        return True

    def restart(self) -> None:
        """Make every stream due now (a new peer gets HEARTBEAT at once)."""
        self._next_s.clear()

    def interval_us(self, msg_id: int) -> int:
        """The current interval in microseconds (-1: off; 0: not a stream)."""
        if msg_id not in self.intervals_s:
            return 0
        interval = self.intervals_s[msg_id]
        return -1 if interval <= 0 else int(round(interval * 1e6))

    def due(self, now_s: float) -> list[int]:
        """Message ids due now; each is rescheduled one interval later."""
        out = []
        for msg_id, interval in self.intervals_s.items():
            if interval <= 0:
                continue
            next_s = self._next_s.get(msg_id, now_s)
            if now_s >= next_s:
                out.append(msg_id)
                # Keep the cadence, but do not burst to catch up after a stall.
                self._next_s[msg_id] = max(next_s + interval, now_s)
        return out
