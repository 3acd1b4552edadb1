"""Adaptive search: the live target map replans the flight (receding horizon, :mod:`planner.replanning.receding`).

:class:`AdaptiveSearch` owns the map of one search and the plan being flown.
Feed it camera scans and the mission time; :meth:`AdaptiveSearch.step`
returns a new certified plan when a replan is due and pays off, else None.
The same object drives ``gcs simulate --closed-loop`` and ``gcs fly --adaptive``.

Mission time 0 is the start of the first plan. A replan's curve starts at its
switch time (``now + lead_s``): the caller flies the old plan up to then and
the new one after, which is continuous in position and velocity there.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from estimator import priors
from estimator.map import ProbabilityMap, Scan
from planner.formats.mission import Mission, UnknownTarget
from planner.program.context import Context, build_context
from planner.replanning.receding import (
    PlanCurve,
    Replan,
    ReplanError,
    ReplanRecord,
    ReplanSettings,
    replan,
)
from planner.replanning.searchmap import UndetectedMap


@dataclass(frozen=True)
class VehicleState:
    """Where the vehicle is (mission frame): position ``(2,)`` m, velocity ``(2,)`` m/s.

    Used to report how far the vehicle is from the plan at a replan; the join
    itself is on the plan (the vehicle tracks it), so the new plan starts
    exactly where the old one is at the switch time.
    """

    position_m: np.ndarray
    velocity_m_s: np.ndarray


def mission_map(
    mission: Mission, *, context: Context | None = None, p_detect: float | None = None,
    p_false: float | None = None,
) -> ProbabilityMap:
    """The mission's map before any scan: its prior, moving-target prediction for ``unknown``.

    The grid, obstacles, camera and prior are the planner's own (``context``, built from the
    mission when None), so the map scans update is the map the plan was optimised on. A
    mission without a target (a ``length`` or ``none`` objective) starts from a uniform prior
    over the free cells: nothing is known of where a target would be. ``p_detect`` /
    ``p_false``: the correction model (None: the sensor's p_D = r, p_F = ratio * p_D).
    """
    ctx = context if context is not None else build_context(mission)
    prior = ctx.prior if ctx.prior is not None else priors.uniform(ctx.grid, ctx.free)
    t = mission.target
    speed = t.speed_max_m_s if isinstance(t, UnknownTarget) else None
    return ProbabilityMap.from_prior(ctx.grid, prior, sensor=ctx.sensor, obstacles=ctx.obstacles,
                                     target_speed_max_m_s=speed, p_detect=p_detect, p_false=p_false)


def map_entropy(flat: np.ndarray) -> float:
    """Shannon entropy of a map ``(N,)`` in nats (0 log 0 = 0)."""
    p = flat[flat > 0]
    return float(-(p @ np.log(p)))


class ReplanTrigger:
    """When a replan is due (docs/maths.md, "When"): the one rule of every adaptive controller.

    Due every ``settings.period_s`` since the last replan (``period``), or earlier, but not
    within ``min_interval_s`` of it, when the map's entropy moved by ``entropy_change_nats``
    (``entropy``) or its peak by ``peak_change`` (``peak``); never when the switch
    (``time_s + lead_s``) falls within ``min_horizon_s`` of the mission's end ``duration_s``.
    Times are mission (plan) seconds, maps flat ``(N,)``; ``map_flat`` is the map at time 0.
    """

    def __init__(self, settings: ReplanSettings, *, duration_s: float, map_flat: np.ndarray) -> None:
        self.settings = settings
        self.duration_s = float(duration_s)
        self.last_s = 0.0
        self.last_entropy = map_entropy(map_flat)
        self.last_peak = float(map_flat.max())

    def due(self, time_s: float, map_flat: np.ndarray) -> str | None:
        """``period``, ``entropy`` or ``peak`` when a replan is due at ``time_s`` on ``map_flat``, else None."""
        s = self.settings
        if time_s + s.lead_s > self.duration_s - s.min_horizon_s:
            return None
        since = time_s - self.last_s
        if since >= s.period_s:
            return "period"
        if since < s.min_interval_s:
            return None
        if abs(map_entropy(map_flat) - self.last_entropy) >= s.entropy_change_nats:
            return "entropy"
        if abs(float(map_flat.max()) - self.last_peak) >= s.peak_change:
            return "peak"
        return None

    def replanned(self, time_s: float, map_flat: np.ndarray) -> None:
        """A replan was tried at ``time_s`` on ``map_flat`` (accepted or not): the next is measured from it."""
        self.last_s = float(time_s)
        self.last_entropy = map_entropy(map_flat)
        self.last_peak = float(map_flat.max())


class AdaptiveSearch:
    """Receding-horizon search over a live map.

    ``plan``: the plan flown from mission time 0 (a :class:`PlanCurve`).
    ``search_map``: the map scans update; None builds one from the mission's
    prior (a moving target for ``target.kind == "unknown"``), with ``p_detect``
    / ``p_false`` as the correction model (None: the sensor's p_D = r,
    p_F = ratio * p_D). ``solver`` computes a replan as :func:`planner.replanning.receding.replan` does,
    without its context argument (``gcs fly --adaptive`` passes a worker process's); None
    replans on the caller's thread. ``records`` lists every replan tried.
    """

    def __init__(
        self,
        mission: Mission,
        plan: PlanCurve,
        *,
        search_map: ProbabilityMap | None = None,
        settings: ReplanSettings | None = None,
        p_detect: float | None = None,
        p_false: float | None = None,
        context: Context | None = None,
        solver: Callable[..., Replan] | None = None,
    ) -> None:
        if mission.target is None:
            raise ReplanError("adaptive search needs a mission with a target")
        self.mission = mission
        self.context = context if context is not None else build_context(mission)
        self.settings = settings if settings is not None else ReplanSettings()
        # replan(**kwargs) without the context: a worker process (gcs.adaptive.worker), or here
        self._solve: Callable[..., Replan] = (
            solver if solver is not None else (lambda **kw: replan(self.context, **kw)))
        if search_map is None:
            search_map = mission_map(mission, context=self.context, p_detect=p_detect, p_false=p_false)
        self.map = search_map
        self.undetected = UndetectedMap(
            search_map.grid, search_map.flat, sensor=search_map.sensor, obstacles=search_map.obstacles,
            target_speed_max_m_s=search_map.target_speed_max_m_s, p_detect=search_map.p_detect,
            p_false=search_map.p_false, time_s=search_map.time_s)
        self.plan: PlanCurve = plan
        self.plan_start_s = 0.0
        self.records: list[ReplanRecord] = []
        self.trigger = ReplanTrigger(self.settings, duration_s=mission.nominal_duration_s,
                                     map_flat=self.planning_map)
        self._state_gap_m: float | None = None

    def observe(self, scans: Iterable[Scan]) -> None:
        """Assimilate scans (in time order; predicts a moving target up to each)."""
        for scan in scans:
            self.map.assimilate(scan)  # first: a bad scan raises here, before either map changes
            self.undetected.assimilate(scan)

    @property
    def planning_map(self) -> np.ndarray:
        """The map ``(N,)`` replans are computed on and the triggers watch (``settings.plan_on``)."""
        return self.undetected.flat if self.settings.plan_on == "undetected" else self.map.flat

    def due(self, time_s: float) -> str | None:
        """Why a replan is due at mission time ``time_s`` (``period``, ``entropy``, ``peak``), or None."""
        return self.trigger.due(time_s, self.planning_map)

    def step(
        self, time_s: float, scans: Iterable[Scan] = (), vehicle: VehicleState | None = None,
    ) -> Replan | None:
        """Assimilate ``scans``, then replan if due; returns the accepted replan or None.

        The map is advanced to ``time_s`` (prediction for a moving target)
        before a replan. A rejected replan is recorded and the old plan stays.
        """
        self.observe(scans)
        if time_s > self.map.time_s:
            self.map.advance_to(time_s)
        if time_s > self.undetected.time_s:
            self.undetected.advance_to(time_s)
        reason = self.due(time_s)
        if reason is None:
            return None
        switch = time_s + self.settings.lead_s
        if vehicle is not None:
            here = np.asarray(self.plan.position(np.array([time_s - self.plan_start_s])))[0]
            self._state_gap_m = float(np.linalg.norm(np.asarray(vehicle.position_m, dtype=float) - here))
        flat = self.planning_map
        result = self._solve(map_flat=flat, current=self.plan, plan_start_s=self.plan_start_s, switch_s=switch,
                             reason=reason, settings=self.settings)
        self.records.append(result.record)
        self.trigger.replanned(time_s, flat)
        if not result.accepted:
            return None
        self.plan = result.trajectory
        self.plan_start_s = result.start_s
        return result

    @property
    def vehicle_gap_m(self) -> float | None:
        """Distance from the vehicle to the plan at the last replan given a vehicle state (None before)."""
        return self._state_gap_m

    def position(self, time_s: np.ndarray) -> np.ndarray:
        """Planned positions ``(m, 2)`` at mission times ``(m,)`` on the current plan (clamped to its end)."""
        return np.asarray(self.plan.position(np.asarray(time_s, dtype=float) - self.plan_start_s))

    def velocity(self, time_s: np.ndarray) -> np.ndarray:
        """Planned velocities ``(m, 2)`` at mission times ``(m,)`` on the current plan."""
        return np.asarray(self.plan.velocity(np.asarray(time_s, dtype=float) - self.plan_start_s))
