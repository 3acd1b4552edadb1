"""Playing a BP from and to a standstill without leaving its path: a clock warp.

A vehicle waiting at the start point cannot jump to the plan's start speed
(the fake and a real multirotor have an acceleration limit), and stopping dead
at the last point overshoots it. Instead of a run-in off the certified path,
the plan is played on a warped clock: flight time tau maps to plan time
t = s(tau) with dt/dtau ramping linearly 0 -> 1 over ``ramp_in_s`` and 1 -> 0 over
``ramp_out_s``. The vehicle flies exactly the planned curve, never faster than
planned (speed = |C'(t)| dt/dtau <= |C'(t)|), so the plan's speed, turn-rate
(omega scales by dt/dtau too) and clearance certificates still hold; it only
takes ``(ramp_in_s + ramp_out_s) / 2`` longer.

Ramp lengths come from the plan's end speeds and a gentle acceleration:
``ramp = v / accel`` (the added acceleration along the path is ``C' d2t/dtau2``).
After its ramp in, a plan runs ``ramp_in_s / 2`` behind its flight clock; a team's plans are
played with common ramps (:meth:`TimeWarp.common_ramps`: the longest of the team's), so the
same flight time is the same plan time on every vehicle.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

RAMP_ACCEL_M_S2 = 2.0  # the acceleration along the path the ramps ask for (PlanSource's default)


class TimedCurve(Protocol):
    """What a warp needs of a plan: its length (s) and its speed (m/s) at plan times ``(m,)``."""

    @property
    def duration_s(self) -> float: ...

    def speed(self, t_s: np.ndarray, /) -> np.ndarray: ...


@dataclass(frozen=True)
class TimeWarp:
    """t = s(tau) on ``[0, total_s]``; ``duration_s`` is the plan's, ramps in flight seconds."""

    duration_s: float
    ramp_in_s: float = 0.0
    ramp_out_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("duration_s", "ramp_in_s", "ramp_out_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"TimeWarp.{name} must be finite and >= 0, got {value}")
        if self.duration_s <= 0:
            raise ValueError(f"TimeWarp.duration_s must be > 0, got {self.duration_s}")
        if (self.ramp_in_s + self.ramp_out_s) / 2 > self.duration_s:
            raise ValueError(
                f"ramps ({self.ramp_in_s:.2f} s + {self.ramp_out_s:.2f} s) / 2 exceed the plan's {self.duration_s:.2f} s"
            )

    @classmethod
    def for_plan(cls, trajectory: TimedCurve, *, accel_m_s2: float | None) -> TimeWarp:
        """Ramps sized for the plan's start and end speeds at ``accel_m_s2`` (None: no ramps)."""
        duration = float(trajectory.duration_s)
        if accel_m_s2 is None:
            return cls(duration)
        if not (math.isfinite(accel_m_s2) and accel_m_s2 > 0):
            raise ValueError(f"accel_m_s2 must be > 0 (or None for no ramps), got {accel_m_s2}")
        speeds = trajectory.speed(np.array([0.0, duration]))
        ramp_in, ramp_out = (float(v) / accel_m_s2 for v in speeds)
        excess = (ramp_in + ramp_out) / 2 / duration
        if excess > 0.5:  # keep at least half the plan at full speed
            ramp_in, ramp_out = ramp_in * 0.5 / excess, ramp_out * 0.5 / excess
        return cls(duration, ramp_in, ramp_out)

    @classmethod
    def common_ramps(cls, trajectories: Iterable[TimedCurve], *,
                     accel_m_s2: float = RAMP_ACCEL_M_S2) -> tuple[float, float]:
        """``(ramp_in_s, ramp_out_s)`` for plans flown on one clock: each the longest of the plans'
        own (:meth:`for_plan`), so each plan's ramp asks at most ``accel_m_s2`` of it and
        ``TimeWarp(duration, *ramps)`` maps one flight time to one plan time for all of them;
        shortened together, as :meth:`for_plan` does, to keep at least half the shortest plan at
        full speed."""
        warps = [cls.for_plan(t, accel_m_s2=accel_m_s2) for t in trajectories]
        if not warps:
            raise ValueError("common_ramps needs at least one plan")
        ramp_in = max(w.ramp_in_s for w in warps)
        ramp_out = max(w.ramp_out_s for w in warps)
        excess = (ramp_in + ramp_out) / 2 / min(w.duration_s for w in warps)
        if excess > 0.5:
            ramp_in, ramp_out = ramp_in * 0.5 / excess, ramp_out * 0.5 / excess
        return ramp_in, ramp_out

    @property
    def total_s(self) -> float:
        """Flight seconds to play the whole plan."""
        return self.duration_s + (self.ramp_in_s + self.ramp_out_s) / 2

    def evaluate(self, tau_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(t (m,), dt/dtau (m,), d2t/dtau2 (m,) 1/s)`` at flight times ``tau_s`` (clamped)."""
        tau = np.clip(np.atleast_1d(np.asarray(tau_s, dtype=float)), 0.0, self.total_s)
        t_in, t_out, end = self.ramp_in_s, self.ramp_out_s, self.total_s
        in_ramp = tau < t_in
        out_ramp = tau > end - t_out
        left = end - tau
        t = np.where(in_ramp, tau**2 / (2 * t_in) if t_in > 0 else 0.0, tau - t_in / 2)
        t = np.where(out_ramp, self.duration_s - left**2 / (2 * t_out) if t_out > 0 else self.duration_s, t)
        rate = np.where(in_ramp, tau / t_in if t_in > 0 else 1.0, 1.0)
        rate = np.where(out_ramp, left / t_out if t_out > 0 else 1.0, rate)
        rate_dot = np.where(in_ramp, 1.0 / t_in if t_in > 0 else 0.0, 0.0)
        rate_dot = np.where(out_ramp, -1.0 / t_out if t_out > 0 else 0.0, rate_dot)
        return np.clip(t, 0.0, self.duration_s), rate, rate_dot
