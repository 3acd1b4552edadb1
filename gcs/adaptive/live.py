"""Adaptive flights of the service: a worker thread replans the streamed plan from the live map.

The vehicle's process runs one :class:`LiveReplanner` beside the flight. It is fed
*map snapshots* (the service's map of the mission after each scan it ingested, as
flat values ``(n * n,)`` with a version, the scan's id) and reads the vehicle's
*measured* state from telemetry. A replan is due every ``period_s`` of plan time, or
earlier when the map's entropy or peak moved by the set amount (the rule of
:class:`planner.ReplanTrigger`, which ``gcs fly --adaptive`` follows too); its thread has
:func:`planner.replanning.receding.replan` (warm-started from the remaining plan, certified before use) computed by a ``solver``,
in flight a worker process (:mod:`gcs.adaptive.worker`) so that the setpoint
streamer's thread never waits for the interpreter lock, and an accepted curve is spliced
into the :class:`SplicedPlan` the streamer plays from the switch time ``now + lead_s`` on.

The join (docs/operator.md#adaptive-flights): the new curve starts with the position
and velocity of the curve it replaces at the switch time, so the setpoint stream is
continuous (C1). Which curve it replaces depends on how far the vehicle is from the
plan *now* (measured minus planned, position and velocity):

- within ``JoinTolerance`` (the vehicle tracks the plan): the plan itself (``join_mode:
  "plan"``); the stream has no step at the join;
- beyond it (pushed off by wind, a hold, a slow autopilot): the plan *rebased* on the
  measured state (:class:`RebasedPlan`: the current gap carried to the switch time and
  faded out over ``JOIN_BLEND_S``), ``join_mode: "measured"``. The new curve then
  starts where the vehicle is heading, and the stream steps by that gap at the join,
  on purpose: the vehicle is not where the old setpoints are.

Every attempt gives a record (a dict, JSON-ready): why, J before and after, time
taken, accepted or why not, the join time and mode, the measured gaps, the stream's
step at the join; ``on_record`` receives each one (the child sends it to the service).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs.adaptive.controller import SplicedPlan
from gcs.flight import FlightProgress, Phase
from planner import (
    Context,
    Mission,
    PlanFile,
    Replan,
    ReplanError,
    ReplanSettings,
    ReplanTrigger,
    build_context,
    map_entropy,
    replan,
)

_log = logging.getLogger(__name__)

JOIN_BLEND_S = 4.0  # plan seconds over which a rebased plan fades the measured gap out
STATE_MAX_AGE_S = 1.0  # wall seconds: an older position report is no measurement
DEFAULT_LEAD_S = 1.0  # plan seconds from "now" to the switch: the replan's time, times the time scale, must fit


@dataclass(frozen=True)
class JoinTolerance:
    """How far (m, m/s) the measured state may be from the plan's for a join on the plan."""

    position_m: float = 5.0
    velocity_m_s: float = 3.0


@dataclass(frozen=True)
class MeasuredState:
    """The vehicle in the mission frame: position ``(2,)`` m, velocity ``(2,)`` m/s, heading psi (rad, CCW from +x)."""

    position_m: np.ndarray
    velocity_m_s: np.ndarray
    psi_rad: float


def measured_state(state: Any, plane: Any | None, *, now_s: float | None = None) -> MeasuredState | None:
    """The measured state from a :class:`gcs.link.telemetry.VehicleState`, or None when unknown or stale.

    Local NED telemetry (x = east, y = north) without a ``plane``; with one, the global
    position projected into the mission frame. Velocity is NED's east and north.
    """
    now = time.monotonic() if now_s is None else now_s
    if state.velocity_ned_m_s is None or state.yaw_rad is None:
        return None
    if plane is None:
        if state.position_ned_m is None or state.position_time_s is None:
            return None
        stamp = state.position_time_s
        xy = np.array([float(state.position_ned_m[1]), float(state.position_ned_m[0])])
    else:
        if state.lat_deg is None or state.lon_deg is None or state.global_time_s is None:
            return None
        stamp = state.global_time_s
        xy = plane.to_mission(np.array([state.lat_deg]), np.array([state.lon_deg]))[0]
    if now - stamp > STATE_MAX_AGE_S:
        return None
    vel = np.array([float(state.velocity_ned_m_s[1]), float(state.velocity_ned_m_s[0])])
    return MeasuredState(position_m=xy, velocity_m_s=vel, psi_rad=math.pi / 2.0 - float(state.yaw_rad))


