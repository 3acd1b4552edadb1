"""From the BP to MAVLink position targets (docs/formats.md#frames-and-units).

Mission frame: x east, y north, metres; psi counter-clockwise from +x.
MAVLink LOCAL_NED: north = y, east = x, down = -altitude; yaw = pi/2 - psi
wrapped to (-pi, pi]; yaw rate = -omega (thesis eq. 3.6 for omega). The
setpoint carries position, velocity and acceleration feed-forward from the BP
and its derivatives (eq. 2.9-2.16) at constant altitude.

With a geodetic origin (mission ``frame.origin``), :class:`LocalTangentPlane`
maps the mission plane to WGS-84 with pyproj's azimuthal equidistant
projection about the origin (exact distances and bearings from the origin;
well under a centimetre from a true tangent plane over a few km) and targets
go out as SET_POSITION_TARGET_GLOBAL_INT in MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
(altitude above home, as the mission's ``flight_altitude_m`` means), or, for an autopilot that
holds such a height off its height above home (``Flavor.setpoints_about_home``: PX4), as
LOCAL_NED in its own frame tied to the globe at its home (:class:`AboutHome`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from pyproj import CRS, Transformer

MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
# POSITION_TARGET_TYPEMASK bits set = "ignore": 1 x, 2 y, 4 z, 8 vx, 16 vy, 32 vz,
# 64 ax, 128 ay, 256 az, 512 force, 1024 yaw, 2048 yaw rate.
TYPE_MASK_FULL = 0  # position + velocity + acceleration + yaw + yaw rate
TYPE_MASK_POSITION_YAW = 8 | 16 | 32 | 64 | 128 | 256 | 2048  # position + yaw only (2552)
_MIN_SPEED_FOR_YAW_M_S = 0.05


@dataclass(frozen=True)
class Setpoints:
    """``m`` setpoints in LOCAL_NED: positions/velocities/accelerations ``(m, 3)``, yaw ``(m,)``
    radians clockwise from north, yaw rate ``(m,)`` rad/s; ``type_mask`` for all of them."""

    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    accel_ned_m_s2: np.ndarray
    yaw_rad: np.ndarray
    yaw_rate_rad_s: np.ndarray
    type_mask: int = TYPE_MASK_FULL

    def __len__(self) -> int:
        return self.position_ned_m.shape[0]

    def row(self, i: int) -> Setpoints:
        """The ``i``-th setpoint as a length-1 :class:`Setpoints`."""
        n_sp = len(self)
        if not -n_sp <= i < n_sp:
            raise IndexError(f"setpoint index {i} out of range for {n_sp} setpoints")
        sl = slice(i % n_sp, i % n_sp + 1)
        return Setpoints(
            self.position_ned_m[sl], self.velocity_ned_m_s[sl], self.accel_ned_m_s2[sl],
            self.yaw_rad[sl], self.yaw_rate_rad_s[sl], self.type_mask,
        )


def wrap_pi(angle_rad: np.ndarray) -> np.ndarray:
    """Wrap angles to (-pi, pi]."""
    wrapped = np.mod(np.asarray(angle_rad, dtype=float) + np.pi, 2.0 * np.pi) - np.pi
    return np.where(wrapped == -np.pi, np.pi, wrapped)


def yaw_from_psi(psi_rad: np.ndarray) -> np.ndarray:
    """MAVLink yaw (clockwise from north) from psi (CCW from east): ``wrap(pi/2 - psi)``."""
    return wrap_pi(np.pi / 2.0 - np.asarray(psi_rad, dtype=float))


def mission_to_ned(xy_m: np.ndarray, *, altitude_m: float) -> np.ndarray:
    """Mission ``(m, 2)`` [x east, y north] at ``altitude_m`` -> NED ``(m, 3)``."""
    xy = np.atleast_2d(np.asarray(xy_m, dtype=float))
    return np.column_stack([xy[:, 1], xy[:, 0], np.full(xy.shape[0], -float(altitude_m))])


def ned_to_mission(ned_m: np.ndarray) -> np.ndarray:
    """NED ``(m, 3)`` -> mission ``(m, 2)`` [x east, y north] (altitude dropped)."""
    ned = np.atleast_2d(np.asarray(ned_m, dtype=float))
    return np.column_stack([ned[:, 1], ned[:, 0]])


def plan_setpoints(
    trajectory: Any,
    t_s: np.ndarray,
    *,
    altitude_m: float,
    rate: np.ndarray | None = None,
    rate_dot_per_s: np.ndarray | None = None,
) -> Setpoints:
    """Setpoints of the BP at plan times ``t_s`` ``(m,)`` s (clamped to the plan), vectorised.

    ``rate`` = dt/dtau and ``rate_dot_per_s`` = d2t/dtau2 play the plan on a warped
    clock tau (see :mod:`gcs.link.playback`): the path is the same, the velocity
    feed-forward is ``C'(t) rate`` and the acceleration ``C''(t) rate^2 + C'(t) rate_dot``
    (chain rule); the yaw rate scales with ``rate``. Default: rate 1 (the plan's own clock).

    Where the speed is below 5 cm/s the heading is undefined; the yaw there is
    carried over from the nearest sample that has one (or 0 = north if none has).
    """
    t = np.atleast_1d(np.asarray(t_s, dtype=float))
    r = np.ones_like(t) if rate is None else np.broadcast_to(np.asarray(rate, dtype=float), t.shape)
    r_dot = np.zeros_like(t) if rate_dot_per_s is None else np.broadcast_to(np.asarray(rate_dot_per_s, dtype=float), t.shape)
    pos = trajectory.position(t)
    d1 = trajectory.velocity(t)
    vel = d1 * r[:, None]
    acc = trajectory.acceleration(t) * (r**2)[:, None] + d1 * r_dot[:, None]
    plan_speed = np.linalg.norm(d1, axis=1)
    heading_ok = plan_speed >= _MIN_SPEED_FOR_YAW_M_S
    yaw = _fill_undefined(yaw_from_psi(np.arctan2(d1[:, 1], d1[:, 0])), heading_ok)
    yaw_rate = np.where(heading_ok, -trajectory.turn_rate(t) * r, 0.0)
    zeros = np.zeros(t.shape[0])
    return Setpoints(
        position_ned_m=mission_to_ned(pos, altitude_m=altitude_m),
        velocity_ned_m_s=np.column_stack([vel[:, 1], vel[:, 0], zeros]),
        accel_ned_m_s2=np.column_stack([acc[:, 1], acc[:, 0], zeros]),
        yaw_rad=yaw,
        yaw_rate_rad_s=yaw_rate,
    )


def hold_setpoint(position_ned_m: np.ndarray, *, yaw_rad: float) -> Setpoints:
    """A position + yaw target with velocity, acceleration and yaw rate ignored."""
    pos = np.asarray(position_ned_m, dtype=float).reshape(1, 3)
    zeros = np.zeros((1, 3))
    return Setpoints(pos, zeros, zeros, np.array([float(yaw_rad)]), np.zeros(1), TYPE_MASK_POSITION_YAW)


def _fill_undefined(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    if not valid.any():
        return np.zeros_like(values)
    idx = np.arange(values.shape[0])
    last = np.maximum.accumulate(np.where(valid, idx, -1))
    first_valid = int(np.argmax(valid))
    return values[np.where(last < 0, first_valid, last)]


class LocalTangentPlane:
    """Mission plane (x east, y north, metres) <-> WGS-84 about a geodetic origin (pyproj aeqd)."""

    def __init__(self, *, lat_deg: float, lon_deg: float, alt_m: float = 0.0) -> None:
        if not (-90.0 <= lat_deg <= 90.0 and -180.0 <= lon_deg <= 180.0):
            raise ValueError(f"origin must have lat in [-90, 90] and lon in [-180, 180], got ({lat_deg}, {lon_deg})")
        self.lat_deg, self.lon_deg, self.alt_m = float(lat_deg), float(lon_deg), float(alt_m)
        local = CRS.from_proj4(f"+proj=aeqd +lat_0={lat_deg} +lon_0={lon_deg} +datum=WGS84 +units=m +no_defs")
        wgs84 = CRS.from_epsg(4326)
        self._to_geo = Transformer.from_crs(local, wgs84, always_xy=True)
        self._to_local = Transformer.from_crs(wgs84, local, always_xy=True)

    def to_geodetic(self, xy_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mission ``(m, 2)`` metres -> ``(lat_deg (m,), lon_deg (m,))``."""
        xy = np.atleast_2d(np.asarray(xy_m, dtype=float))
        lon, lat = self._to_geo.transform(xy[:, 0], xy[:, 1])
        return np.asarray(lat, dtype=float), np.asarray(lon, dtype=float)

    def to_mission(self, lat_deg: np.ndarray, lon_deg: np.ndarray) -> np.ndarray:
        """WGS-84 degrees ``(m,)`` -> mission ``(m, 2)`` metres."""
        x, y = self._to_local.transform(np.atleast_1d(lon_deg), np.atleast_1d(lat_deg))
        return np.column_stack([np.asarray(x, dtype=float), np.asarray(y, dtype=float)])


@dataclass(frozen=True)
class VehicleHome:
    """Where an autopilot's home is: WGS-84 (HOME_POSITION's latitude and longitude) and in its
    own LOCAL_NED frame (HOME_POSITION's x, y, z)."""

    lat_deg: float
    lon_deg: float
    ned_m: tuple[float, float, float]


class AboutHome:
    """The mission frame (about the mission's origin) -> an autopilot's own LOCAL_NED frame, tied to
    the globe at its home: a mission point's WGS-84 position, north and east of home on a tangent
    plane at home, plus home's local position; the height above home (the mission's altitude)
    plus home's local down. The planes at each home are kept (a home moves when the vehicle arms)."""

    def __init__(self, plane: LocalTangentPlane) -> None:
        self.plane = plane
        self._planes: dict[tuple[float, float], LocalTangentPlane] = {}

    def local_ned(self, position_ned_m: np.ndarray, home: VehicleHome) -> np.ndarray:
        """Mission-frame NED ``(3,)`` (down = minus the height above home) -> the autopilot's LOCAL_NED ``(3,)``."""
        key = (home.lat_deg, home.lon_deg)
        at_home = self._planes.get(key)
        if at_home is None:
            if len(self._planes) > 8:
                self._planes.clear()
            at_home = self._planes[key] = LocalTangentPlane(lat_deg=home.lat_deg, lon_deg=home.lon_deg)
        pos = np.asarray(position_ned_m, dtype=float).reshape(3)
        lat, lon = self.plane.to_geodetic(ned_to_mission(pos.reshape(1, 3)))
        east, north = at_home.to_mission(lat, lon)[0]
        return np.array([north + home.ned_m[0], east + home.ned_m[1], pos[2] + home.ned_m[2]])


class SetpointEncoder:
    """Builds the MAVLink message for one setpoint: LOCAL_NED, or GLOBAL_INT with a ``plane``;
    with a ``plane`` and ``home`` (a callable giving the autopilot's :class:`VehicleHome`, None while it is
    not known) LOCAL_NED in the autopilot's own frame about its home (:class:`AboutHome`), GLOBAL_INT
    while no home is known."""

    def __init__(self, mav: Any, *, plane: LocalTangentPlane | None = None,
                 home: Callable[[], VehicleHome | None] | None = None) -> None:
        self._mav = mav
        self.plane = plane
        self.home = home
        self._about = AboutHome(plane) if plane is not None and home is not None else None

    def encode(self, sp: Setpoints, *, time_boot_ms: int, target_system: int, target_component: int) -> Any:
        """Message for the first (only) row of ``sp``."""
        pos, vel, acc = sp.position_ned_m[0], sp.velocity_ned_m_s[0], sp.accel_ned_m_s2[0]
        yaw, yaw_rate = float(sp.yaw_rad[0]), float(sp.yaw_rate_rad_s[0])
        stamp = int(time_boot_ms) & 0xFFFFFFFF
        home = self.home() if self._about is not None and self.home is not None else None
        if home is not None and self._about is not None:
            pos = self._about.local_ned(pos, home)
        if self.plane is None or home is not None:
            return self._mav.set_position_target_local_ned_encode(
                stamp, target_system, target_component, MAV_FRAME_LOCAL_NED, sp.type_mask,
                *map(float, pos), *map(float, vel), *map(float, acc), yaw, yaw_rate,
            )
        lat, lon = self.plane.to_geodetic(ned_to_mission(pos.reshape(1, 3)))
        return self._mav.set_position_target_global_int_encode(
            stamp, target_system, target_component, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, sp.type_mask,
            int(round(lat[0] * 1e7)), int(round(lon[0] * 1e7)), float(-pos[2]),
            *map(float, vel), *map(float, acc), yaw, yaw_rate,
        )
