"""Telemetry messages built from the simulated vehicle.

The values inside are simulated (time_boot_ms is simulated milliseconds since
start); when they go out is `streams.StreamSchedule`'s business. What differs
per flavour (autopilot id, status rules, SYS_STATUS pre-arm bit, GPS fix,
EKF_STATUS_REPORT) comes from the vehicle's profile.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TypeAlias

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_fixtures import modes
from sitl_fixtures.dynamics import attitude_rad
from sitl_fixtures.vehicle import Vehicle

Msg: TypeAlias = mavlink.MAVLink_message

_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
)
PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK
_CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
# EKF_STATUS_REPORT flags measured on ArduCopter 4.7 SITL: 0xA7 (attitude, velocity, vertical
# position, but CONST_POS_MODE) while the EKF waits for GPS, 0x33F once GUIDED is possible.
EKF_SETTLING = (
    mavlink.EKF_ATTITUDE | mavlink.EKF_VELOCITY_HORIZ | mavlink.EKF_VELOCITY_VERT
    | mavlink.EKF_POS_VERT_ABS | mavlink.EKF_CONST_POS_MODE
)
EKF_READY = (
    mavlink.EKF_ATTITUDE | mavlink.EKF_VELOCITY_HORIZ | mavlink.EKF_VELOCITY_VERT
    | mavlink.EKF_POS_HORIZ_REL | mavlink.EKF_POS_HORIZ_ABS | mavlink.EKF_POS_VERT_ABS
    | mavlink.EKF_PRED_POS_HORIZ_REL | mavlink.EKF_PRED_POS_HORIZ_ABS
)
EKF_INIT_AT = 0.1  # fraction of ready_after_s: "EKF3 IMU0 initialised" at 4.7 s of 44.6 s


def time_boot_ms(vehicle: Vehicle) -> int:
    """Simulated milliseconds since start, wrapped to uint32."""
    return int(vehicle.time_s * 1000.0) & 0xFFFFFFFF


def heartbeat(vehicle: Vehicle) -> Msg:
    """HEARTBEAT: quadrotor, flavour autopilot, custom mode in the flavour's encoding."""
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    if vehicle.mode in ("OFFBOARD", "GUIDED", "AUTO", "RTL", "LAND", "TAKEOFF", "HOLD", "LOITER"):
        base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    profile = vehicle.profile
    if vehicle.mode in profile.auto_flag_modes:
        base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED
    if vehicle.armed:
        base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    # PX4 is ACTIVE while armed; ArduCopter reports STANDBY while land_complete.
    active = vehicle.armed if profile.active_when_armed else not vehicle.landed
    status = mavlink.MAV_STATE_ACTIVE if active else mavlink.MAV_STATE_STANDBY
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, profile.autopilot, base,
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
    """SYS_STATUS: healthy sensors, the pre-arm bit, a 4S battery draining slowly.

    MAV_SYS_STATUS_PREARM_CHECK is in health once the pre-arm checks pass
    (`Vehicle.prearm_ok`); ArduCopter also sets it in present and enabled, PX4
    1.15 does not (measured: present 0x0220002d, health 0x3220803f when ready).
    GPS health follows the fix.
    """
    present = _SENSORS | (PREARM if vehicle.profile.prearm_in_present else 0)
    health = _SENSORS if vehicle.gps_fix_type >= mavlink.GPS_FIX_TYPE_3D_FIX \
        else _SENSORS & ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
    if vehicle.prearm_ok:
        health |= PREARM
    current_ca = 1500 if vehicle.armed else 50
    return mavlink.MAVLink_sys_status_message(
        present, present, health, 200, 16200, current_ca, battery_remaining_pct(vehicle),
        int(round(drop_rate_pct * 100)), 0, 0, 0, 0, 0,
    )


def battery_remaining_pct(vehicle: Vehicle) -> int:
    """A battery that loses 1 % per 36 simulated seconds."""
    return max(0, 100 - int(vehicle.time_s / 36.0))


def gps_raw_int(vehicle: Vehicle) -> Msg:
    """GPS_RAW_INT: PX4 SIH reports a 3D fix, ArduCopter SITL RTK fixed, 10 satellites."""
    fix = vehicle.gps_fix_type
    lat, lon, alt = vehicle.origin.to_geodetic(vehicle.body.position_ned_m)
    v = vehicle.body.velocity_ned_m_s
    ground_cm_s = int(round(float(np.hypot(v[0], v[1])) * 100.0))
    cog_cdeg = int(round(math.degrees(math.atan2(float(v[1]), float(v[0]))) * 100.0)) % 36000
    if fix < mavlink.GPS_FIX_TYPE_2D_FIX:
        return mavlink.MAVLink_gps_raw_int_message(
            int(vehicle.time_s * 1e6), fix, 0, 0, 0, 65535, 65535, 0, 65535, 0)
    return mavlink.MAVLink_gps_raw_int_message(
        int(vehicle.time_s * 1e6), fix, int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)),
        int(round(float(alt) * 1000.0)), 70, 110, ground_cm_s, cog_cdeg, 10,
    )


