"""A forward-looking camera that reports detections as a perception pipeline would.

Frame: mission plane, metres, x east, y north; heading psi in radians
counter-clockwise from +x (docs/formats.md#frames-and-units). Cells are given as
centres, shape (n, 2).

Detection rate (docs/maths.md#sensor-model, thesis eq. 3.14-3.16), with eta the angle
between heading and line of sight and d the ground distance:

    r = (1 - (2 eta / fov)^2)^(alpha - 1) * (1 - ((2 d - dmin - dmax) / (dmax - dmin))^2)^(alpha - 1)

inside the field of view (|eta| <= fov / 2, dmin <= d <= dmax), 0 outside,
and 0 when the segment from the vehicle to the cell crosses an obstacle
(circle: segment-disc distance test; convex polygon: an endpoint inside or
an edge crossing). Per frame, the cell holding the target (the cell centre
nearest to it) is reported with p_D = r, every other cell with
p_F = false_alarm_ratio * r (thesis eq. 4.2-4.3); constants `p_detect` /
`p_false` replace r inside the visible field of view when given. This is an
implementation independent of `estimator`, so tests of the estimator against
it are not circular.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sitl_fixtures.errors import ConfigError


@dataclass(frozen=True, kw_only=True)
class CameraSpec:
    """Camera model: field of view (deg), ground range [m], Beta shape, false-alarm ratio."""

    fov_deg: float = 120.0
    range_min_m: float = 0.0
    range_max_m: float = 20.0
    shape_alpha: float = 3.0
    false_alarm_ratio: float = 0.1
    p_detect: float | None = None
    p_false: float | None = None

    def __post_init__(self) -> None:
        if not 0.0 < self.fov_deg <= 360.0:
            raise ConfigError(f"fov_deg must be in (0, 360], got {self.fov_deg!r}")
        if not 0.0 <= self.range_min_m < self.range_max_m:
            raise ConfigError(
                f"need 0 <= range_min_m < range_max_m, got {self.range_min_m!r} and {self.range_max_m!r}"
            )
        if not self.shape_alpha >= 1.0:
            raise ConfigError(f"shape_alpha must be >= 1, got {self.shape_alpha!r}")
        if not 0.0 <= self.false_alarm_ratio <= 1.0:
            raise ConfigError(f"false_alarm_ratio must be in [0, 1], got {self.false_alarm_ratio!r}")
        for name in ("p_detect", "p_false"):
            value = getattr(self, name)
            if value is not None and not 0.0 <= value <= 1.0:
                raise ConfigError(f"{name} must be in [0, 1] or None, got {value!r}")


@dataclass(frozen=True)
class Frame:
    """One camera frame: the time (s) and the reported cell centres, shape (k, 2)."""

    time_s: float
    detections: NDArray[np.float64]


def detection_rate(spec: CameraSpec, position_xy_m: ArrayLike, psi_rad: float,
                   cells_xy_m: ArrayLike) -> NDArray[np.float64]:
    """r (n,) of eq. 3.14-3.16 for cells (n, 2) seen from `position_xy_m` with heading psi."""
    cells = np.asarray(cells_xy_m, dtype=float)
    rel = cells - np.asarray(position_xy_m, dtype=float)
    d = np.hypot(rel[:, 0], rel[:, 1])
    eta = np.angle(np.exp(1j * (np.arctan2(rel[:, 1], rel[:, 0]) - psi_rad)))
    half_fov = math.radians(spec.fov_deg) / 2.0
    dmin, dmax = spec.range_min_m, spec.range_max_m
    inside = (np.abs(eta) <= half_fov) & (d >= dmin) & (d <= dmax)
    a1 = spec.shape_alpha - 1.0
    r_eta = np.clip(1.0 - (eta / half_fov) ** 2, 0.0, None) ** a1
    r_d = np.clip(1.0 - ((2.0 * d - dmin - dmax) / (dmax - dmin)) ** 2, 0.0, None) ** a1
    return np.where(inside, r_eta * r_d, 0.0)


def blocked_by_circles(start_xy: NDArray[np.float64], ends_xy: NDArray[np.float64],
                       circles: NDArray[np.float64]) -> NDArray[np.bool_]:
    """(n,) True where the segment start -> end_i comes within radius of a circle (cx, cy, r)."""
    if circles.size == 0:
        return np.zeros(len(ends_xy), dtype=bool)
    seg = ends_xy - start_xy  # (n, 2)
    to_c = circles[:, :2] - start_xy  # (m, 2)
    seg_len2 = np.maximum(np.sum(seg * seg, axis=1), 1e-300)  # (n,)
    # Parameter of the point of each segment closest to each centre, clamped to the segment.
    t = np.clip((seg @ to_c.T) / seg_len2[:, None], 0.0, 1.0)  # (n, m)
    closest = start_xy + t[:, :, None] * seg[:, None, :]
    dist2 = np.sum((closest - circles[None, :, :2]) ** 2, axis=-1)
    return np.any(dist2 < circles[None, :, 2] ** 2, axis=1)


def _cross(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def blocked_by_polygon(start_xy: NDArray[np.float64], ends_xy: NDArray[np.float64],
                       vertices: NDArray[np.float64]) -> NDArray[np.bool_]:
    """(n,) True where the segment start -> end_i meets the convex polygon (k, 2)."""
    if _cross(vertices[1] - vertices[0], vertices[2] - vertices[1]) < 0:
        vertices = vertices[::-1]  # make it counter-clockwise
    edges_a = vertices
    edges_b = np.roll(vertices, -1, axis=0)
    edge = edges_b - edges_a  # (k, 2)

    def inside(points: NDArray[np.float64]) -> NDArray[np.bool_]:
        side = _cross(edge[None, :, :], points[:, None, :] - edges_a[None, :, :])
        return np.all(side >= 0.0, axis=1)

    seg = ends_xy - start_xy  # (n, 2)
    # Proper crossing of segment i with edge j: both straddle tests.
    d1 = _cross(seg[:, None, :], edges_a[None] - start_xy)
    d2 = _cross(seg[:, None, :], edges_b[None] - start_xy)
    d3 = _cross(edge[None], start_xy - edges_a[None])
    d4 = _cross(edge[None], ends_xy[:, None, :] - edges_a[None])
    crossing = np.any((d1 * d2 <= 0.0) & (d3 * d4 <= 0.0) & ((d1 != d2) | (d3 != d4)), axis=1)
    return crossing | inside(ends_xy) | inside(start_xy[None, :])[0]


class SimulatedCamera:
    """A camera watching a hidden target among candidate cells; deterministic from `rng`."""

    def __init__(
        self,
        spec: CameraSpec,
        target_xy_m: ArrayLike,
        rng: np.random.Generator,
        *,
        circles: Sequence[tuple[float, float, float]] = (),
        polygons: Sequence[ArrayLike] = (),
        target_speed_max_m_s: float = 0.0,
        bounds_m: tuple[float, float, float, float] | None = None,
    ) -> None:
        target = np.asarray(target_xy_m, dtype=float)
        if target.shape != (2,) or not np.all(np.isfinite(target)):
            raise ConfigError(f"target_xy_m must be a finite [x, y], got {target_xy_m!r}")
        self.spec = spec
        self._rng = rng
        self._target = target.copy()
        self._circles = np.asarray(circles, dtype=float).reshape(-1, 3)
        if np.any(self._circles[:, 2] < 0):
            raise ConfigError(f"circle radii must be >= 0, got {self._circles[:, 2].tolist()}")
        self._polygons = [np.asarray(p, dtype=float) for p in polygons]
        for poly in self._polygons:
            if poly.ndim != 2 or poly.shape[1] != 2 or len(poly) < 3:
                raise ConfigError(f"a polygon needs (k >= 3, 2) vertices, got shape {poly.shape}")
        if not target_speed_max_m_s >= 0.0:
            raise ConfigError(f"target_speed_max_m_s must be >= 0, got {target_speed_max_m_s!r}")
        self._speed = float(target_speed_max_m_s)
        self._bounds = bounds_m
        self._time_s: float | None = None

    @property
    def target_xy_m(self) -> NDArray[np.float64]:
        """The hidden target's current position (a copy)."""
        return self._target.copy()

    def visible(self, position_xy_m: ArrayLike, cells_xy_m: ArrayLike) -> NDArray[np.bool_]:
        """(n,) True for cells whose line of sight from the vehicle crosses no obstacle."""
        start = np.asarray(position_xy_m, dtype=float)
        cells = np.asarray(cells_xy_m, dtype=float)
        blocked = blocked_by_circles(start, cells, self._circles)
        for poly in self._polygons:
            blocked |= blocked_by_polygon(start, cells, poly)
        return ~blocked

    def probabilities(self, position_xy_m: ArrayLike, psi_rad: float,
                      cells_xy_m: ArrayLike) -> NDArray[np.float64]:
        """Report probability (n,) per cell: p_D at the target's cell, p_F elsewhere."""
        cells = np.asarray(cells_xy_m, dtype=float)
        if cells.ndim != 2 or cells.shape[1] != 2:
            raise ConfigError(f"cells_xy_m must have shape (n, 2), got {cells.shape}")
        r = detection_rate(self.spec, position_xy_m, psi_rad, cells)
        r = np.where(self.visible(position_xy_m, cells), r, 0.0)
        spec = self.spec
        p_d = r if spec.p_detect is None else np.where(r > 0, spec.p_detect, 0.0)
        if spec.p_false is not None:
            p_f = np.where(r > 0, spec.p_false, 0.0)
        else:
            p_f = spec.false_alarm_ratio * p_d
        is_target = np.zeros(len(cells), dtype=bool)
        is_target[self.target_cell(cells)] = True
        return np.where(is_target, p_d, p_f)

    def target_cell(self, cells_xy_m: ArrayLike) -> int:
        """Index of the cell centre nearest to the target."""
        cells = np.asarray(cells_xy_m, dtype=float)
        return int(np.argmin(np.sum((cells - self._target) ** 2, axis=1)))

    def observe(self, position_xy_m: ArrayLike, psi_rad: float, cells_xy_m: ArrayLike,
                *, time_s: float) -> Frame:
        """One frame at `time_s`: moves a moving target first, then draws the reports."""
        self._move_target(time_s)
        cells = np.asarray(cells_xy_m, dtype=float)
        p = self.probabilities(position_xy_m, psi_rad, cells)
        hits = self._rng.random(len(cells)) < p
        return Frame(time_s=float(time_s), detections=cells[hits].copy())

    def _move_target(self, time_s: float) -> None:
        last, self._time_s = self._time_s, float(time_s)
        if self._speed == 0.0 or last is None or time_s <= last:
            return
        heading = self._rng.uniform(-math.pi, math.pi)
        step = self._speed * (time_s - last)
        moved = self._target + step * np.array([math.cos(heading), math.sin(heading)])
        if self._bounds is not None:
            x_min, x_max, y_min, y_max = self._bounds
            moved = np.clip(moved, [x_min, y_min], [x_max, y_max])
        self._target = moved
