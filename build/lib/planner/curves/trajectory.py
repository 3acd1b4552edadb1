"""A planar BP trajectory in physical time: position, velocity, acceleration, heading."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.curves import bernstein


class Kinematics:
    """Heading, turn rate and speed from a curve's ``velocity`` and ``acceleration``."""

    def velocity(self, t_s: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def acceleration(self, t_s: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def heading_psi(self, t_s: np.ndarray) -> np.ndarray:
        """Heading psi ``(m,)`` in radians, counter-clockwise from +x (thesis eq. 3.1)."""
        vel = self.velocity(t_s)
        return np.arctan2(vel[:, 1], vel[:, 0])

    def turn_rate(self, t_s: np.ndarray) -> np.ndarray:
        """Turn rate omega ``(m,)`` in rad/s (eq. 3.6); 0 where the speed is 0."""
        vel = self.velocity(t_s)
        acc = self.acceleration(t_s)
        v2 = np.einsum("md,md->m", vel, vel)
        cross = vel[:, 0] * acc[:, 1] - acc[:, 0] * vel[:, 1]
        return np.divide(cross, v2, out=np.zeros_like(cross), where=v2 > 1e-12)

    def speed(self, t_s: np.ndarray) -> np.ndarray:
        """Speed ``(m,)`` in m/s."""
        return np.linalg.norm(self.velocity(t_s), axis=1)


@dataclass(frozen=True)
class Trajectory(Kinematics):
    """Degree-n planar BP on ``[0, duration_s]``; ``cpts`` is ``(n + 1, 2)`` metres (x east, y north)."""

    cpts: np.ndarray
    duration_s: float

    def __post_init__(self) -> None:
        pts = np.array(self.cpts, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 2:
            raise ValueError(f"trajectory needs (n + 1, 2) control points with n >= 1, got {pts.shape}")
        if not np.isfinite(pts).all():
            raise ValueError("trajectory control points must be finite")
        if not (np.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(f"trajectory duration must be > 0 s, got {self.duration_s}")
        pts.setflags(write=False)
        object.__setattr__(self, "cpts", pts)

    @property
    def degree(self) -> int:
        return self.cpts.shape[0] - 1

    def _s(self, t_s: np.ndarray) -> np.ndarray:
        return np.clip(np.atleast_1d(np.asarray(t_s, dtype=float)) / self.duration_s, 0.0, 1.0)

    def position(self, t_s: np.ndarray) -> np.ndarray:
        """Positions ``(m, 2)`` in metres at times ``t_s`` ``(m,)`` (clamped to the interval)."""
        return bernstein.evaluate(self.cpts, self._s(t_s))

    def velocity(self, t_s: np.ndarray) -> np.ndarray:
        """Velocities ``(m, 2)`` in m/s."""
        d1 = bernstein.derivative(self.cpts, duration_s=self.duration_s)
        return bernstein.evaluate(d1, self._s(t_s))

    def acceleration(self, t_s: np.ndarray) -> np.ndarray:
        """Accelerations ``(m, 2)`` in m/s^2 (zero for a degree-1 curve)."""
        d1 = bernstein.derivative(self.cpts, duration_s=self.duration_s)
        d2 = bernstein.derivative(d1, duration_s=self.duration_s)
        return bernstein.evaluate(d2, self._s(t_s))

    def tail(self, t_s: float) -> Trajectory:
        """The rest of the curve from plan time ``t_s``: the right piece of de Casteljau's split at
        ``s = t_s / duration_s`` (eq. 2.16), on ``[0, duration_s - t_s]``; ``tail(t)(u) == self(t + u)``."""
        if not (math.isfinite(t_s) and 0.0 <= t_s < self.duration_s):
            raise ValueError(f"tail needs 0 <= t_s < duration_s = {self.duration_s} s, got {t_s}")
        if t_s == 0.0:
            return self
        _, right = bernstein.split(self.cpts, t_s / self.duration_s)
        return Trajectory(right, self.duration_s - t_s)


def compass_heading_deg(psi_rad: np.ndarray) -> np.ndarray:
    """Compass heading in degrees clockwise from north, in [0, 360), from psi (docs/formats.md#frames-and-units)."""
    return np.mod(90.0 - np.degrees(psi_rad), 360.0)


def psi_from_compass(heading_deg: float) -> float:
    """psi in radians from a compass heading in degrees: ``psi = radians(90 - heading_deg)``."""
    return float(np.radians(90.0 - heading_deg))


@dataclass(frozen=True)
class CompositeTrajectory(Kinematics):
    """Segments flown one after the other: the same interface as :class:`Trajectory` across joins.

    ``segments[k]`` runs on plan times ``[starts_s[k], starts_s[k] + segments[k].duration_s]``;
    at a join the later segment is evaluated (C2 plans agree there to rounding).
    """

    segments: tuple[Trajectory, ...]

    def __post_init__(self) -> None:
        if not self.segments:
            raise ValueError("a composite trajectory needs at least one segment")
        object.__setattr__(self, "segments", tuple(self.segments))

    @classmethod
    def from_pieces(cls, pieces: list[tuple[np.ndarray, float]]) -> CompositeTrajectory:
        """From ``(control points (n + 1, 2), duration_s)`` pairs."""
        return cls(tuple(Trajectory(c, d) for c, d in pieces))

    @property
    def duration_s(self) -> float:
        return float(sum(s.duration_s for s in self.segments))

    @property
    def starts_s(self) -> np.ndarray:
        return np.concatenate([[0.0], np.cumsum([s.duration_s for s in self.segments])[:-1]])

    @property
    def degree(self) -> int:
        return max(s.degree for s in self.segments)

    def _each(self, t_s: np.ndarray, method: str) -> np.ndarray:
        t = np.clip(np.atleast_1d(np.asarray(t_s, dtype=float)), 0.0, self.duration_s)
        starts = self.starts_s
        k = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(self.segments) - 1)
        out = np.empty((len(t), 2))
        for idx in np.unique(k):  # a loop over the segments present, not over samples
            sel = k == idx
            out[sel] = getattr(self.segments[idx], method)(t[sel] - starts[idx])
        return out

    def position(self, t_s: np.ndarray) -> np.ndarray:
        """Positions ``(m, 2)`` in metres at plan times ``t_s`` ``(m,)`` (clamped to the plan)."""
        return self._each(t_s, "position")

    def velocity(self, t_s: np.ndarray) -> np.ndarray:
        return self._each(t_s, "velocity")

    def acceleration(self, t_s: np.ndarray) -> np.ndarray:
        return self._each(t_s, "acceleration")

    def tail(self, t_s: float) -> CompositeTrajectory:
        """The rest of the plan from plan time ``t_s``: the segment it falls in cut there, and the later ones."""
        if not (math.isfinite(t_s) and 0.0 <= t_s < self.duration_s):
            raise ValueError(f"tail needs 0 <= t_s < duration_s = {self.duration_s} s, got {t_s}")
        starts = self.starts_s
        k = int(np.clip(np.searchsorted(starts, t_s, side="right") - 1, 0, len(self.segments) - 1))
        local = t_s - starts[k]
        first = self.segments[k]
        if local >= first.duration_s * (1 - 1e-12):  # at the very end of a segment: start at the next
            return CompositeTrajectory(self.segments[k + 1:])
        return CompositeTrajectory((first.tail(local), *self.segments[k + 1:]))