class RebasedPlan:
    """``plan`` shifted by a gap ``(dp, dv)`` at plan time ``join_s`` that fades to 0 over ``blend_s``.

    Offset ``h(t) = dp H00(s) + dv blend_s H10(s)``, ``s = (t - join_s) / blend_s`` (cubic
    Hermite basis): ``h(join_s) = dp``, ``h'(join_s) = dv``, ``h = h' = 0`` from
    ``join_s + blend_s`` on. Before ``join_s`` it is the plan. Times ``(m,)`` -> ``(m, 2)``.
    """

    def __init__(self, plan: Any, *, join_s: float, gap_m: np.ndarray, gap_m_s: np.ndarray, blend_s: float) -> None:
        if not blend_s > 0:
            raise ValueError(f"blend_s must be > 0 s, got {blend_s}")
        self.plan = plan
        self.duration_s = float(plan.duration_s)
        self.join_s = float(join_s)
        self.blend_s = float(blend_s)
        self._dp = np.asarray(gap_m, dtype=float).reshape(2)
        self._dv = np.asarray(gap_m_s, dtype=float).reshape(2)

    def _s(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Blend coordinate ``(m, 1)`` in [0, 1] and ``(m, 1)`` 1.0 from ``join_s`` on, else 0.0."""
        raw = (np.atleast_1d(np.asarray(t_s, dtype=float)) - self.join_s) / self.blend_s
        return np.clip(raw, 0.0, 1.0)[:, None], (raw >= 0.0).astype(float)[:, None]

    def position(self, t_s: np.ndarray) -> np.ndarray:
        s, on = self._s(t_s)
        h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
        return np.asarray(self.plan.position(t_s)) + on * (h00 * self._dp + h10 * self.blend_s * self._dv)

    def velocity(self, t_s: np.ndarray) -> np.ndarray:
        s, on = self._s(t_s)
        d00, d10 = (6 * s**2 - 6 * s) / self.blend_s, 3 * s**2 - 4 * s + 1
        return np.asarray(self.plan.velocity(t_s)) + on * (d00 * self._dp + d10 * self._dv)


REPLAN_ACCEL_FLOOR_M_S2 = 1.0  # a replan may always turn this hard: any quadcopter follows it

Gate = Callable[[float, Any, Callable[[], bool]], tuple[bool, str]]
"""A team member's gate: ``gate(switch_s, curve, apply) -> (spliced, message)``. It has the curve
certified against the team's committed plans and, when it is, calls ``apply`` (the splice, False
when the plan clock passed ``switch_s``) before the team commits it."""


class LiveReplanner:
    """Replans ``plan`` (plan time = mission time) over the fed map while the flight is in its plan phase.

    ``state`` returns the measured state (None when unknown). :meth:`step` does one
    check-and-replan at plan time ``now_s``; :meth:`start` runs it every ``poll_s`` on a
    worker thread from the first plan-phase progress on. Thread-safe feeds:
    :meth:`feed` (any thread), :meth:`on_progress` (the streamer's thread: a float store
    and one list append, no work).
    """

    def __init__(
        self,
        context: Context,
        plan: SplicedPlan,
        *,
        settings: ReplanSettings,
        tolerance: JoinTolerance,
        map_values: np.ndarray,
        state: Callable[[], MeasuredState | None],
        on_record: Callable[[dict[str, Any]], None] | None = None,
        solver: Callable[..., Replan] | None = None,
        gate: Gate | None = None,
        poll_s: float = 0.05,
    ) -> None:
        if settings.horizon_s is not None:
            raise ReplanError("a flight replans to the plan's end: horizon_s must be None")
        t_f = context.mission.nominal_duration_s
        if abs(float(plan.duration_s) - t_f) > 1e-6:
            raise ReplanError(f"the plan lasts {plan.duration_s} s but its mission {t_f} s: cannot replan it")
        flat = _check_values(context, map_values)
        self.context = context
        self.plan = plan
        self.settings = settings
        self.tolerance = tolerance
        self.records: list[dict[str, Any]] = []
        self.tried = 0
        self.accepted = 0
        self._state = state
        self._on_record = on_record
        # replan(**kwargs) without ctx: a worker process (gcs.adaptive.worker), or on this thread
        self._solve = solver if solver is not None else (lambda **kw: replan(context, **kw))
        self._gate = gate
        self._poll_s = float(poll_s)
        self._map: tuple[int, np.ndarray] = (0, flat)
        self._map_lock = threading.Lock()
        self._plan_time_s: float | None = None
        self._ticks: list[float] = []  # monotonic time of every plan-phase tick: the stream's jitter
        self._busy: list[tuple[float, float]] = []  # monotonic (start, end) of every replan
        self.trigger = ReplanTrigger(settings, duration_s=t_f, map_flat=flat)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="replan", daemon=True)

    # feeds ----------------------------------------------------------------------------
    def feed(self, version: int, values: np.ndarray) -> bool:
        """A map snapshot; kept when newer than the one held (snapshots may arrive out of order)."""
        flat = _check_values(self.context, values)
        with self._map_lock:
            if version <= self._map[0]:
                return False
            self._map = (int(version), flat)
        return True

    def on_progress(self, progress: FlightProgress) -> None:
        if progress.phase == str(Phase.PLAN):
            self._plan_time_s = float(progress.plan_time_s)
            self._ticks.append(time.monotonic())

    @property
    def map_version(self) -> int:
        return self._map[0]

    # the worker -----------------------------------------------------------------------
    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)

    def _run(self) -> None:
        while not self._stop.wait(self._poll_s):
            now = self._plan_time_s
            if now is None:
                continue
            try:
                self.step(now)
            except Exception as exc:  # noqa: BLE001 - a failed replan must never end the flight
                _log.exception("replan at plan time %.2f s failed", now)
                self._emit({"time_s": now, "reason": "error", "accepted": False, "certified": False,
                            "message": f"replan failed: {type(exc).__name__}: {exc}"})

    def due(self, now_s: float, flat: np.ndarray) -> str | None:
        """``period``, ``entropy`` or ``peak`` when a replan is due at plan time ``now_s``, else None."""
        return self.trigger.due(now_s, flat)

    def step(self, now_s: float) -> dict[str, Any] | None:
        """Replan at plan time ``now_s`` when due; returns the record (accepted or not), else None."""
        version, flat = self._map
        reason = self.due(now_s, flat)
        if reason is None:
            return None
        self.trigger.replanned(now_s, flat)
        switch = now_s + self.settings.lead_s
        started = time.monotonic()
        current, join = self._join_curve(now_s, switch)
        result = self._solve(map_flat=flat, current=current, plan_start_s=0.0, switch_s=switch, reason=reason,
                             settings=self.settings)
        self._busy.append((started, time.monotonic()))
        record = {**result.record.to_dict(), "wall_s": self._busy[-1][1] - started, "now_s": now_s,
                  "join_time_s": switch, "map_version": version, **join}
        flown = self._plan_time_s if self._plan_time_s is not None else now_s
        if result.accepted and flown >= switch:
            record.update(accepted=False, message=f"too late: plan time {flown:.2f} s passed the switch at "
                                                  f"{switch:.2f} s while replanning (raise lead_s)")
        gate = self._gate
        if record["accepted"] and gate is None:
            record.update(self._splice(switch, result.trajectory))
        elif record["accepted"] and gate is not None:
            # a team member: spliced only when the team certified it apart from the others, at once
            # after (``apply``), and only while the plan clock is still before the switch
            done: dict[str, Any] = {}

            def apply() -> bool:
                flown_now = self._plan_time_s
                if flown_now is not None and flown_now >= switch:
                    return False
                done.update(self._splice(switch, result.trajectory))
                return True

            spliced, why = gate(switch, result.trajectory, apply)
            record.update(done, team=why)
            if not spliced:
                record.update(accepted=False, message=f"not spliced: {why}")
        return self._emit(record)

    def _splice(self, switch_s: float, curve: Any) -> dict[str, float]:
        """Splice ``curve`` in from plan time ``switch_s``; the stream's step there (position, velocity)."""
        t = np.array([switch_s])
        before_p, before_v = self.plan.position(t)[0], self.plan.velocity(t)[0]
        self.plan.splice(switch_s, curve)
        after_p, after_v = self.plan.position(t)[0], self.plan.velocity(t)[0]
        return {"stream_step_m": float(np.linalg.norm(after_p - before_p)),
                "stream_step_m_s": float(np.linalg.norm(after_v - before_v))}

    def _join_curve(self, now_s: float, switch_s: float) -> tuple[Any, dict[str, Any]]:
        """The curve the new plan replaces (the plan, or the plan rebased on the measured state) and its facts."""
        measured = self._state()
        if measured is None:
            return self.plan, {"join_mode": "plan", "state_gap_m": None, "state_gap_m_s": None,
                               "heading_gap_deg": None}
        t = np.array([now_s])
        gap_p = measured.position_m - self.plan.position(t)[0]
        gap_v = measured.velocity_m_s - self.plan.velocity(t)[0]
        v_plan = self.plan.velocity(t)[0]
        heading_gap = math.degrees(math.remainder(measured.psi_rad - math.atan2(v_plan[1], v_plan[0]), 2 * math.pi))
        facts = {"state_gap_m": float(np.linalg.norm(gap_p)), "state_gap_m_s": float(np.linalg.norm(gap_v)),
                 "heading_gap_deg": heading_gap}
        tol = self.tolerance
        if facts["state_gap_m"] <= tol.position_m and facts["state_gap_m_s"] <= tol.velocity_m_s:
            return self.plan, {"join_mode": "plan", **facts}
        blend = min(JOIN_BLEND_S, self.context.mission.nominal_duration_s - switch_s)
        rebased = RebasedPlan(self.plan, join_s=switch_s, gap_m=gap_p, gap_m_s=gap_v, blend_s=blend)
        return rebased, {"join_mode": "measured", **facts}

    def _emit(self, record: dict[str, Any]) -> dict[str, Any]:
        record = {"seq": len(self.records) + 1, **record}
        self.records.append(record)
        self.tried += 1
        self.accepted += bool(record["accepted"])
        if self._on_record is not None:
            try:
                self._on_record(record)
            except Exception:  # noqa: BLE001 - a closed queue at shutdown must not stop the replanner
                _log.exception("sending replan record %s failed", record["seq"])
        return record

    # the result -----------------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        """Counts, the final map's peak and entropy, the plan's pieces and the stream's tick intervals (JSON-ready)."""
        version, flat = self._map
        cell = int(np.argmax(flat))
        stream = stream_stats(np.asarray(self._ticks, dtype=float), self._busy)
        return {
            "replans": self.tried,
            "replans_accepted": self.accepted,
            "map_version": version,
            "map_peak": {"position_m": [float(v) for v in self.context.grid.cells_xy[cell]],
                         "probability": float(flat[cell])},
            "map_entropy_nats": map_entropy(flat),
            "pieces": [{"start_s": s, "duration_s": float(c.duration_s)} for s, c in self.plan.pieces],
            "stream": stream,
        }


