"""Flat-earth conversion between WGS-84 and the local NED frame about home.

The fake linearises WGS-84 at home (a local tangent plane): with phi0 the home
latitude, a = 6378137 m and e^2 = 6.69437999014e-3,

    M = a (1 - e^2) / (1 - e^2 sin^2 phi0)^(3/2)   (meridian radius)
    N = a / (1 - e^2 sin^2 phi0)^(1/2)             (prime-vertical radius)
    north = M * (lat - lat0) [rad],  east = N cos(phi0) * (lon - lon0) [rad],
    down  = -(alt - alt0).

Over a few hundred metres this agrees with an exact geodetic transform to
millimetres; it is the approximation PX4's map_projection makes too.
Arrays broadcast: any leading shape, last axis of size 3 for NED points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

WGS84_A_M = 6378137.0
WGS84_E2 = 6.69437999014e-3


@dataclass(frozen=True)
class FlatEarth:
    """A local tangent plane at (lat0_deg, lon0_deg, alt0_m AMSL)."""

    lat0_deg: float
    lon0_deg: float
    alt0_m: float

    @property
    def _radii_m(self) -> tuple[float, float]:
        s2 = np.sin(np.radians(self.lat0_deg)) ** 2
        w = 1.0 - WGS84_E2 * s2
        meridian = WGS84_A_M * (1.0 - WGS84_E2) / w**1.5
        east = WGS84_A_M / np.sqrt(w) * np.cos(np.radians(self.lat0_deg))
        return float(meridian), float(east)

    def to_ned(self, lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike) -> NDArray[np.float64]:
        """NED metres, shape (..., 3), of geodetic points (degrees, metres AMSL)."""
        meridian, east = self._radii_m
        north_m = np.radians(np.asarray(lat_deg, dtype=float) - self.lat0_deg) * meridian
        east_m = np.radians(np.asarray(lon_deg, dtype=float) - self.lon0_deg) * east
        down_m = self.alt0_m - np.asarray(alt_m, dtype=float)
        return np.stack(np.broadcast_arrays(north_m, east_m, down_m), axis=-1)

    def to_geodetic(
        self, ned_m: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """(lat_deg, lon_deg, alt_m AMSL) of NED points of shape (..., 3)."""
        ned = np.asarray(ned_m, dtype=float)
        meridian, east = self._radii_m
        lat = self.lat0_deg + np.degrees(ned[..., 0] / meridian)
        lon = self.lon0_deg + np.degrees(ned[..., 1] / east)
        alt = self.alt0_m - ned[..., 2]
        return lat, lon, alt
