"""Settings of receding-horizon replanning (:mod:`planner.replanning.receding`) and its one error."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from planner.errors import ReplanError

PLAN_MAPS = ("undetected", "posterior")  # ReplanSettings.plan_on
OBJECTIVES = ("frames", "rate")  # ReplanSettings.objective


@dataclass(frozen=True, kw_only=True)
class ReplanSettings:
    """When and how to replan. Times in seconds, entropy in nats, peak as a probability.

    A replan is due every ``period_s``, or earlier (but not within
    ``min_interval_s`` of the last one) when the map's entropy has changed by
    ``entropy_change_nats`` or its peak probability by ``peak_change`` since
    the last replan. None within ``min_horizon_s`` of the mission's end.

    ``plan_on`` is the map a replan's J is computed on (and the triggers
    watch): ``"undetected"`` (default), where the target is given that it has
    not been detected yet (:mod:`planner.replanning.searchmap`), which maximises the
    chance of a first detection and does not chase false detections; or
    ``"posterior"``, the live map itself, which flies back over detections to
    confirm them.

    ``objective`` is the J a replan minimises over its horizon: ``"frames"``
    (default), the map's own forecast of a miss over the remaining frames, a
    moving target random-walking between them (:mod:`planner.program.frame_objective`);
    or ``"rate"``, the planner's J (thesis eq. 4.17, a target held still).

    ``window_segments`` (default 4): a replan re-optimises that many segments
    of ``segment_s`` seconds of the committed plan from the switch, starting
    from the committed stretch itself, and rejoins the committed tail C2
    (:mod:`planner.replanning.window`); its J and the committed plan's are over
    the whole remaining time on the same map, evaluated on sampled poses, so a
    replan is flown only when it is certified and better. ``segment_s`` None is
    the offline planner's segment length for the mission (one per lane or
    turn of path). The cost of a replan grows with the window, not with the
    remaining flight. None: the one-curve replan below (the rest of the flight
    as one degree-``degree`` curve, and the ``rejoin_s`` piece).

    ``horizon_s`` (one-curve replan only): a fixed horizon with a free end
    (J over the horizon only); None: to the mission's end.

    ``rejoin_s`` (one-curve replan, frames objective only): each replan also tries a piece of
    that length that rejoins the plan with its position and velocity and keeps
    the plan's tail (so a composite plan's coverage is kept where one curve
    cannot follow it); the better J over the remaining time is taken. None:
    only the curve to the horizon's end. Not with a ``horizon_s`` short of the
    mission's end (its J would not cover the same time).
    """

    period_s: float = 4.0
    min_interval_s: float = 1.0
    entropy_change_nats: float = 0.5
    peak_change: float = 0.05
    horizon_s: float | None = None
    min_horizon_s: float = 3.0
    degree: int = 6
    hull_degree: int | None = None
    max_evaluations: int = 120
    time_budget_s: float = 0.08
    lead_s: float = 0.0
    accel_max_m_s2: float | None = None
    rejoin_s: float | None = 4.0
    plan_on: str = "undetected"
    objective: str = "frames"
    window_segments: int | None = 4
    segment_s: float | None = None

    def __post_init__(self) -> None:
        for name in ("period_s", "min_interval_s", "entropy_change_nats", "peak_change", "min_horizon_s",
                     "time_budget_s", "lead_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
                raise ReplanError(f"{name} must be a finite number >= 0, got {value!r}")
        if self.period_s <= 0:
            raise ReplanError(f"period_s must be > 0 s, got {self.period_s}")
        if self.accel_max_m_s2 is not None and not (
                isinstance(self.accel_max_m_s2, int | float) and math.isfinite(self.accel_max_m_s2)
                and self.accel_max_m_s2 > 0):
            raise ReplanError(f"accel_max_m_s2 must be > 0 m/s^2 or None, got {self.accel_max_m_s2!r}")
        if self.rejoin_s is not None and not (isinstance(self.rejoin_s, int | float) and not isinstance(self.rejoin_s, bool)
                                              and math.isfinite(self.rejoin_s) and self.rejoin_s > 0):
            raise ReplanError(f"rejoin_s must be > 0 s or None, got {self.rejoin_s!r}")
        if self.horizon_s is not None and not (math.isfinite(self.horizon_s) and self.horizon_s > 0):
            raise ReplanError(f"horizon_s must be > 0 s or None (to the mission's end), got {self.horizon_s!r}")
        if isinstance(self.degree, bool) or not isinstance(self.degree, int) or not 3 <= self.degree <= 30:
            raise ReplanError(f"degree must be an integer from 3 to 30, got {self.degree!r}")
        if self.hull_degree is not None and (
                isinstance(self.hull_degree, bool) or not isinstance(self.hull_degree, int)
                or self.hull_degree < 2 * self.degree - 2):
            raise ReplanError(f"hull_degree must be None or an integer >= 2 * degree - 2 = {2 * self.degree - 2}, "
                              f"got {self.hull_degree!r}")
        if self.window_segments is not None and (
                isinstance(self.window_segments, bool) or not isinstance(self.window_segments, int)
                or not 1 <= self.window_segments <= 64):
            raise ReplanError(f"window_segments must be an integer from 1 to 64 or None, got {self.window_segments!r}")
        if self.segment_s is not None and (
                isinstance(self.segment_s, bool) or not isinstance(self.segment_s, int | float)
                or not math.isfinite(self.segment_s) or self.segment_s <= 0):
            raise ReplanError(f"segment_s must be > 0 s or None (the mission's segment length), got {self.segment_s!r}")
        if self.objective not in OBJECTIVES:
            raise ReplanError(f"objective must be one of {list(OBJECTIVES)}, got {self.objective!r}")
        if self.plan_on not in PLAN_MAPS:
            raise ReplanError(f"plan_on must be one of {list(PLAN_MAPS)}, got {self.plan_on!r}")
        if isinstance(self.max_evaluations, bool) or not isinstance(self.max_evaluations, int) or self.max_evaluations < 1:
            raise ReplanError(f"max_evaluations must be an integer >= 1, got {self.max_evaluations!r}")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ReplanSettings:
        """Settings from a dict (e.g. a JSON file); a misspelled key is rejected by name."""
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(data) - known)
        if unknown:
            raise ReplanError(f"unknown replan setting(s) {unknown}; known: {sorted(known)}")
        return cls(**data)


class PlanCurve(Protocol):
    """What a replan needs of the plan being flown: its length and its state at plan times."""

    @property
    def duration_s(self) -> float: ...

    def position(self, t_s: np.ndarray) -> np.ndarray: ...

    def velocity(self, t_s: np.ndarray) -> np.ndarray: ...