def live_replanner(
    mission: Mission,
    plan_file: PlanFile,
    plan: SplicedPlan,
    request: dict[str, Any],
    *,
    state: Callable[[], MeasuredState | None],
    on_record: Callable[[dict[str, Any]], None] | None = None,
    solver: Callable[..., Replan] | None = None,
    gate: Gate | None = None,
) -> LiveReplanner:
    """The replanner of an adaptive flight from its request ``{"settings", "tolerance", "map"}``
    (``gate``: a team member's, :data:`Gate`).

    ``settings``: :class:`ReplanSettings` fields (a misspelled one is refused by name);
    ``accel_max_m_s2`` defaults to the plan's certified bound, which the vehicle was checked
    for, so a replan never needs more; but at least ``REPLAN_ACCEL_FLOOR_M_S2`` (a straight
    plan flown at one speed is certified for 0, and no replan could turn). ``tolerance``:
    :class:`JoinTolerance` fields.
    ``map``: the service's map of the mission, flat ``(n * n,)``. ReplanError on bad input.
    """
    settings = dict(request.get("settings") or {})
    settings.setdefault("lead_s", DEFAULT_LEAD_S)
    bound = plan_file.certificate.accel_max_m_s2
    settings.setdefault("accel_max_m_s2", None if bound is None else max(float(bound), REPLAN_ACCEL_FLOOR_M_S2))
    try:
        tolerance = JoinTolerance(**(request.get("tolerance") or {}))
    except TypeError as exc:
        raise ReplanError(f"join tolerance: {exc}") from None
    if mission.target is None:
        raise ReplanError("an adaptive flight needs a mission with a target")
    return LiveReplanner(build_context(mission), plan, settings=ReplanSettings.from_dict(settings),
                         tolerance=tolerance, map_values=np.asarray(request["map"], dtype=float),
                         state=state, on_record=on_record, solver=solver, gate=gate)


