"""What a flight is told and what it reports as it goes: options, phases, progress.

Kept apart from :mod:`gcs.flight.flight` so the CLI, the API and tests can build and
check options without the flight machinery; ``gcs.flight.flight`` re-exports them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any, Literal

from gcs.flight.report import FailurePolicy


class Phase(StrEnum):
    """The phases of a flight, in order (a StrEnum: ``Phase.PLAN == "plan"``)."""

    CONNECT = "connect"
    PREFLIGHT = "preflight"
    DEPART_WAIT = "depart_wait"  # a team member waiting for its turn to take off and fly to its start
    TAKEOFF = "takeoff"
    GOTO_START = "goto_start"
    AT_START = "at_start"  # a team member at its start, waiting for the team's start instant
    PLAN = "plan"
    MISSION = "mission"
    HOLD = "hold"
    DONE = "done"


@dataclass(frozen=True)
class FlightProgress:
    """Where a flight is: its ``phase``, the plan time flown, and a line of ``detail``
    (what it waits for, the vehicle's latest STATUSTEXT); while the plan streams, ``plan_clock_s``:
    the plan's flight clock (plan seconds since the plan started, before the ramps' warp; None
    otherwise, and once a plan is slowed)."""

    phase: str
    plan_time_s: float
    duration_s: float
    detail: str = ""
    plan_clock_s: float | None = None


ProgressCallback = Callable[[FlightProgress], None]


@dataclass(frozen=True)
class FlightOptions:
    """How to fly a plan. Times are wall seconds unless named ``plan``; see :class:`Flight`.

    ``origin`` (an object with ``lat_deg``, ``lon_deg``, ``alt_m``, e.g. the mission's
    ``frame.origin``) switches setpoints to SET_POSITION_TARGET_GLOBAL_INT and tracking
    to GLOBAL_POSITION_INT projected into the mission frame. ``time_scale`` is plan
    seconds per wall second (match a simulator's speed-up). ``ready_timeout_s`` bounds
    the wait for the vehicle's pre-arm checks (PX4 needs 20-40 s after boot);
    ``arm_retry_s`` how long a refused arm is asked again once they pass.
    ``telemetry_rate_hz`` is the rate asked for position and attitude (None: ask for
    nothing and check nothing, for a vehicle that streams on its own). ``lead_s``
    sends each setpoint that many wall seconds ahead of the plan clock, to cancel
    the autopilot's systematic tracking lag, and ``drag_per_s`` adds ``k v`` to the
    acceleration feed-forward for an airframe with linear drag ``k`` (1/s; PX4's SIH
    quadrotor: SIH_KDV / SIH_MASS = 1.0), which PX4's controller otherwise leaves
    to its velocity integrator. ``None`` (the default) estimates ``k`` in flight from
    the vehicle's own telemetry (:class:`gcs.link.DragEstimator`: velocity and attitude
    in the climb, the transit and the plan itself) and feeds the latest estimate forward
    where the autopilot's acceleration setpoint feeds its thrust (``Flavor.drag_feed_forward``:
    PX4; ArduCopter carries the drag in its own velocity controller, and the estimate is only
    recorded);
    a number fixes it, 0 turns the feed-forward off (see ``benchmarks/bench_tracking.py``).
    ``vehicle_limits`` (a :class:`gcs.link.VehicleLimits`, as the pre-flight limits check
    read them) lets the flight refuse, at the plan's start, a plan whose speed the airframe
    cannot hold against that drag within its tilt limit (:func:`gcs.link.limits.drag_refusal`):
    the vehicle holds at the start and the outcome is ``tracking_exceeded``, naming the speed.

    ``transit_planner`` makes every metre flown certified: called before take-off with the
    vehicle's position in the mission frame and the plan's start state (position, velocity,
    acceleration), it returns a certified transit (``planner.plan_transit`` with the mission
    bound: ``gcs.cli`` and the service pass it), flown as setpoints to the start; a
    ``ValueError`` from it (``planner.TransitError``) refuses the flight before take-off.
    Without it the vehicle goes to the start on a straight position setpoint. While the
    transit and the plan are streamed, a horizontal tracking error (the distance to the plan
    over the last 0.3 plan seconds: latency is not lag) above ``margin_m``
    (``tracking_margin_m``, default the ``mission``'s ``safety_distance_m``: the margin the
    certificate assumed; neither given, nothing is watched) for longer than
    ``tracking_window_s`` wall seconds ends the flight as ``tracking_exceeded``:
    ``on_tracking`` "hold" holds where the vehicle is, "slow" flies the rest of the plan
    at half the speed (from rest at the point reached) and holds if it happens again.

    ``plan_clock`` is the clock the transit and the plan are played on: "vehicle" (the
    default) paces them on the vehicle's own ``time_boot_ms`` (:class:`gcs.link.VehicleClock`:
    extrapolated between reports, never going back, wall time while the vehicle sends no
    usable boot time), so a simulator that lags behind its speed-up on a loaded machine is
    commanded the plan at its own time, and the tracking watch and the on-time statistics
    judge each position at the time the vehicle measured it; on a real vehicle (time scale 1)
    the two clocks agree. "wall" plays them on the ground station's ``time.monotonic()``.

    ``team_start`` makes the flight a member of a team that starts its plans together (the
    team's start barrier, :mod:`gcs.api.teams`): once at its start, nearly stopped (and the drag
    check passed), it stays there streaming the start setpoint in the setpoint mode, in phase
    ``at_start`` (its progress says it is ready), until :meth:`Flight.start_plan_at` gives the
    instant (``time.monotonic()``) its plan clock starts; ``team_start_timeout_s`` wall seconds
    without one end it as a timeout, holding. ``plan_ramps_s`` (``(ramp_in_s, ramp_out_s)``,
    plan seconds: :meth:`gcs.link.TimeWarp.common_ramps` of the team's plans) plays the plan
    with the team's common ramps instead of its own, so one instant and one flight time give
    every member the same plan time.

    ``team_depart`` makes a team member wait for its turn before it takes off (or, airborne, is
    taken over) and flies to its start: in phase ``depart_wait`` until :meth:`Flight.depart`
    gives the points to keep clear of on the way (the members already hovering at their starts,
    ``(x, y, distance)`` in the mission frame); its transit is planned again round them and
    certified to keep each distance at every instant. Members that depart one at a time are
    kept apart on the way to their starts as the team certificate keeps them apart on the plan
    (``team_start_timeout_s`` bounds this wait too).
    """

    altitude_m: float
    origin: Any | None = None
    rate_hz: float = 20.0
    time_scale: float = 1.0
    policy: FailurePolicy = field(default_factory=FailurePolicy)
    summary_path: str | Path | None = None
    mission_upload: bool = False
    airborne_handover: bool = False
    start_tolerance_m: float = 1.0
    start_yaw_tolerance_deg: float = 10.0
    altitude_tolerance_m: float = 0.5
    connect_timeout_s: float = 10.0
    ready_timeout_s: float = 120.0
    arm_retry_s: float = 10.0
    streams_timeout_s: float = 5.0
    phase_timeout_s: float = 120.0
    command_retries: int = 5
    telemetry_rate_hz: float | None = 20.0
    lead_s: float = 0.0
    drag_per_s: float | None = None
    vehicle_limits: Any | None = None
    mission: Any | None = None
    transit_planner: Callable[..., Any] | None = None
    tracking_margin_m: float | None = None
    tracking_window_s: float = 1.0
    on_tracking: Literal["hold", "slow"] = "hold"
    plan_clock: Literal["vehicle", "wall"] = "vehicle"
    team_start: bool = False
    team_depart: bool = False
    team_start_timeout_s: float = 900.0
    plan_ramps_s: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        for name in ("altitude_m", "time_scale", "rate_hz", "ready_timeout_s", "phase_timeout_s", "connect_timeout_s",
                     "team_start_timeout_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if not (math.isfinite(self.lead_s) and 0.0 <= self.lead_s <= 2.0):
            raise ValueError(f"lead_s must be within [0, 2] s, got {self.lead_s!r}")
        if self.drag_per_s is not None and not (
                isinstance(self.drag_per_s, int | float) and math.isfinite(self.drag_per_s) and 0.0 <= self.drag_per_s <= 5.0):
            raise ValueError(f"drag_per_s must be within [0, 5] 1/s, or None to estimate it, got {self.drag_per_s!r}")
        if self.on_tracking not in ("hold", "slow"):
            raise ValueError(f"on_tracking must be 'hold' or 'slow', got {self.on_tracking!r}")
        if self.plan_clock not in ("vehicle", "wall"):
            raise ValueError(f"plan_clock must be 'vehicle' or 'wall', got {self.plan_clock!r}")
        if not (math.isfinite(self.tracking_window_s) and self.tracking_window_s >= 0):
            raise ValueError(f"tracking_window_s must be a finite number >= 0, got {self.tracking_window_s!r}")
        if self.plan_ramps_s is not None and not (
                len(self.plan_ramps_s) == 2 and all(math.isfinite(r) and r >= 0 for r in self.plan_ramps_s)):
            raise ValueError(f"plan_ramps_s must be two finite numbers >= 0 (ramp in, ramp out), got {self.plan_ramps_s!r}")
        for name in ("tracking_margin_m",):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")

    @property
    def margin_m(self) -> float | None:
        """The tracking error the flight tolerates (None: not watched)."""
        if self.tracking_margin_m is not None:
            return float(self.tracking_margin_m)
        return None if self.mission is None else float(self.mission.safety_distance_m)
