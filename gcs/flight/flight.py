"""Fly a BP on a vehicle: ``Flight`` and ``fly_plan`` (docs/architecture.md#the-link-to-a-vehicle).

Sequence: wait for the vehicle's heartbeat and detect the flavour; preflight
(a position estimate, not already armed); take off to the mission altitude
(the flavour's way, see :mod:`gcs.link.flavors`); go to the plan's start point
facing its start heading (within ``start_tolerance_m`` and
``start_yaw_tolerance_deg``, nearly stopped); stream the plan (or, with
``mission_upload``, fly it as an AUTO mission of sampled waypoints); end in
the flavour's hold mode at the last point. Faults are handled as
:class:`FailurePolicy` states, in one place (:meth:`Flight._handle_interrupt`).

With ``airborne_handover=True`` a vehicle already flying (armed, above 2 m, in
the setpoint or the hold mode, e.g. at the end of a previous flight) is taken
over where it is instead of refused: no arming, no takeoff, straight to the
mission altitude and the new plan's start.

``Flight.abort()`` and ``Flight.hold()`` may be called from any thread (the web
service does): the running flight stops streaming within one poll (20 ms) and
commands the policy's abort mode or hold.

With ``team_start`` (a team's start barrier) the flight waits at its start in phase
``at_start`` until ``Flight.start_plan_at()`` (any thread) gives the instant its plan clock
starts; the streamer installs the plan at that instant of the flight clock, so members given
one instant play their plans on one clock (``FlightOptions``). With ``team_depart`` it first waits,
before take-off, in phase ``depart_wait`` until ``Flight.depart()`` gives the points its way to the
start must keep clear of (the teammates already there).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from gcs.flight.options import FlightOptions, FlightProgress, Phase, ProgressCallback
from gcs.flight.recorder import FlightRecorder
from gcs.flight.report import (
    FlightEvent,
    FlightReport,
    Outcome,
    write_summary,
)
from gcs.link import (
    CommandDenied,
    CommandTimeout,
    ConnectionLost,
    ConstantSource,
    DragEstimator,
    Flavor,
    LinkError,
    LocalTangentPlane,
    MissionUploadError,
    ModeChangeRejected,
    PhaseTimeout,
    PlanSource,
    PreflightError,
    SetpointEncoder,
    Setpoints,
    SetpointStreamer,
    Stream,
    VehicleClock,
    VehicleHome,
    VehicleLink,
    VehicleState,
    check_streams,
    commands,
    drag_refusal,
    hold_setpoint,
    mission_complete,
    mission_items,
    plan_setpoints,
    request_streams,
    sample_waypoints,
    streams_for,
    upload_mission,
    wait_ready,
)

_log = logging.getLogger(__name__)
_POLL_S = 0.02
MIN_HANDOVER_ALTITUDE_M = 2.0
TRACKING_LAG_S = 0.3  # plan seconds behind the plan clock the tracking watch forgives


MOVING_M_S = 0.5  # slower than this, a vehicle's transit starts from rest


class _Interrupted(Exception):
    """Internal: a wait was cut short by a fault or the operator (never leaves this module)."""

    def __init__(self, kind: str, detail: str) -> None:
        self.kind = kind
        self.detail = detail
        super().__init__(f"{kind}: {detail}")


class Flight:
    """One flight of ``trajectory`` (a ``planner.curves.trajectory.Trajectory``) with ``options``."""

    def __init__(
        self,
        link: VehicleLink,
        trajectory: Any,
        options: FlightOptions,
        *,
        progress: ProgressCallback | None = None,
    ) -> None:
        self.link = link
        self.trajectory = trajectory
        self.options = options
        self.altitude_m = float(options.altitude_m)
        self.time_scale = float(options.time_scale)
        self.policy = options.policy
        # the policy's heartbeat timeout, or the link's own when the policy leaves it open
        self.heartbeat_timeout_s: float = (link.heartbeat_timeout_s if self.policy.heartbeat_timeout_s is None
                                           else self.policy.heartbeat_timeout_s)
        self._progress = progress
        self.summary_path = Path(options.summary_path) if options.summary_path is not None else None
        self.mission_upload = options.mission_upload
        origin = options.origin
        self.plane = (
            LocalTangentPlane(lat_deg=origin.lat_deg, lon_deg=origin.lon_deg, alt_m=getattr(origin, "alt_m", 0.0))
            if origin is not None else None
        )
        self.start_yaw_tolerance_rad = math.radians(options.start_yaw_tolerance_deg)
        # the flight clock: the vehicle's own time (plan_clock "vehicle", the default) or ours
        self.clock = (VehicleClock(time_scale=self.time_scale, pending=getattr(link.transport, "pending", None))
                      if options.plan_clock == "vehicle" else None)
        # with an origin, an autopilot that flies GLOBAL_RELATIVE_ALT off its height above home (PX4)
        # is sent LOCAL_NED about its home instead (Flavor.setpoints_about_home)
        self.streamer = SetpointStreamer(
            link, SetpointEncoder(link.mav, plane=self.plane, home=self._home_for_setpoints), rate_hz=options.rate_hz,
            on_tick=self._on_tick, on_overrun=self._on_overrun, heartbeat_timeout_s=self.heartbeat_timeout_s,
            clock=self.clock.now if self.clock is not None else time.monotonic,
        )
        self.recorder = FlightRecorder(plane=self.plane, clock=self.clock)
        # drag_per_s None: the airframe's drag is estimated from its own telemetry and fed forward
        self.drag_estimator = DragEstimator() if options.drag_per_s is None else None
        self._drag_ff: Callable[[], float] | float = (
            self._estimated_drag if self.drag_estimator is not None else float(options.drag_per_s or 0.0))
        self._drag_at_plan_start: float | None = None
        self._operator: str | None = None
        self._t0 = time.monotonic()
        self._phase = Phase.CONNECT
        self._detail = ""
        self._expected_modes: frozenset[str] | None = None
        self._plan_t0: float | None = None  # time.monotonic() when the plan started
        self._plan_clock_t0: float | None = None  # the flight clock then (None: the wall clock paced it)
        self._clock_at_plan_end: str | None = None  # which clock the plan ended on
        self._plan_source: PlanSource | None = None
        self._flavor: Flavor | None = None
        self._stream_stopped_by_us = False
        self._ran = False
        self._plan_time_s = 0.0
        self.ready_wait_s: float | None = None
        self._streams: tuple[Stream, ...] = ()
        self._streams_asked_s = 0.0
        self.transit: Any | None = None  # the certified transit to the start (a planner.Transit)
        self._watched: tuple[PlanSource, Any] | None = None  # the source streamed and its trajectory
        self._over_since: float | None = None
        self.tracking_error_max_m = 0.0
        self._slowed = False
        self._slow_detail = ""
        self._catching_up = False
        self._team_start_at: float | None = None  # start_plan_at's instant (time.monotonic())
        self._team_start_lead_s: float | None = None  # how far ahead of it the instant came
        self._keep_clear: tuple[tuple[float, float, float], ...] | None = None  # depart()'s points, once given

    # operator controls (any thread) ----------------------------------------------
    def abort(self) -> None:
        """Stop the flight; the vehicle is commanded to the policy's ``on_abort`` mode."""
        self._operator = self._operator or "aborted"

    def hold(self) -> None:
        """Stop the flight; the vehicle is commanded to hold where it is."""
        self._operator = self._operator or "held"

    def start_plan_at(self, monotonic_s: float) -> float | None:
        """A team member waiting at its start (``team_start``, phase ``at_start``): start its plan
        clock at ``monotonic_s`` (``time.monotonic()``; already past: the plan is played from that
        instant all the same, a little ahead where it would have been). Returns how many seconds
        ahead of the instant it came (negative: late), or None when the flight is not waiting at
        its start (nothing changes); a second instant is ignored (the first one's lead again)."""
        if not (self.options.team_start and self._phase == Phase.AT_START and math.isfinite(monotonic_s)):
            return None
        if self._team_start_at is None:
            self._team_start_lead_s = monotonic_s - time.monotonic()
            self._team_start_at = float(monotonic_s)
        return self._team_start_lead_s

    def depart(self, keep_clear: Any) -> bool:
        """A team member waiting for its turn (``team_depart``, phase ``depart_wait``): take off and fly
        to the start, the way kept at least ``distance`` from every ``(x, y, distance)`` of
        ``keep_clear`` (mission frame). False when the flight is not waiting for its turn (nothing
        changes); a second call is ignored. Raises ValueError for a malformed row."""
        rows = tuple((float(x), float(y), float(d)) for x, y, d in keep_clear)
        if any(not all(math.isfinite(c) for c in row) or row[2] <= 0 for row in rows):
            raise ValueError(f"keep_clear rows are (x, y, distance > 0) in metres, got {rows}")
        if not (self.options.team_depart and self._phase == Phase.DEPART_WAIT):
            return False
        if self._keep_clear is None:
            self._keep_clear = rows
        return True

    @property
    def start_time_s(self) -> float:
        """``time.monotonic()`` when :meth:`run` started; event times count from here."""
        return self._t0

    @property
    def events(self) -> tuple[FlightEvent, ...]:
        return self.recorder.events

    @property
    def phase(self) -> Phase:
        """The current :class:`Phase` (compares equal to its name, e.g. ``"plan"``)."""
        return self._phase

    # the flight -------------------------------------------------------------------
    def run(self) -> FlightReport:
        """Fly; always returns a :class:`FlightReport` (never raises for a flight outcome).

        A Flight runs once: a second call raises ``RuntimeError`` (build a new one).
        """
        if self._ran:
            raise RuntimeError("this Flight has already run; build a new Flight to fly again")
        self._ran = True
        self._t0 = time.monotonic()
        self.recorder.restart()
        unsub_link = self.link.on_event(self._on_link_event)
        # the clock first: the recorder stamps each report on the clock it has just advanced
        unsub_clock = (self.link.telemetry.subscribe(self.clock.on_state)
                       if self.clock is not None else (lambda: None))
        unsub_tel = self.link.telemetry.subscribe(self.recorder.on_state)
        unsub_drag = (self.link.telemetry.subscribe(self.drag_estimator.on_state)
                      if self.drag_estimator is not None else (lambda: None))
        outcome: Outcome = "completed"
        message = "plan flown; vehicle holding at the last point"
        try:
            self._connect()
            self._preflight()
            if self.options.transit_planner is not None:
                self._plan_transit()
            if self.options.team_depart:
                self._wait_to_depart()
            if self.link.state.armed and self.options.airborne_handover:
                self._take_over()
            else:
                self._takeoff()
            self._goto_start()
            if self.mission_upload:
                self._fly_mission()
            else:
                self._fly_stream()
            self._end_in_hold()
            if self._slowed:
                outcome = "tracking_exceeded"
                message = f"{self._slow_detail}; the rest of the plan flown at half the speed, vehicle holding"
        except _Interrupted as intr:
            outcome, message = self._handle_interrupt(intr)
        except (CommandDenied, CommandTimeout, ModeChangeRejected, MissionUploadError) as exc:
            self._event("command_failed", str(exc))
            outcome, message = "command_failed", f"{type(exc).__name__}: {exc}"
            self._stop_stream()
            self._command_mode_best_effort("hold")
        except PhaseTimeout as exc:
            self._event("timeout", str(exc))
            outcome, message = "timeout", str(exc)
            self._stop_stream()
            self._command_mode_best_effort("hold")
        except PreflightError as exc:
            self._event("preflight_failed", str(exc))
            outcome, message = "preflight_failed", str(exc)
            self._stop_stream()
        except (ConnectionLost, LinkError) as exc:
            self._event("link_failed", str(exc))
            outcome, message = "link_failed", f"{type(exc).__name__}: {exc}"
            self._stop_stream()
        except Exception as exc:  # noqa: BLE001 - a bug here must still leave the vehicle holding
            _log.exception("flight failed unexpectedly")
            self._event("error", f"{type(exc).__name__}: {exc}")
            outcome, message = "error", f"internal error {type(exc).__name__}: {exc}"
            self._stop_stream()
            self._command_mode_best_effort("hold")
        finally:
            self._stop_stream()
            unsub_link()
            unsub_clock()
            unsub_tel()
            unsub_drag()
        self._set_phase(Phase.DONE)
        report = self._report(outcome, message)
        if self.summary_path is not None:
            write_summary(report, self.summary_path)
        return report

    def _connect(self) -> None:
        opts = self.options
        self._set_phase(Phase.CONNECT)
        self.link.start()  # idempotent: a link built but not started is started here
        state = self.link.wait_heartbeat(timeout_s=opts.connect_timeout_s)
        self._flavor = self.link.flavor
        self._event("vehicle", f"{self._flavor.name} system {state.system_id} component {state.component_id}, mode {state.mode}")
        if opts.telemetry_rate_hz is None:
            return
        self._streams = streams_for(self._flavor, rate_hz=opts.telemetry_rate_hz, need_global=self.plane is not None)
        self._streams_asked_s = time.monotonic()
        for note in request_streams(self.link, self._streams, flavor=self._flavor):
            self._event("telemetry_rate", f"refused: {note}")
        # SYS_STATUS now (the readiness wait reads it); the rest once the vehicle is ready,
        # since PX4 sends no ATTITUDE or GLOBAL_POSITION_INT until its estimator has converged
        early = tuple(s for s in self._streams if s.name == "SYS_STATUS")
        check_streams(self.link, early, since_s=self._streams_asked_s, timeout_s=opts.streams_timeout_s)

    def _preflight(self) -> None:
        opts = self.options
        self._set_phase(Phase.PREFLIGHT)
        need_global = self.plane is not None

        def has_position(s: VehicleState) -> bool:
            return s.position_ned_m is not None and (not need_global or s.lat_deg is not None)

        def require_position() -> None:
            if self.link.telemetry.wait_for(has_position, timeout_s=opts.connect_timeout_s) is None:
                what = "LOCAL_POSITION_NED" + (" and GLOBAL_POSITION_INT" if need_global else "")
                raise PreflightError(f"no position estimate: no {what} within {opts.connect_timeout_s:.1f} s")

        state = self.link.state
        flavor = self._require_flavor()
        if state.armed and not opts.airborne_handover:
            raise PreflightError(
                f"vehicle already armed (mode {state.mode}): refusing to take over a flying vehicle "
                "(to take over one in the air: \"airborne\": true on POST /flights, --airborne on gcs fly, "
                "airborne_handover=True in Python)"
            )
        if state.armed:
            require_position()
            allowed = {flavor.setpoint_mode, flavor.hold_mode}
            if state.mode not in allowed or (state.altitude_m or 0.0) < MIN_HANDOVER_ALTITUDE_M:
                raise PreflightError(
                    f"airborne handover needs the vehicle in {'/'.join(sorted(allowed))} above "
                    f"{MIN_HANDOVER_ALTITUDE_M:.0f} m, it is in {state.mode} at {state.altitude_m or 0.0:.1f} m"
                )
            self._check_all_streams()
            return
        if opts.airborne_handover:
            self._event("handover", "vehicle on the ground: normal takeoff")
        if opts.telemetry_rate_hz is None:
            require_position()
            return
        # a settling vehicle sends no position yet (ArduCopter until its EKF has an origin):
        # the readiness wait covers it, with the vehicle's own reasons
        self.ready_wait_s = wait_ready(self.link, flavor, timeout_s=opts.ready_timeout_s, on_wait=self._set_detail)
        self._event("ready", f"pre-arm checks pass after {self.ready_wait_s:.1f} s of waiting")
        self._check_all_streams()
        require_position()

    def _check_all_streams(self) -> None:
        if self.options.telemetry_rate_hz is None:
            return
        self._set_detail("checking that every message asked for arrives")
        check_streams(self.link, self._streams, since_s=self._streams_asked_s, timeout_s=self.options.streams_timeout_s)

    def _take_over(self) -> None:
        """Airborne handover: hold where the vehicle is, at the mission altitude, in the setpoint mode."""
        flavor = self._require_flavor()
        self._set_phase(Phase.TAKEOFF)
        state = self.link.state
        pos = self._position_for_setpoints(state)
        here = hold_setpoint(np.array([pos[0], pos[1], -self.altitude_m]), yaw_rad=state.yaw_rad or 0.0)
        self._event("handover", f"taking over in {state.mode} at {state.altitude_m:.1f} m")
        self.streamer.start(ConstantSource(here), expected_modes={flavor.setpoint_mode, flavor.hold_mode})
        self._expect({flavor.setpoint_mode, flavor.hold_mode})
        if state.mode != flavor.setpoint_mode:
            # PX4 wants the stream flowing before OFFBOARD; ArduPilot ignores setpoints until GUIDED
            self._warm_up_stream()
            self._set_mode(flavor.setpoint_mode)
        self._expect({flavor.setpoint_mode})
        self._wait_altitude(f"change altitude to {self.altitude_m:.1f} m")

    def _takeoff(self) -> None:
        flavor = self._require_flavor()
        self._set_phase(Phase.TAKEOFF)
        state = self.link.state
        pos = self._position_for_setpoints(state)
        climb = hold_setpoint(np.array([pos[0], pos[1], -self.altitude_m]), yaw_rad=state.yaw_rad or 0.0)
        # the vehicle stays in its setpoint mode from the ground on: where the autopilot's own
        # take-off would leave it (PX4's AUTO.TAKEOFF), the climb is flown on the setpoint itself
        (_climb_on_setpoints if flavor.takeoff_mode else _nav_takeoff)(self, climb)
        self._wait_altitude(f"climb to {self.altitude_m:.1f} m")
        if not self.streamer.running:
            self.streamer.start(ConstantSource(climb), expected_modes=self._expected_modes)

    # pieces the take-off strategies share -------------------------------------------------
    def _warm_up_stream(self) -> None:
        self._wait(lambda s: self.streamer.sent >= 10, timeout_s=5.0, what="setpoint stream warm-up")

    def _arm(self) -> None:
        def refused(exc: CommandDenied) -> None:
            self._set_detail(f"arming refused, retrying: {exc}")

        # the readiness wait ran already (or was skipped): a refusal now is seldom a settling
        # estimator, so it is asked again for arm_retry_s only
        commands.arm_when_ready(self.link, timeout_s=self.options.arm_retry_s, on_refusal=refused)
        self._event("armed", f"in {self.link.state.mode}")

    def _wait_altitude(self, what: str) -> None:
        tol = self.options.altitude_tolerance_m

        def there(s: VehicleState) -> bool:
            height = self._about_home_height_m(s)
            height = s.altitude_m if height is None else height
            return height is not None and abs(height - self.altitude_m) <= tol

        self._wait(there, timeout_s=self.options.phase_timeout_s / self.time_scale, what=what)
        s = self.link.state
        height = self._about_home_height_m(s)
        self._event("altitude_reached", f"{s.altitude_m:.2f} m" if height is None else f"{height:.2f} m above home")

    def _about_home(self) -> bool:
        """Setpoints go out about the vehicle's home (a mission origin and ``Flavor.setpoints_about_home``)."""
        return self.plane is not None and self._flavor is not None and self._flavor.setpoints_about_home

    def _home_for_setpoints(self) -> VehicleHome | None:
        """The vehicle's home for the setpoint encoder (the streamer's thread), None: GLOBAL_INT."""
        if not self._about_home():
            return None
        s = self.link.state
        if s.home_lat_deg is None or s.home_lon_deg is None or s.home_position_ned_m is None:
            return None
        ned = s.home_position_ned_m
        return VehicleHome(float(s.home_lat_deg), float(s.home_lon_deg), (float(ned[0]), float(ned[1]), float(ned[2])))

    def _about_home_height_m(self, s: VehicleState) -> float | None:
        """Setpoints about home: the height above home in the vehicle's own local frame, the one its
        setpoints are written in and it regulates (None otherwise, or while no home is known)."""
        if not self._about_home() or s.home_position_ned_m is None or s.position_ned_m is None:
            return None
        return float(s.home_position_ned_m[2] - s.position_ned_m[2])

    def _position_for_setpoints(self, s: VehicleState) -> np.ndarray:
        pos = self._mission_ned(s)
        if pos is None:
            raise PreflightError("no position of the vehicle in the mission frame to hold it at")
        return pos

    def _mission_ned(self, s: VehicleState) -> np.ndarray | None:
        """The vehicle's position as the setpoints are written: north, east in the mission frame
        (from its latitude and longitude when the mission has an origin: the autopilot's own local
        frame starts at its home, which need not be the origin), down from its local frame, or
        with an origin minus its altitude above home (GLOBAL_RELATIVE_ALT setpoints: the local
        frame's height can be off it by most of a metre on PX4 SIH); with setpoints about home
        (PX4 with an origin), the height above home in its local frame, the one it regulates)."""
        xy = self._mission_xy(s)
        if xy is None:
            return None
        height = self._about_home_height_m(s)
        if height is not None:
            down = -height
        elif self.plane is not None and s.alt_rel_m is not None:
            down = -float(s.alt_rel_m)
        elif s.position_ned_m is not None:
            down = float(s.position_ned_m[2])
        else:
            return None
        return np.array([xy[1], xy[0], down])

    def _mission_xy(self, s: VehicleState) -> np.ndarray | None:
        """The vehicle's horizontal position in the mission frame (x east, y north)."""
        if self.plane is None:
            return None if s.position_ned_m is None else np.array([s.position_ned_m[1], s.position_ned_m[0]])
        if s.lat_deg is None or s.lon_deg is None:
            return None
        x, y = self.plane.to_mission(np.array([s.lat_deg]), np.array([s.lon_deg]))[0]
        return np.array([x, y])

    def _plan_transit(self, *, moving: bool = False) -> None:
        """Plan and certify the way from where the vehicle is to the plan's start, or refuse.

        Before take-off from where the vehicle stands; again just before the transit is flown
        (``moving``), from where the vehicle then is and how fast it moves (a vehicle taken
        over in the air may still be braking from a hold).
        """
        planner = self.options.transit_planner
        if planner is None:
            raise PreflightError("no transit planner was given to plan the way to the start")
        s = self.link.state
        here = self._mission_xy(s)
        if here is None:
            raise PreflightError("no position in the mission frame to plan the transit from")
        t0 = np.array([0.0])
        # the stream ramps the plan up from rest (TimeWarp): the transit ends at rest on its start
        start = (self.trajectory.position(t0)[0], np.zeros(2), np.zeros(2))
        velocity = None
        v_ned = s.velocity_ned_m_s
        speed = 0.0 if v_ned is None else float(np.hypot(*v_ned[:2]))
        if moving and v_ned is not None and speed > MOVING_M_S:
            velocity = np.array([v_ned[1], v_ned[0]])  # NED -> x east, y north
        gap = float(np.hypot(*(start[0] - here)))
        if speed <= MOVING_M_S and gap <= self.options.start_tolerance_m:
            # already on the start (a flight resumed where it was held): no curve to fly, and a
            # transit of centimetres has no certifiable turn rate; the start hold takes it there
            self.transit = None
            self._event("transit_skipped", f"{gap:.2f} m from the start, within its {self.options.start_tolerance_m:g} m")
            return
        try:
            self.transit = (planner(here, start, velocity_m_s=velocity, keep_clear=self._keep_clear)
                            if self._keep_clear else planner(here, start, velocity_m_s=velocity))
        except ValueError as exc:  # planner.TransitError (a PlannerError, a ValueError)
            what = "no certified transit from where the vehicle is now" if moving else "refusing to take off"
            raise PreflightError(f"{what}: {exc}") from None
        b = self.transit.bounds
        clearance = "no obstacles" if b.clearance_min_m is None else f"obstacle clearance {b.clearance_min_m:.2f} m"
        if b.clearance_min_m is not None and b.clearance_min_m < self.transit.safety_distance_m:
            clearance += (f" (the vehicle is inside safety_distance_m {self.transit.safety_distance_m:g}: the way "
                          "leaves straight away, never closer)")
        self._event("transit_planned", f"{self.transit.duration_s:.1f} s, {len(self.transit.waypoints) - 1} legs, "
                    f"certified: {clearance}, speed <= {b.speed_max_m_s:.2f} m/s")

    def _wait_to_depart(self) -> None:
        """Phase ``depart_wait``: wait for the team's word (:meth:`depart`), then plan the way to the
        start again round the points it gave, before take-off (a refusal leaves the vehicle on the ground)."""
        self._set_phase(Phase.DEPART_WAIT)
        self._set_detail("waiting for its turn to fly to its start")
        self._wait(lambda s: self._keep_clear is not None, timeout_s=self.options.team_start_timeout_s,
                   what="wait for the team's turn to depart")
        kept = self._keep_clear or ()
        self._event("departing", f"its turn: the way to its start keeps clear of {len(kept)} teammate(s)"
                    + "".join(f"; ({x:.1f}, {y:.1f}) by {d:g} m" for x, y, d in kept))
        if self.options.transit_planner is not None:
            self._plan_transit()

    def _fly_transit(self) -> None:
        if self.transit is None:
            raise PreflightError("no transit was planned before the flight flew it")
        source = PlanSource(self.transit.trajectory, altitude_m=self.altitude_m, time_scale=self.time_scale,
                            drag_per_s=self._drag_ff)
        self.streamer.switch(source, expected_modes=self._expected_modes)
        self._watch(source, self.transit.trajectory)
        self._event("transit_started", f"{source.duration_s:.1f} s around the obstacles")
        self._wait(lambda s: self.streamer.wait_finished(0.0), timeout_s=self._stream_timeout_s(source),
                   what="fly the transit")
        self._watched = None
        self._event("transit_finished", f"max tracking error {self.tracking_error_max_m:.2f} m")

    # the tracking watch -------------------------------------------------------------------
    def _watch(self, source: PlanSource, trajectory: Any) -> None:
        self._watched = (source, trajectory) if self.options.margin_m is not None else None
        self._over_since = None

    def _tracking_error_m(self, s: VehicleState) -> float | None:
        if self._watched is None or self.streamer.source_t0 is None:
            return None
        here = self._mission_xy(s)
        if here is None:
            return None
        stamp = s.position_time_s if self.plane is None else s.global_time_s
        boot_ms = s.position_boot_ms if self.plane is None else s.global_boot_ms
        if stamp is None:
            return None
        # the time the report was measured, on the clock the plan is played on (the vehicle's
        # own boot time, or the receive time on the wall clock): a state read between reports is not late
        measured = self.clock.at_report(boot_ms, stamp) if self.clock is not None else stamp
        source, trajectory = self._watched
        tp = source.plan_time_s(max(0.0, measured - self.streamer.source_t0))
        # the distance to the plan over the last TRACKING_LAG_S of plan time: the link's latency
        # and the telemetry period (times the time scale) are not an error, a lag beyond that is
        ts = np.clip(np.linspace(tp - TRACKING_LAG_S, tp, 11), 0.0, float(trajectory.duration_s))
        want = trajectory.position(ts)
        return float(np.hypot(want[:, 0] - here[0], want[:, 1] - here[1]).min())

    def _check_tracking(self, s: VehicleState) -> None:
        err = self._tracking_error_m(s)
        if err is None:
            return
        self.tracking_error_max_m = max(self.tracking_error_max_m, err)
        margin = float(self.options.margin_m)  # type: ignore[arg-type]
        if self._phase == Phase.GOTO_START:
            # the transit's error is measured and reported (``transit_finished``), not enforced: its
            # first second tracks a vehicle that was just taken over, still settling from the hold
            return
        if err <= margin:
            self._over_since = None
            self._catching_up = False
            return
        if self._catching_up:  # slowed down: the vehicle closes on the setpoint before it is watched again
            return
        now = time.monotonic()
        if self._over_since is None:
            self._over_since = now
        if now - self._over_since > self.options.tracking_window_s:
            raise _Interrupted("tracking_exceeded", (
                f"tracking error {err:.2f} m (max {self.tracking_error_max_m:.2f} m) above the certificate's "
                f"margin {margin:g} m (safety_distance_m) for over {self.options.tracking_window_s:g} s "
                f"during {self._phase}"
            ))

    def _goto_start(self) -> None:
        opts = self.options
        self._set_phase(Phase.GOTO_START)
        if opts.transit_planner is not None:  # again from where the vehicle is now (it may have drifted or be braking)
            self._plan_transit(moving=True)
            if self.transit is not None:
                self._fly_transit()
        first = plan_setpoints(self.trajectory, np.array([0.0]), altitude_m=self.altitude_m)
        target = first.position_ned_m[0]
        yaw = float(first.yaw_rad[0])
        self.streamer.switch(ConstantSource(hold_setpoint(target, yaw_rad=yaw)), expected_modes=self._expected_modes)

        def at_start(s: VehicleState) -> bool:
            here = self._mission_ned(s)
            if here is None or s.velocity_ned_m_s is None or s.yaw_rad is None:
                return False
            err = here - target
            yaw_err = abs(math.remainder(s.yaw_rad - yaw, 2 * math.pi))
            return (
                float(np.hypot(err[0], err[1])) <= opts.start_tolerance_m
                and abs(float(err[2])) <= opts.altitude_tolerance_m
                and yaw_err <= self.start_yaw_tolerance_rad
                and float(np.linalg.norm(s.velocity_ned_m_s)) <= 0.5
            )

        self._wait(at_start, timeout_s=opts.phase_timeout_s / self.time_scale, what="go to the start point")
        self._event("at_start", f"within {opts.start_tolerance_m} m and {opts.start_yaw_tolerance_deg:.0f} deg")

    def _fly_stream(self) -> None:
        team = self.options.team_start
        self._set_phase(Phase.AT_START if team else Phase.PLAN)
        source = PlanSource(
            self.trajectory, altitude_m=self.altitude_m, time_scale=self.time_scale, lead_s=self.options.lead_s,
            drag_per_s=self._drag_ff, ramps_s=self.options.plan_ramps_s,
        )
        self._note_drag()
        self._check_drag()  # a team member refuses before it says it is ready, not after the others started
        if team:
            self._start_on_team_clock(source)
        else:
            self._plan_t0 = time.monotonic()
            self.streamer.switch(source, expected_modes=self._expected_modes)
        self._plan_source = source
        self._plan_clock_t0 = self.streamer.source_t0 if self.clock is not None else None
        self._watch(source, self.trajectory)
        self._event("plan_started", f"{source.duration_s:.1f} s plan at time scale {self.time_scale}, "
                                    f"on the {self._clock_name()}")
        try:
            self._wait(lambda s: self.streamer.wait_finished(0.0), timeout_s=self._stream_timeout_s(source),
                       what="stream the plan")
        except _Interrupted as intr:
            if intr.kind != "tracking_exceeded" or self.options.on_tracking != "slow" or self._slowed:
                raise
            self._slow_down(source, intr.detail)
        self._watched = None
        self._clock_at_plan_end = self._clock_name()
        self._event("plan_finished", f"{self.streamer.sent} setpoints sent")

    def _start_on_team_clock(self, source: PlanSource) -> None:
        """Phase ``at_start``: stream the start setpoint (no mode change) until the team's instant
        comes (:meth:`start_plan_at`), then have the streamer install the plan at that instant of
        the flight clock, and enter phase ``plan``."""
        opts = self.options
        self._set_detail("at its start, waiting for the team's start instant")
        self._wait(lambda s: self._team_start_at is not None, timeout_s=opts.team_start_timeout_s,
                   what="wait at the start for the team's start instant")
        at = self._team_start_at
        assert at is not None
        # the instant on the flight clock (the vehicle's, in wall-equivalent seconds, or the wall's):
        # both run at the wall's rate here, so the few hundred ms to the instant map one to one
        at_clock = self.streamer.clock() + (at - time.monotonic())
        self.streamer.switch_at(source, at_clock, expected_modes=self._expected_modes)
        self._event("team_start", f"plan clock starts at the team's instant, given "
                                  f"{self._team_start_lead_s or 0.0:.3f} s ahead")
        self._wait(lambda s: not self.streamer.switch_pending, timeout_s=max(5.0, at - time.monotonic() + 5.0),
                   what="start the plan at the team's instant")
        self._plan_t0 = at
        self._set_phase(Phase.PLAN)

    def _stream_timeout_s(self, source: PlanSource) -> float:
        """Wall seconds a streamed plan may take: twice its nominal wall duration and 10 s (a
        simulator that lags behind its speed-up is waited for: the plan is on its clock)."""
        return 2.0 * source.flight_duration_s / source.time_scale + 10.0

    def _clock_name(self) -> str:
        if self.clock is None:
            return "ground station's wall clock (plan_clock wall)"
        return ("vehicle's clock" if self.clock.source == "vehicle"
                else f"wall clock for now ({self.clock.why_wall})")

    def _clock_summary(self) -> dict[str, Any]:
        if self.clock is None:
            return {"paced_on": "wall"}
        return {"paced_on": "vehicle", "at_plan_end": self._clock_at_plan_end, "fallbacks_to_wall": self.clock.fallbacks,
                "why_wall": self.clock.why_wall or None}

    def _estimated_drag(self) -> float:
        """The estimated drag to feed forward now: the estimate where the flavour's acceleration
        setpoint feeds the thrust (``Flavor.drag_feed_forward``: PX4), else 0 (recorded only)."""
        if self.drag_estimator is None or self._flavor is None or not self._flavor.drag_feed_forward:
            return 0.0
        return self.drag_estimator.per_s()

    def _note_drag(self) -> None:
        """The drag feed-forward the plan starts with, as an event (and in the summary)."""
        ff = self._drag_ff
        self._drag_at_plan_start = float(ff() if callable(ff) else ff)
        if self.drag_estimator is None:
            self._event("drag_ff", f"fixed at {self._drag_at_plan_start:g} 1/s by the operator")
            return
        est = self.drag_estimator.estimate()
        if est is None:
            self._event("drag_ff", "no estimate yet (too little flight at speed): 0 until the plan's first seconds give one")
        else:
            fed = ("fed forward" if self._require_flavor().drag_feed_forward
                   else f"not fed forward: {self._require_flavor().name} carries the drag in its own velocity controller")
            self._event("drag_ff", f"estimated {est.per_s:.3f} 1/s from {est.seconds:.1f} s of flight at "
                                   f"{est.speed_mean_m_s:.1f} m/s ({est.source}); {fed}")

    def _check_drag(self) -> None:
        """Refuse, before the plan, a plan whose speed the airframe's drag and tilt limit cannot hold."""
        limits = self.options.vehicle_limits
        tilt = None if limits is None else limits.tilt_accel()
        if tilt is None:
            return
        if self.drag_estimator is None:
            k, source = float(self.options.drag_per_s or 0.0), "set by the operator"
        else:
            est = self.drag_estimator.estimate()
            if est is None:
                return
            # the estimate's lower bound (two standard errors): a short transit's estimate is rough
            k = est.per_s - 2.0 * est.stderr_per_s
            source = (f"at least, of {est.per_s:.3f} +- {est.stderr_per_s:.3f} 1/s estimated from "
                      f"{est.seconds:.0f} s of flight")
        why = drag_refusal(self.trajectory, drag_per_s=k, tilt=tilt, source=source)
        if why is not None:
            raise _Interrupted("airframe_limit", why)

    def _drag_summary(self) -> dict[str, Any]:
        est = None if self.drag_estimator is None else self.drag_estimator.estimate()
        return {
            "mode": "fixed" if self.drag_estimator is None else "estimated",
            "fed_forward": self.drag_estimator is None or (self._flavor is not None and self._flavor.drag_feed_forward),
            "per_s_at_plan_start": None if self._drag_at_plan_start is None else round(self._drag_at_plan_start, 4),
            "per_s_final": round(float(self._drag_ff() if callable(self._drag_ff) else self._drag_ff), 4),
            "estimate": None if est is None else est.as_dict(),
        }

    def _slow_down(self, source: PlanSource, detail: str) -> None:
        """``on_tracking="slow"``: the rest of the plan, from rest where the setpoint is, at half the speed."""
        self._slowed = True
        self._slow_detail = detail
        tp = source.plan_time_s(max(0.0, self.streamer.clock() - self.streamer.source_t0))
        rest = self.trajectory.tail(min(tp, float(self.trajectory.duration_s) - 1e-3))
        slow = PlanSource(rest, altitude_m=self.altitude_m, time_scale=0.5 * self.time_scale,
                          drag_per_s=self._drag_ff)
        self._event("tracking_exceeded", f"{detail}; flying the rest of the plan at half the speed")
        self.streamer.switch(slow, expected_modes=self._expected_modes)
        self._watch(slow, rest)
        self._catching_up = True
        self._wait(lambda s: self.streamer.wait_finished(0.0), timeout_s=self._stream_timeout_s(slow),
                   what="stream the plan slowly")
        self._plan_source = slow

    def _fly_mission(self) -> None:
        flavor = self._require_flavor()
        self._set_phase(Phase.MISSION)
        _, waypoints = sample_waypoints(self.trajectory, tolerance_m=0.5)
        plane, altitude_m = self.plane, self.altitude_m
        if plane is None:
            # PX4 and ArduCopter take mission waypoints in global frames only (PX4 answers
            # MAV_MISSION_UNSUPPORTED_FRAME to LOCAL_NED): tie the local frame to the globe at
            # home, whose HOME_POSITION gives both its WGS-84 and its local NED position
            waypoints, plane, altitude_m = self._waypoints_about_home(waypoints)
        items = mission_items(waypoints, altitude_m=altitude_m, plane=plane, home_item=flavor.mission_home_item)
        upload_mission(self.link, items)
        self._event("mission_uploaded", f"{len(items)} items")
        # keep streaming until AUTO is confirmed: PX4 would fail-safe out of OFFBOARD otherwise
        self._expect({flavor.setpoint_mode, flavor.mission_mode})
        self._plan_t0 = time.monotonic()
        with self.link.expect(mission_complete(last_seq=len(items) - 1)) as done:
            self._set_mode(flavor.mission_mode)
            self._stop_stream()
            self._expect({flavor.mission_mode})
            self._wait(lambda s: done.get(0.0) is not None, timeout_s=self.options.phase_timeout_s, what="fly the AUTO mission")
        self._event("mission_finished", f"reached item {len(items) - 1}")

    def _waypoints_about_home(self, waypoints: np.ndarray) -> tuple[np.ndarray, LocalTangentPlane, float]:
        st = self.link.telemetry.wait_for(
            lambda s: s.home_lat_deg is not None and s.home_position_ned_m is not None, timeout_s=5.0
        )
        if st is None:
            raise PreflightError(
                "an AUTO mission needs global waypoints: give the mission a frame.origin, or let the vehicle "
                "send HOME_POSITION (none arrived within 5 s)"
            )
        if st.home_lat_deg is None or st.home_lon_deg is None:  # HOME_POSITION sets both together
            raise PreflightError("HOME_POSITION arrived without a latitude and longitude")
        home = np.asarray(st.home_position_ned_m, dtype=float)
        plane = LocalTangentPlane(lat_deg=st.home_lat_deg, lon_deg=st.home_lon_deg, alt_m=st.home_alt_amsl_m or 0.0)
        shifted = np.asarray(waypoints, dtype=float) - np.array([home[1], home[0]])  # mission x east, y north
        return shifted, plane, self.altitude_m + float(home[2])  # relative to home, which is -home[2] up

    def _end_in_hold(self) -> None:
        flavor = self._require_flavor()
        self._set_phase(Phase.HOLD)
        if self.streamer.running and self._plan_source is not None:
            self.streamer.switch(ConstantSource(self._plan_source.final), expected_modes={flavor.setpoint_mode, flavor.hold_mode})
        self._expect(None)
        self._set_mode(flavor.hold_mode)
        self._stop_stream()
        self._event("holding", flavor.hold_mode)

    # faults ----------------------------------------------------------------------------
    def _handle_interrupt(self, intr: _Interrupted) -> tuple[Outcome, str]:
        """The failure policy, applied (see :class:`FailurePolicy`)."""
        self._stop_stream()
        if intr.kind == "mode_changed":
            self._event("mode_changed", intr.detail)
            return "mode_changed", f"vehicle left the expected mode: {intr.detail}; streaming stopped, pilot in control"
        if intr.kind == "heartbeat_lost":
            self._event("heartbeat_lost", intr.detail)
            mode = self.policy.on_heartbeat_loss
            back = self._wait_link_return()
            if back is None:
                return "heartbeat_lost", f"{intr.detail}; link did not return within {self.policy.link_return_timeout_s:.0f} s"
            self._event("link_regained", f"vehicle in {back.mode}")
            commanded = self._command_mode_best_effort(mode)
            return "heartbeat_lost", f"{intr.detail}; link returned, {commanded}"
        if intr.kind == "tracking_exceeded":
            self._event("tracking_exceeded", intr.detail)
            commanded = self._command_mode_best_effort("hold")
            slowed = " after slowing to half the speed" if self._slowed else ""
            return "tracking_exceeded", f"{intr.detail}{slowed}: the flight left its certificate; {commanded}"
        if intr.kind == "airframe_limit":
            self._event("airframe_limit", intr.detail)
            commanded = self._command_mode_best_effort("hold")
            return "tracking_exceeded", f"{intr.detail}; the plan was not flown, {commanded}"
        if intr.kind in ("aborted", "held"):
            self._event(intr.kind, "by the operator")
            commanded = self._command_mode_best_effort(self.policy.on_abort if intr.kind == "aborted" else "hold")
            return intr.kind, f"{intr.kind} by the operator; {commanded}"  # type: ignore[return-value]
        self._event("stream_error", intr.detail)
        commanded = self._command_mode_best_effort("hold")
        return "link_failed", f"setpoint stream failed: {intr.detail}; {commanded}"

    def _wait_link_return(self) -> VehicleState | None:
        deadline = time.monotonic() + self.policy.link_return_timeout_s
        while time.monotonic() < deadline and self._operator is None:
            back = self.link.telemetry.wait_for(lambda s: s.heartbeat_age_s() < 1.5, timeout_s=0.1)
            if back is not None:
                return back
        return None

    def _command_mode_best_effort(self, which: str) -> str:
        flavor = self._flavor
        if flavor is None:
            return "no vehicle to command"
        mode = flavor.rtl_mode if which == "rtl" else flavor.hold_mode
        try:
            self._set_mode(mode)
        except LinkError as exc:
            self._event("command_failed", f"{mode}: {exc}")
            return f"commanding {mode} failed: {exc}"
        self._event("commanded", mode)
        return f"vehicle commanded to {mode}"

    # waiting ---------------------------------------------------------------------------
    def _wait(self, predicate: Callable[[VehicleState], bool], *, timeout_s: float, what: str) -> VehicleState:
        """Poll ``predicate`` every 20 ms while checking for faults and the operator."""
        deadline = time.monotonic() + timeout_s
        while True:
            if self._operator is not None:
                raise _Interrupted(self._operator, "operator request")
            result = self.streamer.result
            if result is not None and not self._stream_stopped_by_us:
                raise _Interrupted(result.reason, result.detail)
            state = self.link.state
            if state.heartbeat_age_s() > self.heartbeat_timeout_s:
                raise _Interrupted("heartbeat_lost", f"no vehicle heartbeat for {state.heartbeat_age_s():.1f} s during {what}")
            self._check_tracking(state)
            if predicate(state):  # before the mode check: an AUTO mission ends in hold by itself
                return state
            expected = self._expected_modes
            if expected is not None and state.mode not in expected:
                raise _Interrupted("mode_changed", f"vehicle switched to {state.mode} during {what} (expected {'/'.join(sorted(expected))})")
            if time.monotonic() >= deadline:
                raise PhaseTimeout(what, timeout_s, self._describe(state))
            time.sleep(_POLL_S)

    def _stop_stream(self) -> None:
        self._stream_stopped_by_us = True
        self.streamer.stop()

    def _set_mode(self, mode: str) -> None:
        # 5 tries of 1 s and 4 s for the heartbeat: a lossy radio (10 % each way) still
        # gets a command through with probability 1 - 0.19^5
        commands.set_mode(self.link, mode, flavor=self._require_flavor(), retries=self.options.command_retries, confirm_timeout_s=4.0)

    def _expect(self, modes: set[str] | None) -> None:
        self._expected_modes = None if modes is None else frozenset(m.upper() for m in modes)
        self.streamer.expect_modes(self._expected_modes)

    def _require_flavor(self) -> Flavor:
        if self._flavor is None:
            raise PreflightError("flavour unknown: no vehicle heartbeat")
        return self._flavor

    @staticmethod
    def _describe(s: VehicleState) -> str:
        pos = "unknown" if s.position_ned_m is None else np.array2string(np.asarray(s.position_ned_m), precision=2)
        return f"vehicle at NED {pos}, mode {s.mode}, armed {s.armed}"

    # bookkeeping (reader / streamer threads) ---------------------------------------------
    def _event(self, kind: str, detail: str) -> None:
        self.recorder.event(kind, detail)

    def _set_phase(self, phase: Phase) -> None:
        self._phase = phase
        self._detail = ""
        self.recorder.recording = phase in (Phase.PLAN, Phase.MISSION)
        if phase == Phase.HOLD and self.mission_upload:
            self._plan_time_s = float(self.trajectory.duration_s)  # AUTO reached the last waypoint
        self._emit_progress(self._plan_time_s)

    def _on_link_event(self, kind: str, detail: str) -> None:
        self._event(kind, detail)
        if kind == "statustext" and self._phase in (Phase.CONNECT, Phase.PREFLIGHT, Phase.TAKEOFF):
            self._detail = f"vehicle says: {detail}"
            self._emit_progress(self._plan_time_s)

    def _set_detail(self, detail: str) -> None:
        """A line for the progress display (what the flight waits for, what the vehicle said)."""
        if detail != self._detail:
            self._detail = detail
            self._event("waiting", detail)
            self._emit_progress(self._plan_time_s)

    def _emit_progress(self, plan_time_s: float, plan_clock_s: float | None = None) -> None:
        """Progress with the plan time flown so far (it never goes back, whatever the phase) and,
        while the plan streams, its clock (``plan_clock_s``: plan seconds since the plan started,
        before the warp; the same function of it gives every member of a team its plan time)."""
        self._plan_time_s = max(self._plan_time_s, plan_time_s)
        if self._progress is not None:
            try:
                self._progress(FlightProgress(
                    str(self._phase), self._plan_time_s, float(self.trajectory.duration_s), self._detail,
                    plan_clock_s,
                ))
            except Exception:  # noqa: BLE001 - a display bug must not stop a flight
                _log.exception("progress callback failed")

    def _on_tick(self, elapsed_s: float, setpoint: Any) -> None:
        if self._phase == Phase.PLAN and self._plan_source is not None:
            clock = None if self._slowed else round(elapsed_s * self.time_scale, 4)
            self._emit_progress(self._plan_source.plan_time_s(elapsed_s), clock)

    def _on_overrun(self, skipped: int, behind_s: float) -> None:
        # when and in which phase the stream fell behind: a flight report's overruns then say where they were
        self._event("stream_overrun", f"{self._phase}: {skipped} tick{'s' if skipped != 1 else ''} skipped, "
                                      f"the stream {behind_s * 1000:.0f} ms behind its next tick")

    def _report(self, outcome: Outcome, message: str) -> FlightReport:
        streamed = self._plan_source is not None and not self.mission_upload
        tracking = self.recorder.tracking(
            self.trajectory, plan_start_s=self._plan_t0, time_scale=self.time_scale,
            clock_start_s=self._plan_clock_t0 if streamed else None,
            warp=self._plan_source.warp if streamed and self._plan_source else None, altitude_m=self.altitude_m,
        )
        return FlightReport(
            outcome=outcome,
            message=message,
            flavor=self._flavor.name if self._flavor else None,
            tracking=tracking,
            events=self.events,
            setpoints_sent=self.streamer.sent,
            stream_overruns=self.streamer.overruns,
            duration_wall_s=round(time.monotonic() - self._t0, 3),
            tlog_path=str(self.link.tlog.path) if self.link.tlog is not None else None,
            summary_path=str(self.summary_path) if self.summary_path is not None else None,
            options={
                "altitude_m": self.altitude_m, "rate_hz": self.streamer.rate_hz, "time_scale": self.time_scale,
                "policy": self.policy.__dict__, "mission_upload": self.mission_upload,
                "airborne_handover": self.options.airborne_handover, "lead_s": self.options.lead_s, "drag_per_s": self.options.drag_per_s,
                "drag_ff": self._drag_summary(), "plan_clock": self._clock_summary(),
                "ready_wait_s": None if self.ready_wait_s is None else round(self.ready_wait_s, 2),
                "frame": ("local_ned_about_home" if self._about_home() else "global_int") if self.plane is not None
                else "local_ned",
                "tracking_margin_m": self.options.margin_m, "on_tracking": self.options.on_tracking,
                "tracking_error_max_m": round(self.tracking_error_max_m, 3),
                "transit": None if self.transit is None else {
                    "duration_s": round(self.transit.duration_s, 3),
                    "waypoints_m": np.round(self.transit.waypoints, 3).tolist(),
                    "clearance_min_m": self.transit.bounds.clearance_min_m,
                    "speed_max_m_s": self.transit.bounds.speed_max_m_s,
                },
            },
        )