def stream_stats(ticks_s: np.ndarray, busy: list[tuple[float, float]], *, late_s: float = 0.075) -> dict[str, Any]:
    """Intervals between the plan-phase ticks ``(m,)`` (monotonic s): percentiles, and how many
    exceeded ``late_s``, in all and ending while a replan ran (``busy`` windows)."""
    out: dict[str, Any] = {"ticks": int(ticks_s.size)}
    if ticks_s.size < 2:
        return out
    gaps = np.diff(ticks_s)
    late = gaps > late_s
    ends = ticks_s[1:][late]
    windows = np.asarray(busy, dtype=float).reshape(-1, 2)
    # a late tick "during" a replan: its interval overlaps a replan's window
    starts = ticks_s[:-1][late]
    during = ((starts[:, None] < windows[None, :, 1]) & (ends[:, None] > windows[None, :, 0])).any(axis=1)
    out.update(interval_p50_s=float(np.percentile(gaps, 50)), interval_p99_s=float(np.percentile(gaps, 99)),
               interval_max_s=float(gaps.max()), late_threshold_s=late_s, late=int(late.sum()),
               late_during_replan=int(during.sum()), replan_busy_s=float(np.sum(windows[:, 1] - windows[:, 0])))
    return out


def check_request(plan_file: PlanFile, mission: Mission, request: dict[str, Any]) -> None:
    """ReplanError when an adaptive request cannot fly ``plan_file`` (settings, map, mission)."""
    live_replanner(mission, plan_file, SplicedPlan(plan_file.trajectory()), request, state=lambda: None)


def _check_values(context: Context, values: np.ndarray) -> np.ndarray:
    flat = np.array(values, dtype=float).reshape(-1)
    if flat.size != context.grid.size:
        raise ReplanError(f"map must have {context.grid.size} cells ({context.grid.n} x {context.grid.n}), "
                          f"got {flat.size}")
    if not np.isfinite(flat).all() or np.any(flat < 0) or abs(float(np.sum(flat)) - 1.0) > 1e-6:
        raise ReplanError("map must be finite, non-negative and sum to 1")
    flat.setflags(write=False)
    return flat