def battery_status(vehicle: Vehicle) -> Msg:
    """BATTERY_STATUS: one 4S pack, total voltage in voltages[0] (unused cells 65535)."""
    current_ca = 1500 if vehicle.armed else 50
    return mavlink.MAVLink_battery_status_message(
        0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767,
        [16200] + [65535] * 9, current_ca, -1, -1, battery_remaining_pct(vehicle),
    )


def vfr_hud(vehicle: Vehicle) -> Msg:
    """VFR_HUD: ground speed as airspeed, heading (deg), throttle, altitude AMSL, climb rate."""
    v = vehicle.body.velocity_ned_m_s
    ground = float(np.hypot(v[0], v[1]))
    heading = int(round(math.degrees(vehicle.body.yaw_rad))) % 360
    throttle = 50 if vehicle.armed else 0
    alt = vehicle.origin.alt0_m - float(vehicle.body.position_ned_m[2])
    return mavlink.MAVLink_vfr_hud_message(ground, ground, heading, throttle, alt, -float(v[2]))


def ekf_status_report(vehicle: Vehicle) -> Msg:
    """EKF_STATUS_REPORT (ArduPilot): flags as measured while settling and once ready."""
    if vehicle.ready:
        flags = EKF_READY
    elif vehicle.time_s >= EKF_INIT_AT * vehicle.ready_after_s:
        flags = EKF_SETTLING
    else:
        flags = mavlink.EKF_UNINITIALIZED
    return mavlink.MAVLink_ekf_status_report_message(flags, 0.02, 0.01, 0.01, 0.02, 0.0)


def ping_request(vehicle: Vehicle, seq: int) -> Msg:
    """PING to all (target 0/0): PX4 pings its GCS every 10 s (measured)."""
    return mavlink.MAVLink_ping_message(int(vehicle.time_s * 1e6), seq & 0xFFFFFFFF, 0, 0)


def timesync_request(vehicle: Vehicle) -> Msg:
    """TIMESYNC request (tc1 = 0, ts1 = our clock in ns): ArduCopter sends one every 10 s."""
    return mavlink.MAVLink_timesync_message(0, int(vehicle.time_s * 1e9))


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
    profile = vehicle.profile
    return mavlink.MAVLink_autopilot_version_message(
        _CAPABILITIES | profile.param_encoding, profile.version, 0, 0, 0,
        [0] * 8, [0] * 8, [0] * 8, 0, 0, system_id,
    )


def builders(vehicle: Vehicle, *, system_id: int,
             drop_rate: Callable[[], float]) -> dict[int, Callable[[], Msg]]:
    """Message id -> zero-argument builder, for streams and MAV_CMD_REQUEST_MESSAGE."""
    pings = iter(range(1 << 62))
    ids = mavlink
    out: dict[int, Callable[[], Msg]] = {
        ids.MAVLINK_MSG_ID_HEARTBEAT: lambda: heartbeat(vehicle),
        ids.MAVLINK_MSG_ID_LOCAL_POSITION_NED: lambda: local_position_ned(vehicle),
        ids.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: lambda: global_position_int(vehicle),
        ids.MAVLINK_MSG_ID_ATTITUDE: lambda: attitude(vehicle),
        ids.MAVLINK_MSG_ID_SYS_STATUS: lambda: sys_status(vehicle, drop_rate_pct=drop_rate()),
        ids.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: lambda: extended_sys_state(vehicle),
        ids.MAVLINK_MSG_ID_MISSION_CURRENT: lambda: mission_current(vehicle),
        ids.MAVLINK_MSG_ID_HOME_POSITION: lambda: home_position(vehicle),
        ids.MAVLINK_MSG_ID_GPS_RAW_INT: lambda: gps_raw_int(vehicle),
        ids.MAVLINK_MSG_ID_BATTERY_STATUS: lambda: battery_status(vehicle),
        ids.MAVLINK_MSG_ID_VFR_HUD: lambda: vfr_hud(vehicle),
        ids.MAVLINK_MSG_ID_AUTOPILOT_VERSION: lambda: autopilot_version(vehicle, system_id=system_id),
        ids.MAVLINK_MSG_ID_PING: lambda: ping_request(vehicle, next(pings)),
        ids.MAVLINK_MSG_ID_TIMESYNC: lambda: timesync_request(vehicle),
    }
    if vehicle.profile.ekf_status_report:
        out[ids.MAVLINK_MSG_ID_EKF_STATUS_REPORT] = lambda: ekf_status_report(vehicle)
    return out


# Messages a GCS may ask for once (MAV_CMD_REQUEST_MESSAGE) but that never stream.
ON_REQUEST_ONLY = frozenset({mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION})
