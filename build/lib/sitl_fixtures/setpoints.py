"""SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT decoded into controller setpoints.

type_mask bits (POSITION_TARGET_TYPEMASK): 1, 2, 4 ignore x, y, z position;
8, 16, 32 velocity; 64, 128, 256 acceleration; 512 "accelerations are forces"
(not supported: the acceleration is then ignored, as PX4 does); 1024 ignore
yaw; 2048 ignore yaw rate. An ignored axis becomes NaN (see `dynamics`), an
ignored vector None. NaN in a used field also means "ignore" (PX4 convention).

Local: frame MAV_FRAME_LOCAL_NED only (x north, y east, z down about home).
Global: MAV_FRAME_GLOBAL_INT (alt AMSL) and MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
(alt above home); lat_int/lon_int degE7 go through the flat-earth plane of
`geo`. Velocity and acceleration are NED in both messages.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_fixtures.dynamics import Setpoint
from sitl_fixtures.geo import FlatEarth

LOCAL_FRAMES = frozenset({mavlink.MAV_FRAME_LOCAL_NED})
GLOBAL_AMSL_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL})
GLOBAL_RELATIVE_FRAMES = frozenset(
    {mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT}
)
_FORCE = 512
_YAW = 1024
_YAW_RATE = 2048


def _masked(values: tuple[float, float, float], type_mask: int, first_bit: int
            ) -> NDArray[np.float64] | None:
    ignored = [bool(type_mask & (first_bit << axis)) for axis in range(3)]
    if all(ignored):
        return None
    vec = np.array(values, dtype=float)
    # Ignored axes and non-finite values (PX4 reads NaN as "not set") drop out.
    vec[np.array(ignored) | ~np.isfinite(vec)] = math.nan
    return vec


def _yaws(msg: mavlink.MAVLink_message) -> tuple[float | None, float | None]:
    yaw = None if msg.type_mask & _YAW or not math.isfinite(msg.yaw) else float(msg.yaw)
    rate = None if msg.type_mask & _YAW_RATE or not math.isfinite(msg.yaw_rate) \
        else float(msg.yaw_rate)
    return yaw, rate


def _accel(msg: mavlink.MAVLink_message) -> NDArray[np.float64] | None:
    if msg.type_mask & _FORCE:
        return None
    return _masked((msg.afx, msg.afy, msg.afz), msg.type_mask, 64)


def from_local_ned(msg: mavlink.MAVLink_message) -> Setpoint | None:
    """The setpoint of a SET_POSITION_TARGET_LOCAL_NED, or None for an unsupported frame."""
    if msg.coordinate_frame not in LOCAL_FRAMES:
        return None
    yaw, rate = _yaws(msg)
    return Setpoint(
        position_ned_m=_masked((msg.x, msg.y, msg.z), msg.type_mask, 1),
        velocity_ned_m_s=_masked((msg.vx, msg.vy, msg.vz), msg.type_mask, 8),
        accel_ned_m_s2=_accel(msg),
        yaw_rad=yaw,
        yaw_rate_rad_s=rate,
    )


def from_global_int(msg: mavlink.MAVLink_message, origin: FlatEarth) -> Setpoint | None:
    """The setpoint of a SET_POSITION_TARGET_GLOBAL_INT; None for an unsupported frame or a
    latitude / longitude outside [-90, 90] / [-180, 180]."""
    frame = msg.coordinate_frame
    if frame not in GLOBAL_AMSL_FRAMES | GLOBAL_RELATIVE_FRAMES:
        return None
    lat, lon = msg.lat_int / 1e7, msg.lon_int / 1e7
    if abs(lat) > 90.0 or abs(lon) > 180.0:
        return None
    alt_amsl = msg.alt + origin.alt0_m if frame in GLOBAL_RELATIVE_FRAMES else msg.alt
    ned = origin.to_ned(lat, lon, alt_amsl)
    yaw, rate = _yaws(msg)
    return Setpoint(
        position_ned_m=_masked((ned[0], ned[1], ned[2]), msg.type_mask, 1),
        velocity_ned_m_s=_masked((msg.vx, msg.vy, msg.vz), msg.type_mask, 8),
        accel_ned_m_s2=_accel(msg),
        yaw_rad=yaw,
        yaw_rate_rad_s=rate,
    )
