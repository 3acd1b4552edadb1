"""The simulated vehicle: modes, arming, OFFBOARD/GUIDED rules, mission flight.

Wire-free: the autopilot loop turns MAVLink into calls on `Vehicle` and turns
its `outbox` (STATUSTEXT lines, mission events) back into MAVLink. Time here
is simulated time (`time_s`, advanced by `advance`); positions are NED metres
about home (see `dynamics`). Results are MAV_RESULT codes, chosen per flavour
the way the real firmware answers (PX4 refuses a mode or arm request with
TEMPORARILY_REJECTED, ArduCopter with FAILED).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_fixtures import modes
from sitl_fixtures.dynamics import Body, Limits, Setpoint, step
from sitl_fixtures.faults import Faults
from sitl_fixtures.geo import FlatEarth
from sitl_fixtures.mission import MissionItem
from sitl_fixtures.mission_flight import acceptance_radius_m, course_rad, item_target_ned, reached
from sitl_fixtures.params import Params

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
TEMP_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
FAILED = mavlink.MAV_RESULT_FAILED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
FORCE_MAGIC = 21196
LANDED_DISARM_S = 2.0  # PX4 COM_DISARM_LAND default; ArduCopter disarms at touchdown too
MIN_STREAM_SETPOINTS = 5  # PX4 wants a live stream before OFFBOARD is offered
HOLD_MODES = frozenset(
    {"HOLD", "LOITER", "POSCTL", "ALTCTL", "MANUAL", "STABILIZED", "ACRO",
     "STABILIZE", "ALT_HOLD", "POSHOLD", "BRAKE"}
)
ALT_TOLERANCE_M = 0.3


@dataclass
class Event:
    """Something the link should report: a STATUSTEXT or a mission event."""

    kind: str  # "text", "reached", "current"
    severity: int = mavlink.MAV_SEVERITY_INFO
    text: str = ""
    seq: int = 0


@dataclass
class FlightPlan:
    """The current guidance target and RTL / mission bookkeeping."""

    setpoint: Setpoint = field(default_factory=Setpoint)
    phase: str = ""  # RTL: climb / return / land; guided takeoff: takeoff
    takeoff_alt_m: float = 0.0
    cruise_m_s: float | None = None


class Vehicle:
    """State machine and physics of one fake multirotor."""

    def __init__(
        self, *, flavor: str, origin: FlatEarth, limits: Limits, params: Params, faults: Faults
    ) -> None:
        self.flavor = flavor
        self.origin = origin
        self.limits = limits
        self.params = params
        self.faults = faults
        self.time_s = 0.0
        self.body = Body()
        self.armed = False
        self.landed = True
        self.mode = modes.BOOT_MODE[flavor]
        self.mode_since_s = 0.0
        self.plan = FlightPlan()
        self.mission: tuple[MissionItem, ...] = ()
        self.mission_current = 0
        self.last_setpoint_time_s: float | None = None
        self._setpoint_times: deque[float] = deque(maxlen=MIN_STREAM_SETPOINTS)
        self._landed_since_s = 0.0
        self._has_flown = False
        self.outbox: list[Event] = []
        self._enter_hold()

    # ----------------------------------------------------------------- helpers
    def say(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        """Queue a STATUSTEXT (truncated to the 50 characters MAVLink carries)."""
        self.outbox.append(Event("text", severity=severity, text=text[:50]))

    @property
    def is_px4(self) -> bool:
        return self.flavor == modes.PX4

    def _refused(self) -> int:
        return TEMP_REJECTED if self.is_px4 else FAILED

    def _stopping_point(self) -> NDArray[np.float64]:
        v = self.body.velocity_ned_m_s
        speed = float(np.linalg.norm(v))
        return self.body.position_ned_m + v * (speed / (2.0 * self.limits.max_accel_m_s2))

    def _enter_hold(self) -> None:
        target = self._stopping_point()
        if self.landed:
            target[2] = 0.0
        yaw = self.body.yaw_rad
        self.plan = FlightPlan(Setpoint(position_ned_m=target, yaw_rad=yaw))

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
            self.plan = FlightPlan(phase="mission")

    def _enter_land(self) -> None:
        p = self.body.position_ned_m
        self.plan = FlightPlan(
            Setpoint(position_ned_m=np.array([p[0], p[1], math.nan]),
                     velocity_ned_m_s=np.array([0.0, 0.0, self._land_speed_m_s()]),
                     yaw_rad=self.body.yaw_rad),
            phase="land",
        )

    def _land_speed_m_s(self) -> float:
        if self.is_px4:
            return self.params.get("MPC_LAND_SPEED")
        return self.params.get("LAND_SPEED") / 100.0

    def _rtl_alt_m(self) -> float:
        if self.is_px4:
            return self.params.get("RTL_RETURN_ALT")
        return self.params.get("RTL_ALT") / 100.0

    def _default_takeoff_alt_m(self) -> float:
        return self.params.get("MIS_TAKEOFF_ALT") if self.is_px4 else 2.5

    def _cruise_m_s(self) -> float:
        if self.plan.cruise_m_s is not None:
            return self.plan.cruise_m_s
        if self.is_px4:
            return self.params.get("MPC_XY_CRUISE")
        return self.params.get("WPNAV_SPEED") / 100.0

    # ---------------------------------------------------------------- commands
    def request_arm(self, *, arm: bool, force: bool) -> int:
        """MAV_CMD_COMPONENT_ARM_DISARM: the MAV_RESULT, with a STATUSTEXT on refusal."""
        if not arm:
            return self._request_disarm(force=force)
        if self.armed:
            return ACCEPTED
        reject = self.faults.reject_arm
        if reject:
            reason = reject if isinstance(reject, str) else "preflight checks failed"
            prefix = "Arming denied: " if self.is_px4 else "PreArm: "
            self.say(prefix + reason, mavlink.MAV_SEVERITY_CRITICAL)
            return self._refused()
        no_arm = modes.PX4_NO_ARM_MODES if self.is_px4 else modes.ARDUPILOT_NO_ARM_MODES
        if self.mode in no_arm and not force:
            text = f"Arming denied: not possible in {self.mode}" if self.is_px4 \
                else "Arm: Mode not armable"
            self.say(text, mavlink.MAV_SEVERITY_CRITICAL)
            return self._refused()
        if not self.landed:
            self.say("Arming denied: vehicle is not landed", mavlink.MAV_SEVERITY_CRITICAL)
            return self._refused()
        self.armed = True
        self._has_flown = False
        self._landed_since_s = self.time_s
        if self.mode != "TAKEOFF":  # keep a takeoff altitude commanded before arming
            self._plan_for_mode()
        self.say("Armed by external command" if self.is_px4 else "Arming motors")
        return ACCEPTED

    def _request_disarm(self, *, force: bool) -> int:
        if not self.armed:
            return ACCEPTED
        if not self.landed and not force:
            self.say("Disarming denied: not landed", mavlink.MAV_SEVERITY_CRITICAL)
            return self._refused()
        self._disarm("Disarmed by external command" if self.is_px4 else "Disarming motors")
        return ACCEPTED

    def _disarm(self, text: str) -> None:
        self.armed = False
        self.say(text)

    def offboard_stream_ok(self) -> bool:
        """PX4: enough recent setpoints (within COM_OF_LOSS_T of sim time) to enter OFFBOARD."""
        timeout = self.params.get("COM_OF_LOSS_T") if self.is_px4 else math.inf
        times = self._setpoint_times
        return len(times) >= MIN_STREAM_SETPOINTS and self.time_s - times[-1] <= timeout

    def request_mode(self, name: str | None) -> int:
        """A DO_SET_MODE / SET_MODE request for mode `name` (None: no such mode)."""
        if name is None:
            return UNSUPPORTED if self.is_px4 else FAILED
        if name == self.mode:
            return ACCEPTED
        refusal = self._mode_refusal(name)
        if refusal is not None:
            if self.is_px4:
                self.say(f"Switching to {name} is currently not available",
                         mavlink.MAV_SEVERITY_CRITICAL)
            else:
                self.say(refusal, mavlink.MAV_SEVERITY_WARNING)
            return self._refused()
        if name == "AUTO":
            self.mission_current = self._first_mission_seq()
            self.outbox.append(Event("current", seq=self.mission_current))
        self._set_mode(name)
        return ACCEPTED

    def _mode_refusal(self, name: str) -> str | None:
        if name in self.faults.reject_mode:
            return "Flight mode change failed"
        if name == "OFFBOARD" and not self.offboard_stream_ok():
            return "Offboard setpoints not streaming"
        if name == "AUTO":
            if self._first_mission_seq() >= len(self.mission):
                return "Mode change to AUTO failed: no mission"
            first = self.mission[self._first_mission_seq()]
            if (not self.is_px4 and self.armed and self.landed
                    and first.command != mavlink.MAV_CMD_NAV_TAKEOFF):
                return "Auto: Missing Takeoff Cmd"
        return None

    def _first_mission_seq(self) -> int:
        # ArduPilot keeps home in mission slot 0; flying starts at 1.
        if self.is_px4:
            return min(self.mission_current, max(len(self.mission) - 1, 0))
        return max(self.mission_current, 1)

    def takeoff(self, *, alt_param_m: float) -> int:
        """MAV_CMD_NAV_TAKEOFF: PX4 param7 is AMSL (NaN: MIS_TAKEOFF_ALT); ArduPilot's is relative."""
        if self.is_px4:
            if "TAKEOFF" in self.faults.reject_mode:
                self.say("Switching to TAKEOFF is currently not available",
                         mavlink.MAV_SEVERITY_CRITICAL)
                return TEMP_REJECTED
            self._set_mode("TAKEOFF")
            if math.isfinite(alt_param_m):
                self.plan.takeoff_alt_m = max(alt_param_m - self.origin.alt0_m, 0.5)
            return ACCEPTED
        if self.mode != "GUIDED" or not self.armed or not self.landed:
            self.say("Takeoff: must be armed, landed and in GUIDED", mavlink.MAV_SEVERITY_WARNING)
            return FAILED
        alt = alt_param_m if math.isfinite(alt_param_m) and alt_param_m > 0 else 2.5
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

    def reposition(self, *, target_ned_m: NDArray[np.float64], change_mode: bool) -> int:
        """MAV_CMD_DO_REPOSITION: PX4 holds at the target; ArduPilot flies there in GUIDED."""
        if not self.armed or self.landed:
            return self._refused()
        if self.is_px4:
            result = self.request_mode("HOLD")
        elif self.mode != "GUIDED":
            result = self.request_mode("GUIDED") if change_mode else FAILED
        else:
            result = ACCEPTED
        if result == ACCEPTED:
            self.plan = FlightPlan(Setpoint(position_ned_m=target_ned_m, yaw_rad=self.body.yaw_rad))
        return result

    def leave_setpoint_mode(self) -> None:
        """Scripted fault: the vehicle drops to HOLD / LOITER by itself and says so."""
        target = modes.HOLD_MODE[self.flavor]
        self._set_mode(target, reason="Failsafe: left offboard, switching to ",
                       severity=mavlink.MAV_SEVERITY_WARNING)

    def gcs_loss_timeout_s(self) -> float | None:
        """Wall seconds without a GCS HEARTBEAT before the data-link failsafe; None: disabled."""
        if self.is_px4:
            return self.params.get("COM_DL_LOSS_T") if self.params.get("NAV_DLL_ACT") else None
        return self.params.get("FS_GCS_TIMEOUT") if self.params.get("FS_GCS_ENABLE") else None

    def gcs_lost(self) -> None:
        """Data-link failsafe (PX4 NAV_DLL_ACT, ArduCopter FS_GCS_ENABLE), in flight only."""
        if not self.armed or self.landed:
            return
        if self.is_px4:
            action = {1: "HOLD", 2: "RTL", 3: "LAND"}.get(int(self.params.get("NAV_DLL_ACT")))
        else:
            choice = int(self.params.get("FS_GCS_ENABLE"))
            action = "LAND" if choice in (4, 5) else "RTL"
            if choice == 2 and self.mode == "AUTO":
                action = None  # "continue the mission in AUTO"
        self.say("Failsafe: GCS connection lost", mavlink.MAV_SEVERITY_CRITICAL)
        if action is not None:
            self._set_mode(action, reason="Failsafe: data link lost, ",
                           severity=mavlink.MAV_SEVERITY_WARNING)

    # --------------------------------------------------------------- setpoints
    def on_setpoint(self, sp: Setpoint) -> bool:
        """A SET_POSITION_TARGET_* arrived; True when the vehicle will follow it."""
        self.last_setpoint_time_s = self.time_s
        self._setpoint_times.append(self.time_s)
        if self.is_px4:
            if self.mode != "OFFBOARD":
                return False  # PX4 keeps the stream alive for a later OFFBOARD switch
        elif self.mode != "GUIDED" or not self.armed:
            return False
        elif self.landed and self.plan.phase != "takeoff":
            return False  # ArduCopter stays on the ground in GUIDED until NAV_TAKEOFF
        self.plan = FlightPlan(sp)
        return True

    # ------------------------------------------------------------------ physics
    def advance(self, dt_s: float) -> None:
        """Run the mode logic and integrate the body over dt_s simulated seconds."""
        self.time_s += dt_s
        self._mode_logic()
        sp = self.plan.setpoint
        limits = self.limits
        if self.mode in ("AUTO", "RTL"):
            limits = Limits(min(self.limits.max_speed_m_s, self._cruise_m_s()),
                            self.limits.max_climb_m_s, self.limits.max_descent_m_s,
                            self.limits.max_accel_m_s2, self.limits.max_yaw_rate_rad_s)
        self.body = step(self.body, sp, limits, dt_s=dt_s, airborne=self.armed)
        self._update_landed()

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
            self.say("Landing detected" if self.is_px4 else "Land complete")
        if self.armed and self.landed:
            self._auto_disarm()

    def _climbing(self) -> bool:
        p = self.plan.setpoint.position_ned_m
        v = self.plan.setpoint.velocity_ned_m_s
        up_pos = p is not None and math.isfinite(p[2]) and p[2] < -0.05
        up_vel = v is not None and math.isfinite(v[2]) and v[2] < -0.05
        return self.armed and (up_pos or up_vel)

    def _auto_disarm(self) -> None:
        on_ground_s = self.time_s - self._landed_since_s
        if self._has_flown and on_ground_s >= LANDED_DISARM_S:
            self._disarm("Disarmed by landing")
            return
        delay = self.params.get("COM_DISARM_PRFLT") if self.is_px4 \
            else self.params.get("DISARM_DELAY")
        if delay > 0 and on_ground_s >= delay:
            self._disarm("Disarmed by auto preflight disarming" if self.is_px4
                         else "Auto disarmed")

    def _mode_logic(self) -> None:
        if self.is_px4 and self.mode == "OFFBOARD" and self.armed:
            last = self.last_setpoint_time_s
            if last is None or self.time_s - last > self.params.get("COM_OF_LOSS_T"):
                self._set_mode("HOLD", reason="Failsafe: offboard lost, switching to ",
                               severity=mavlink.MAV_SEVERITY_WARNING)
                return
        if not self.is_px4 and self.mode == "GUIDED" and self._velocity_guidance_stale():
            self._enter_hold()  # ArduCopter stops when velocity targets stop (GUID_TIMEOUT)
        if self.mode == "TAKEOFF" and self.armed:
            self._px4_takeoff()
        elif self.mode == "RTL" and self.armed:
            self._rtl()
        elif self.mode == "AUTO" and self.armed:
            self._fly_mission()
        elif self.plan.phase == "takeoff" and self.mode == "GUIDED":
            if -self.body.position_ned_m[2] >= self.plan.takeoff_alt_m - ALT_TOLERANCE_M:
                self.plan.phase = ""

    def _velocity_guidance_stale(self) -> bool:
        sp = self.plan.setpoint
        if sp.position_ned_m is not None or sp.velocity_ned_m_s is None:
            return False
        last = self.last_setpoint_time_s
        return last is not None and self.time_s - last > self.params.get("GUID_TIMEOUT")

    def _px4_takeoff(self) -> None:
        p = self.plan.setpoint.position_ned_m
        alt = self.plan.takeoff_alt_m
        if p is not None and p[2] != -alt:
            self.plan.setpoint = Setpoint(position_ned_m=np.array([p[0], p[1], -alt]),
                                          yaw_rad=self.body.yaw_rad)
            self.landed = False
        if -self.body.position_ned_m[2] >= alt - ALT_TOLERANCE_M:
            self._set_mode("HOLD", reason="Takeoff complete, ")

    def _rtl(self) -> None:
        p = self.body.position_ned_m
        alt = max(self._rtl_alt_m(), -float(p[2]))
        if self.plan.phase == "climb":
            self.plan.setpoint = Setpoint(position_ned_m=np.array([p[0], p[1], -alt]))
            self.plan.takeoff_alt_m = alt
            if -p[2] >= alt - ALT_TOLERANCE_M or self.landed:
                self.plan.phase = "return"
        if self.plan.phase == "return":
            target = np.array([0.0, 0.0, -self.plan.takeoff_alt_m])
            self.plan.setpoint = Setpoint(position_ned_m=target)
            if float(np.linalg.norm(p[:2])) < 1.0 and float(np.linalg.norm(self.body.velocity_ned_m_s)) < 1.0:
                self._enter_land()

    def _fly_mission(self) -> None:
        seq = self.mission_current
        if seq >= len(self.mission):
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
                self._enter_land()
                self.plan.setpoint.position_ned_m[:2] = target[:2]
            if self.landed:
                self._advance_mission(seq)
            return
        cruise = self.plan.cruise_m_s
        self.plan.setpoint = Setpoint(position_ned_m=target, yaw_rad=course_rad(p, target))
        self.plan.cruise_m_s = cruise
        self.plan.phase = "mission-item"
        if cmd == mavlink.MAV_CMD_NAV_LOITER_UNLIM:
            return
        default_m = self.params.get("NAV_ACC_RAD") if self.is_px4 \
            else self.params.get("WPNAV_RADIUS") / 100.0
        if reached(p, target, radius_m=acceptance_radius_m(item, default_m=default_m)):
            self._advance_mission(seq)

    def _advance_mission(self, seq: int) -> None:
        self.outbox.append(Event("reached", seq=seq))
        self.mission_current = seq + 1
        if self.mission_current >= len(self.mission):
            self.mission_current = len(self.mission) - 1
            if self.mode == "AUTO":
                if self.is_px4:
                    self._set_mode("HOLD", reason="Mission finished, switching to ")
                else:
                    self.say("Mission complete")
                    self._enter_hold()
            return
        self.outbox.append(Event("current", seq=self.mission_current))

    def set_mission(self, items: tuple[MissionItem, ...]) -> None:
        """A new mission was stored: restart it from its first item."""
        self.mission = items
        self.mission_current = 0 if self.is_px4 else min(1, len(items))
        if self.mode == "AUTO":
            self._plan_for_mode()

