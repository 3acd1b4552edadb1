"""Pure helpers for flying mission items: targets, acceptance radius, arrival, course.

Positions are NED metres about home, shape (3,). Item coordinates follow
MISSION_ITEM_INT (see `mission`): global frames degE7 + metres (AMSL or above
home), MAV_FRAME_LOCAL_NED metres * 1e4 in x, y and metres down in z.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_fixtures.geo import FlatEarth
from sitl_fixtures.mission import GLOBAL_FRAMES, MissionItem

RELATIVE_FRAMES = frozenset(
    {mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
)
VERTICAL_TOLERANCE_M = 1.0


def item_target_ned(item: MissionItem, *, origin: FlatEarth,
                    here_ned_m: NDArray[np.float64]) -> NDArray[np.float64]:
    """The NED target (3,) of a positional item; lat = lon = 0 means "here" (MAVLink convention)."""
    if item.frame in GLOBAL_FRAMES:
        lat, lon = item.x / 1e7, item.y / 1e7
        alt = item.z + origin.alt0_m if item.frame in RELATIVE_FRAMES else item.z
        if lat == 0.0 and lon == 0.0:
            return np.array([here_ned_m[0], here_ned_m[1], origin.alt0_m - alt])
        return origin.to_ned(lat, lon, alt)
    if item.frame == mavlink.MAV_FRAME_LOCAL_NED:
        return np.array([item.x / 1e4, item.y / 1e4, item.z])
    return np.array(here_ned_m, dtype=float)  # MAV_FRAME_MISSION: no position


def acceptance_radius_m(item: MissionItem, *, default_m: float) -> float:
    """NAV_WAYPOINT param2 when positive, else the flavour's default radius."""
    if item.command == mavlink.MAV_CMD_NAV_WAYPOINT and item.param2 > 0:
        return item.param2
    return default_m


def reached(here_ned_m: NDArray[np.float64], target_ned_m: NDArray[np.float64], *,
            radius_m: float) -> bool:
    """Within `radius_m` horizontally and VERTICAL_TOLERANCE_M vertically of the target."""
    horizontal = float(np.linalg.norm(target_ned_m[:2] - here_ned_m[:2]))
    vertical = abs(float(target_ned_m[2] - here_ned_m[2]))
    return horizontal <= radius_m and vertical <= VERTICAL_TOLERANCE_M


def course_rad(here_ned_m: NDArray[np.float64], target_ned_m: NDArray[np.float64]) -> float | None:
    """MAVLink yaw (rad, from north, clockwise) towards the target; None within 1 m."""
    d = target_ned_m[:2] - here_ned_m[:2]
    if float(np.linalg.norm(d)) < 1.0:
        return None
    return math.atan2(float(d[1]), float(d[0]))
