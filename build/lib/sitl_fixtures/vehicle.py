"""The simulated vehicle: modes, arming, OFFBOARD/GUIDED rules, readiness, mission flight.

Wire-free: the autopilot loop turns MAVLink into calls on `Vehicle` and turns
its `outbox` (STATUSTEXT lines, mission events) back into MAVLink. Time here
is simulated time (`time_s`, advanced by `advance`); positions are NED metres
about home (see `dynamics`). Results are MAV_RESULT codes. Everything that
differs between PX4 and ArduCopter comes from the flavour's `Profile`
(`profiles`): no flavour test in this module.

Readiness (`ready_after_s`, simulated seconds): like the real autopilots, the
vehicle refuses to arm until its estimator has settled. PX4 answers
TEMPORARILY_REJECTED with "Arming denied: Resolve system health failures
first"; ArduCopter refuses GUIDED (and the other position modes) with FAILED
and arming there with "PreArm: Need Position Estimate". `prearm_ok` is the
SYS_STATUS MAV_SYS_STATUS_PREARM_CHECK health bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_fixtures.dynamics import Body, Limits, Setpoint, step
from sitl_fixtures.faults import Faults
from sitl_fixtures.geo import FlatEarth
from sitl_fixtures.mission import MissionItem
from sitl_fixtures.mission_flight import acceptance_radius_m, course_rad, item_target_ned, reached
from sitl_fixtures.params import Params
from sitl_fixtures.profiles import MANUAL_MODES, KinematicRefs, Profile, tilt_accel_m_s2

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
TEMP_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
FAILED = mavlink.MAV_RESULT_FAILED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
FORCE_MAGIC = 21196
HOLD_MODES = frozenset(
    {"HOLD", "LOITER", "POSCTL", "ALTCTL", "MANUAL", "STABILIZED", "ACRO",
     "STABILIZE", "ALT_HOLD", "POSHOLD", "BRAKE"}
)
ALT_TOLERANCE_M = 0.3
BOOT_TEXT_AT_S = 1.5  # PX4 said "Preflight Fail: ..." 1.5 s after its first heartbeat


@dataclass
class Event:
    """Something the link should report: a STATUSTEXT or a mission event."""

    kind: str  # "text", "reached", "current", "home"
    severity: int = mavlink.MAV_SEVERITY_INFO
    text: str = ""
    seq: int = 0


@dataclass
class FlightPlan:
    """The current guidance target and RTL / mission bookkeeping."""

    setpoint: Setpoint = field(default_factory=Setpoint)
    phase: str = ""  # RTL: climb / return / land; takeoff; mission; descend (no RC)
    takeoff_alt_m: float = 0.0
    cruise_m_s: float | None = None


class Vehicle:
    """State machine and physics of one fake multirotor.

    `limits` are the airframe's own caps; the flavour's speed and acceleration
    parameters, read live, bound it further (see `limits_now`).
    """

    def __init__(
        self, *, profile: Profile, origin: FlatEarth, limits: Limits, params: Params,
        faults: Faults, ready_after_s: float = 0.0,
    ) -> None:
        self.profile = profile
        self.origin = origin
        self.limits = limits
        self.params = params
        self.faults = faults
        self.ready_after_s = float(ready_after_s)
        self.time_s = 0.0
        self.body = Body()
        self.armed = False
        self.landed = True
        self.mode = profile.boot_mode
        self.mode_since_s = 0.0
        self.plan = FlightPlan()
        self.mission: tuple[MissionItem, ...] = ()
        self.mission_current = 0
        self.mission_done = False
        self.last_setpoint_time_s: float | None = None
        self._landed_since_s = 0.0
        self._has_flown = False
        self._boot_said = not profile.texts.boot or self.ready_after_s <= 0.0
        self._home_said = False
        self.outbox: list[Event] = []
        self._enter_hold()

    @property
    def flavor(self) -> str:
        return self.profile.flavor

    # ---------------------------------------------------------------- readiness
    @property
    def ready(self) -> bool:
        """The estimator has settled: position modes and arming are possible."""
        return self.time_s >= self.ready_after_s

    @property
    def gps_fix_type(self) -> int:
        """GPS_RAW_INT.fix_type now (0, no GPS, until the receiver is detected)."""
        if self.time_s >= self.profile.gps_at * self.ready_after_s:
            return self.profile.gps_fix_type
        return mavlink.GPS_FIX_TYPE_NO_GPS

    @property
    def home_set(self) -> bool:
        """ArduCopter sets home with the EKF origin (measured 20 s of 44.6 s); PX4 at once."""
        return self.time_s >= self.profile.home_at * self.ready_after_s

    @property
    def prearm_ok(self) -> bool:
        """The SYS_STATUS pre-arm health bit: the checks for the current mode pass."""
        if self.time_s < self.profile.prearm_at * self.ready_after_s:
            return False
        return self._mode_arm_problem(self.mode) is None

    def _mode_arm_problem(self, mode: str) -> str | None:
        """Why arming in `mode` fails now (None: it would pass the checks)."""
        if not self.ready and mode in self.profile.position_modes:
            return self.profile.texts.not_ready
        if mode == "OFFBOARD" and not self.offboard_stream_ok():
            return "Arming denied: no offboard signal"  # PX4 arming check "offboard"
        if self.profile.manual_modes_need_rc and mode in MANUAL_MODES:
            return "Arming denied: manual control lost"  # PX4 without RC
        return None

    # ----------------------------------------------------------------- helpers
    def say(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        """Queue a STATUSTEXT (the link splits or cuts it at MAVLink's 50 characters)."""
        self.outbox.append(Event("text", severity=severity, text=text))

    def _stopping_point(self) -> NDArray[np.float64]:
        v = self.body.velocity_ned_m_s
        speed = float(np.linalg.norm(v))
        return self.body.position_ned_m + v * (speed / (2.0 * self.limits_now().max_accel_m_s2))

    def _enter_hold(self) -> None:
        target = self._stopping_point()
        if self.landed:
            target[2] = 0.0
        self.plan = FlightPlan(Setpoint(position_ned_m=target, yaw_rad=self.body.yaw_rad))

    def _set_mode(self, name: str, *, reason: str = "",
                  severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        if name != self.mode:
            self.mode = name
            self.mode_since_s = self.time_s
            self.say(f"{reason}{name}" if reason else f"Mode changed to {name}", severity)
        self._plan_for_mode()

    def _plan_for_mode(self) -> None:
        if self.mode in HOLD_MODES or self.mode in ("OFFBOARD", "GUIDED"):
            self._enter_hold()
        elif self.mode == "LAND":
            self._enter_land()
        elif self.mode == "RTL":
            self.plan = FlightPlan(phase="climb")
        elif self.mode == "TAKEOFF":
            self._enter_hold()
            self.plan.takeoff_alt_m = self._default_takeoff_alt_m()
            self.plan.phase = "takeoff"
        elif self.mode == "AUTO":
            self.mission_done = False
            self.plan = FlightPlan(phase="mission")

    def _enter_land(self, *, phase: str = "land", at_xy_m: NDArray[np.float64] | None = None) -> None:
        """Descend at the land speed, above ``at_xy_m`` (north, east) or where the vehicle is."""
        x, y = self.body.position_ned_m[:2] if at_xy_m is None else at_xy_m
        self.plan = FlightPlan(
            Setpoint(position_ned_m=np.array([x, y, math.nan]),
                     velocity_ned_m_s=np.array([0.0, 0.0, self.profile.land_speed.read(self.params)]),
                     yaw_rad=self.body.yaw_rad),
            phase=phase,
        )

    def _default_takeoff_alt_m(self) -> float:
        ref = self.profile.takeoff_alt
        return self.profile.takeoff_alt_default_m if ref is None else ref.read(self.params)

    def _cruise_m_s(self) -> float:
        if self.plan.cruise_m_s is not None:
            return self.plan.cruise_m_s
        return self.profile.cruise.read(self.params)

    def limits_now(self) -> Limits:
        """The kinematic limits in force: the airframe's caps and the flavour's parameters.

        In the setpoint mode (OFFBOARD / GUIDED) PX4 is bounded by MPC_XY_VEL_MAX and
        MPC_ACC_HOR_MAX (and the tilt MPC_TILTMAX_AIR), ArduCopter by WPNAV_SPEED and
        WPNAV_ACCEL (and ANGLE_MAX); in the automatic modes PX4 uses MPC_ACC_HOR and
        MPC_YAWRAUTO_MAX, and both fly at the cruise speed (MPC_XY_CRUISE, WPNAV_SPEED,
        or a DO_CHANGE_SPEED).
        """
        p = self.params
        automatic = self.mode in ("AUTO", "RTL", "TAKEOFF", "LAND")
        refs: KinematicRefs = self.profile.auto_limits if automatic else self.profile.setpoint_limits
        cap = self.limits
        speed = min(cap.max_speed_m_s, refs.speed_xy.read(p))
        if self.mode in ("AUTO", "RTL"):
            speed = min(speed, self._cruise_m_s())
        accel = min(cap.max_accel_m_s2, refs.accel_xy.read(p))
        if refs.tilt_deg is not None:
            accel = min(accel, tilt_accel_m_s2(refs.tilt_deg.read(p)))
        return Limits(
            max_speed_m_s=max(speed, 0.0),
            max_climb_m_s=max(min(cap.max_climb_m_s, refs.climb.read(p)), 0.1),
            max_descent_m_s=max(min(cap.max_descent_m_s, refs.descent.read(p)), 0.1),
            max_accel_m_s2=max(accel, 0.1),
            max_yaw_rate_rad_s=max(math.radians(refs.yaw_rate_deg_s.read(p)), 0.01),
            drag_per_s=self._drag_per_s(),
        )

    def _drag_per_s(self) -> float:
        """The linear drag (1/s): PX4 SIH's SIH_KDV / SIH_MASS, read live as SIH does; else the airframe's."""
        p = self.params
        if p.index_of("SIH_KDV") is not None and p.index_of("SIH_MASS") is not None and p.get("SIH_MASS") > 0:
            return min(max(p.get("SIH_KDV") / p.get("SIH_MASS"), 0.0), 5.0)
        return self.limits.drag_per_s

    # ---------------------------------------------------------------- commands
    def request_arm(self, *, arm: bool, force: bool) -> int:
        """MAV_CMD_COMPONENT_ARM_DISARM: the MAV_RESULT, with a STATUSTEXT on refusal."""
        if not arm:
            return self._request_disarm(force=force)
        if self.armed:
            return ACCEPTED
        texts = self.profile.texts
        reject = self.faults.reject_arm
        if reject:
            reason = reject if isinstance(reject, str) else "preflight checks failed"
            self.say(texts.arm_denied + reason, mavlink.MAV_SEVERITY_CRITICAL)
            return self.profile.refused
        if self.mode in self.profile.no_arm_modes and not force:
            self.say(texts.mode_not_armable.format(mode=self.mode), mavlink.MAV_SEVERITY_CRITICAL)
            return self.profile.refused
        if not force:
            early = self.time_s < self.profile.prearm_at * self.ready_after_s
            problem = texts.early if early else self._mode_arm_problem(self.mode)
            if problem is not None:
                self.say(problem, mavlink.MAV_SEVERITY_CRITICAL)
                return self.profile.refused
        if not self.landed:
            self.say(texts.arm_denied + "vehicle is not landed", mavlink.MAV_SEVERITY_CRITICAL)
            return self.profile.refused
        self.armed = True
        self._has_flown = False
        self._landed_since_s = self.time_s
        if self.mode != "TAKEOFF":  # keep a takeoff altitude commanded before arming
            self._plan_for_mode()
        self.say(texts.armed)
        return ACCEPTED

    def _request_disarm(self, *, force: bool) -> int:
        if not self.armed:
            return ACCEPTED
        if not self.landed and not force:
            self.say("Disarming denied: not landed", mavlink.MAV_SEVERITY_CRITICAL)
            return self.profile.refused
        self._disarm(self.profile.texts.disarmed)
        return ACCEPTED

    def _disarm(self, text: str) -> None:
        self.armed = False
        self.say(text)

    def offboard_stream_ok(self) -> bool:
        """PX4: the last setpoint is fresher than COM_OF_LOSS_T (simulated seconds).

        What PX4 1.15 checks before it offers OFFBOARD (measured: one setpoint,
        then the mode switch, is accepted). A flavour without the rule: True.
        """
        ref = self.profile.setpoint_timeout
        if ref is None:
            return True
        last = self.last_setpoint_time_s
        return last is not None and self.time_s - last <= ref.read(self.params)

    def request_mode(self, name: str | None) -> int:
        """A DO_SET_MODE / SET_MODE request for mode `name` (None: no such mode)."""
        if name is None:
            return self.profile.unknown_mode
        if name == self.mode:
            return ACCEPTED
        refusal = self._mode_refusal(name)
        if refusal is not None:
            if self.profile.mode_refusal_says:
                self.say(f"Switching to {name} is currently not available",
                         mavlink.MAV_SEVERITY_CRITICAL)
            elif refusal:
                self.say(refusal, mavlink.MAV_SEVERITY_WARNING)
            return self.profile.refused
        if name == "AUTO":
            self.mission_current = self._first_mission_seq()
            self.outbox.append(Event("current", seq=self.mission_current))
        self._set_mode(name)
        return ACCEPTED

    def _mode_refusal(self, name: str) -> str | None:
        """Why `name` is refused now ("" : refused without a STATUSTEXT); None: allowed."""
        if name in self.faults.reject_mode:
            return "Flight mode change failed"
        if not self.ready and name in self.profile.position_modes and self.profile.modes_wait_for_ready:
            return ""  # ArduCopter: needs position; measured, it says nothing
        if name == "OFFBOARD" and not self.offboard_stream_ok():
            return "Offboard setpoints not streaming"
        if name == "AUTO":
            if self._first_mission_seq() >= len(self.mission):
                return "Mode change to AUTO failed: no mission"
            first = self.mission[self._first_mission_seq()]
            if (self.profile.auto_needs_takeoff_on_ground and self.armed and self.landed
                    and first.command != mavlink.MAV_CMD_NAV_TAKEOFF):
                return "Auto: Missing Takeoff Cmd"
        return None

    def _first_mission_seq(self) -> int:
        first = self.profile.first_mission_seq
        if first == 0:
            return min(self.mission_current, max(len(self.mission) - 1, 0))
        return max(self.mission_current, first)  # ArduPilot: slot 0 is home

    def takeoff(self, *, alt_param_m: float) -> int:
        """MAV_CMD_NAV_TAKEOFF: PX4 param7 is AMSL (NaN: MIS_TAKEOFF_ALT); ArduPilot's is relative."""
        if self.profile.takeoff_mode:
            if "TAKEOFF" in self.faults.reject_mode:
                self.say("Switching to TAKEOFF is currently not available",
                         mavlink.MAV_SEVERITY_CRITICAL)
                return self.profile.refused
            self._set_mode("TAKEOFF")
            if math.isfinite(alt_param_m):
                self.plan.takeoff_alt_m = max(alt_param_m - self.origin.alt0_m, 0.5)
            return ACCEPTED
        if self.mode != self.profile.setpoint_mode or not self.armed or not self.landed:
            self.say("Takeoff: must be armed, landed and in GUIDED", mavlink.MAV_SEVERITY_WARNING)
            return self.profile.refused
        alt = alt_param_m if math.isfinite(alt_param_m) and alt_param_m > 0 \
            else self.profile.takeoff_alt_default_m
        p = self.body.position_ned_m
        self.plan = FlightPlan(
            Setpoint(position_ned_m=np.array([p[0], p[1], -alt]), yaw_rad=self.body.yaw_rad),
            phase="takeoff", takeoff_alt_m=alt,
        )
        self.landed = False
        return ACCEPTED

    def command_mode(self, name: str) -> int:
        """NAV_LAND / NAV_RETURN_TO_LAUNCH: a mode switch with the same refusal rules."""
        return self.request_mode(name)

    def start_mission(self, *, first_seq: int) -> int:
        """MAV_CMD_MISSION_START: fly the stored mission from `first_seq` in AUTO."""
        if first_seq > 0:
            self.mission_current = first_seq
        return self.request_mode("AUTO")

    def set_mission_current(self, seq: int) -> None:
        """MISSION_SET_CURRENT: continue the mission at `seq` (ignored when out of range)."""
        if 0 <= seq < len(self.mission):
            self.mission_current = seq
            self.mission_done = False
            if self.mode == "AUTO":
                self.plan.phase = "mission"

    def reposition(self, *, target_ned_m: NDArray[np.float64], change_mode: bool) -> int:
        """MAV_CMD_DO_REPOSITION: PX4 holds at the target; ArduPilot flies there in GUIDED."""
        if not self.armed or self.landed:
            return self.profile.refused
        wanted = self.profile.reposition_mode
        if self.mode == wanted:
            result = ACCEPTED
        elif wanted == self.profile.hold_mode or change_mode:
            result = self.request_mode(wanted)
        else:
            result = self.profile.refused
        if result == ACCEPTED:
            self.plan = FlightPlan(Setpoint(position_ned_m=target_ned_m, yaw_rad=self.body.yaw_rad))
        return result

    def leave_setpoint_mode(self) -> None:
        """Scripted fault: the vehicle drops to HOLD / LOITER by itself and says so."""
        self._set_mode(self.profile.hold_mode, reason="Failsafe: left offboard, switching to ",
                       severity=mavlink.MAV_SEVERITY_WARNING)

    def gcs_loss_timeout_s(self) -> float | None:
        """Wall seconds without a GCS HEARTBEAT before the data-link failsafe; None: disabled."""
        if not self.profile.gcs_loss_enabled(self.params):
            return None
        return self.profile.gcs_timeout.read(self.params)

    def gcs_lost(self) -> None:
        """Data-link failsafe (PX4 NAV_DLL_ACT, ArduCopter FS_GCS_ENABLE), in flight only."""
        if not self.armed or self.landed:
            return
        action = self.profile.gcs_loss_action(self.params, self.mode)
        self.say("Failsafe: GCS connection lost", mavlink.MAV_SEVERITY_CRITICAL)
        if action is not None:
            self._set_mode(action, reason="Failsafe: data link lost, ",
                           severity=mavlink.MAV_SEVERITY_WARNING)

    # --------------------------------------------------------------- setpoints
    def on_setpoint(self, sp: Setpoint) -> bool:
        """A SET_POSITION_TARGET_* arrived; True when the vehicle will follow it."""
        self.last_setpoint_time_s = self.time_s
        profile = self.profile
        if self.mode != profile.setpoint_mode:
            return False  # PX4 keeps the stream alive for a later OFFBOARD switch
        if profile.setpoints_need_armed and not self.armed:
            return False
        if profile.ground_setpoints_need_takeoff and self.landed and self.plan.phase != "takeoff":
            return False  # ArduCopter stays on the ground in GUIDED until NAV_TAKEOFF
        self.plan = FlightPlan(sp)
        return True

    # ------------------------------------------------------------------ physics
    def advance(self, dt_s: float) -> None:
        """Run the mode logic and integrate the body over dt_s simulated seconds."""
        self.time_s += dt_s
        self._boot_events()
        self._mode_logic()
        self.body = step(self.body, self.plan.setpoint, self.limits_now(), dt_s=dt_s,
                         airborne=self.armed)
        self._update_landed()

    def _boot_events(self) -> None:
        if not self._boot_said and self.time_s >= min(BOOT_TEXT_AT_S, 0.5 * self.ready_after_s):
            self._boot_said = True
            if not self.ready:
                for text in self.profile.texts.boot:
                    self.say(text, mavlink.MAV_SEVERITY_CRITICAL)
        if not self._home_said and self.home_set and self.profile.home_announced:
            self._home_said = True
            self.outbox.append(Event("home"))

    def _update_landed(self) -> None:
        z, vz = float(self.body.position_ned_m[2]), float(self.body.velocity_ned_m_s[2])
        was = self.landed
        if z < -0.1:
            self.landed = False
            self._has_flown = True
        elif z >= -0.01 and vz >= 0.0 and not self._climbing():
            self.landed = True
        if self.landed and not was:
            self._landed_since_s = self.time_s
            self.say(self.profile.texts.landed)
        if self.armed and self.landed:
            self._auto_disarm()

    def _climbing(self) -> bool:
        p = self.plan.setpoint.position_ned_m
        v = self.plan.setpoint.velocity_ned_m_s
        up_pos = p is not None and math.isfinite(p[2]) and p[2] < -0.05
        up_vel = v is not None and math.isfinite(v[2]) and v[2] < -0.05
        return self.armed and (up_pos or up_vel)

    def _auto_disarm(self) -> None:
        profile = self.profile
        on_ground_s = self.time_s - self._landed_since_s
        landed_s = profile.landed_disarm_s if profile.landed_disarm is None \
            else profile.landed_disarm.read(self.params)
        if self._has_flown and landed_s > 0 and on_ground_s >= landed_s:
            self._disarm(profile.texts.landed_disarm)
            if profile.after_landing_mode is not None and self.mode in ("LAND", "RTL"):
                self._set_mode(profile.after_landing_mode)
            return
        delay = profile.preflight_disarm.read(self.params)
        if delay > 0 and on_ground_s >= delay:
            self._disarm(profile.texts.preflight_disarm)

    def _mode_logic(self) -> None:
        profile = self.profile
        if (profile.setpoint_timeout is not None and self.mode == profile.setpoint_mode
                and self.armed and not self.offboard_stream_ok()):
            self._setpoint_stream_lost()
            return
        if self.mode == profile.setpoint_mode and self._velocity_guidance_stale():
            self._enter_hold()  # ArduCopter stops when velocity targets stop (GUID_TIMEOUT)
        if self.mode == "TAKEOFF" and self.armed:
            self._takeoff_mode()
        elif self.mode == "RTL" and self.armed:
            self._rtl()
        elif self.mode == "AUTO" and self.armed:
            self._fly_mission()
        elif self.plan.phase == "takeoff" and self.mode == profile.setpoint_mode:
            if -self.body.position_ned_m[2] >= self.plan.takeoff_alt_m - ALT_TOLERANCE_M:
                self.plan.phase = ""

    def _setpoint_stream_lost(self) -> None:
        """PX4 OFFBOARD loss: "Failsafe activated", then COM_OBL_RC_ACT's mode.

        With no RC (SITL has none) PX4 cannot fly a manual mode: it keeps the
        mode in its heartbeat and descends at MPC_LAND_SPEED (measured with the
        default COM_OBL_RC_ACT 0, Position).
        """
        target = self.profile.setpoint_loss_mode(self.params)
        self.say("Failsafe activated", mavlink.MAV_SEVERITY_WARNING)
        self._set_mode(target, reason="Failsafe: offboard lost, switching to ",
                       severity=mavlink.MAV_SEVERITY_WARNING)
        if target in MANUAL_MODES:
            self._enter_land(phase="descend")

    def _velocity_guidance_stale(self) -> bool:
        ref = self.profile.velocity_timeout
        sp = self.plan.setpoint
        if ref is None or sp.position_ned_m is not None or sp.velocity_ned_m_s is None:
            return False
        last = self.last_setpoint_time_s
        return last is not None and self.time_s - last > ref.read(self.params)

    def _takeoff_mode(self) -> None:
        p = self.plan.setpoint.position_ned_m
        alt = self.plan.takeoff_alt_m
        if p is not None and p[2] != -alt:
            self.plan.setpoint = Setpoint(position_ned_m=np.array([p[0], p[1], -alt]),
                                          yaw_rad=self.body.yaw_rad)
            self.landed = False
        if -self.body.position_ned_m[2] >= alt - ALT_TOLERANCE_M:
            self._set_mode(self.profile.hold_mode, reason="Takeoff complete, ")

    def _rtl(self) -> None:
        p = self.body.position_ned_m
        alt = max(self.profile.rtl_alt.read(self.params), -float(p[2]))
        if self.plan.phase == "climb":
            self.plan.setpoint = Setpoint(position_ned_m=np.array([p[0], p[1], -alt]))
            self.plan.takeoff_alt_m = alt
            if -p[2] >= alt - ALT_TOLERANCE_M or self.landed:
                self.plan.phase = "return"
        if self.plan.phase == "return":
            target = np.array([0.0, 0.0, -self.plan.takeoff_alt_m])
            self.plan.setpoint = Setpoint(position_ned_m=target)
            near = float(np.linalg.norm(p[:2])) < 1.0
            if near and float(np.linalg.norm(self.body.velocity_ned_m_s)) < 1.0:
                self._enter_land()

    def _fly_mission(self) -> None:
        seq = self.mission_current
        if self.mission_done or seq >= len(self.mission):
            return
        item = self.mission[seq]
        cmd = item.command
        if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            if item.param2 > 0:
                self.plan.cruise_m_s = item.param2
            self._advance_mission(seq)
            return
        if cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._advance_mission(seq)
            self._set_mode("RTL")
            return
        p = self.body.position_ned_m
        target = item_target_ned(item, origin=self.origin, here_ned_m=p)
        if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            target[:2] = p[:2]  # a vertical climb where the vehicle stands
        if cmd == mavlink.MAV_CMD_NAV_LAND:
            if self.plan.phase != "land":
                self._enter_land(at_xy_m=target[:2])
            if self.landed:
                self._advance_mission(seq)
            return
        cruise = self.plan.cruise_m_s
        self.plan.setpoint = Setpoint(position_ned_m=target, yaw_rad=course_rad(p, target))
        self.plan.cruise_m_s = cruise
        self.plan.phase = "mission-item"
        if cmd == mavlink.MAV_CMD_NAV_LOITER_UNLIM:
            return
        radius = acceptance_radius_m(item, default_m=self.profile.acceptance_radius.read(self.params))
        if reached(p, target, radius_m=radius):
            self._advance_mission(seq)

    def _advance_mission(self, seq: int) -> None:
        """Item `seq` is reached: one MISSION_ITEM_REACHED, then the next item or the end."""
        self.outbox.append(Event("reached", seq=seq))
        if seq + 1 < len(self.mission):
            self.mission_current = seq + 1
            self.outbox.append(Event("current", seq=self.mission_current))
            return
        self.mission_done = True  # the last item: reported once, the vehicle holds there
        if self.mode == "AUTO":
            if self.profile.mission_end_hold:
                self._set_mode(self.profile.hold_mode, reason="Mission finished, switching to ")
            else:
                self.say("Mission complete")
                self._enter_hold()

    def set_mission(self, items: tuple[MissionItem, ...]) -> None:
        """A new mission was stored: restart it from its first item."""
        self.mission = items
        self.mission_done = False
        self.mission_current = min(self.profile.first_mission_seq, len(items))
        if self.mode == "AUTO":
            self._plan_for_mode()