def _climb_on_setpoints(flight: Flight, climb: Setpoints) -> None:
    """PX4: stream the climb setpoint, switch to OFFBOARD, arm; the setpoint itself lifts off.

    PX4 accepts OFFBOARD only with a setpoint fresher than COM_OF_LOSS_T, and after a
    landing it stays in the last mode chosen: arming again from OFFBOARD can be refused
    until another mode is selected, so a vehicle found in OFFBOARD on the ground is
    first put in its hold mode.
    """
    flavor = flight._require_flavor()
    if flight.link.state.mode == flavor.setpoint_mode:
        flight._set_mode(flavor.hold_mode)
    flight.streamer.start(ConstantSource(climb), expected_modes=None)
    flight._warm_up_stream()
    flight._set_mode(flavor.setpoint_mode)
    flight._expect({flavor.setpoint_mode})
    flight._arm()


def _nav_takeoff(flight: Flight, climb: Setpoints) -> None:
    """ArduCopter: GUIDED, arm, MAV_CMD_NAV_TAKEOFF (relative altitude); setpoints after that."""
    flavor = flight._require_flavor()
    opts = flight.options
    flight._set_mode(flavor.setpoint_mode)
    flight._expect({flavor.setpoint_mode})
    flight._arm()
    try:
        commands.takeoff(flight.link, altitude_m=flight.altitude_m, flavor=flavor, retries=opts.command_retries)
    except CommandDenied as exc:
        # a refused *retry*: the first takeoff was likely executed and its ack lost
        # ("already flying"); believe it only if the vehicle is seen climbing
        if exc.attempt == 0 or flight.link.telemetry.wait_for(
            lambda s: s.altitude_m is not None and s.altitude_m > 0.5, timeout_s=5.0
        ) is None:
            raise
        flight._event("takeoff_ack_lost", f"retry answered {exc}, but the vehicle is climbing")
    flight._event("takeoff", f"MAV_CMD_NAV_TAKEOFF to {flight.altitude_m:.1f} m")



def fly_plan(
    link: VehicleLink,
    trajectory: Any,
    options: FlightOptions | None = None,
    *,
    progress: ProgressCallback | None = None,
    **option_fields: Any,
) -> FlightReport:
    """Fly ``trajectory`` on ``link``'s vehicle and return the :class:`FlightReport`.

    Give ``options``, or its fields as keywords (``altitude_m=20, time_scale=5``).
    For a flight that another thread can stop, build a :class:`Flight` and call ``run()``.
    """
    if options is None:
        options = FlightOptions(**option_fields)
    elif option_fields:
        options = dataclasses.replace(options, **option_fields)
    return Flight(link, trajectory, options, progress=progress).run()
