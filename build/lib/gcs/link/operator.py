"""Operator commands outside a flight: arm, disarm, take-off, land, return to launch, hold.

Each command is built on :mod:`gcs.link.commands` and the flavour tables of
:mod:`gcs.link.flavors`, waits until its effect is seen in the telemetry (the
mode in the heartbeat, the armed flag, the altitude within
``altitude_tolerance_m``) or raises a typed error, and returns the
:class:`VehicleStatus` the vehicle is left in, so the next command starts
from a stated state.

Take-off, per flavour:

- PX4: arm (in AUTO.LOITER when the vehicle sits in a mode PX4 will not arm
  in without a setpoint stream, e.g. OFFBOARD after a flight), then
  MAV_CMD_NAV_TAKEOFF with param7 the AMSL altitude (home + ``altitude_m``) and
  NaN latitude/longitude/yaw (here, as it is); PX4 climbs in AUTO.TAKEOFF and
  holds in AUTO.LOITER at the top. This is MAVSDK's ``arm(); takeoff()`` order.
- ArduCopter: GUIDED, arm, MAV_CMD_NAV_TAKEOFF with param7 the altitude above
  home; it holds in GUIDED at the top. Armed on the ground in GUIDED it disarms
  itself after DISARM_DELAY, so the take-off follows the arming at once.

Land: PX4 AUTO.LAND / ArduCopter LAND, then wait until landed and disarmed
(both disarm themselves after touch-down). Return to launch: AUTO.RTL / RTL,
confirmed by the mode (``wait_landed`` also waits for the landing at home).
Hold: the flavour's hold mode (AUTO.LOITER / BRAKE), confirmed by the mode.

Timeouts are in vehicle seconds and divided by ``time_scale`` (a simulator
running faster than real time), as the flight's phases are.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

from gcs.link import commands
from gcs.link.connection import VehicleLink
from gcs.link.errors import CommandDenied, OperatorCommandFailed, PreflightError
from gcs.link.flavors import Flavor
from gcs.link.readiness import request_streams, streams_for, wait_ready
from gcs.link.telemetry import VehicleState

Action = Literal["arm", "disarm", "takeoff", "land", "rtl", "hold"]
ACTIONS: tuple[str, ...] = ("arm", "disarm", "takeoff", "land", "rtl", "hold")
MAV_RESULT_TEMPORARILY_REJECTED = 1
AIRBORNE_ALTITUDE_M = 1.0  # above this the vehicle counts as flying (no take-off, no arming)
LANDED_ALTITUDE_M = 0.5


@dataclass(frozen=True)
class VehicleStatus:
    """The state a command leaves the vehicle in: flavour mode name, armed flag, altitude (m above home)."""

    flavor: str
    mode: str
    armed: bool
    altitude_m: float | None

    @classmethod
    def of(cls, state: VehicleState) -> VehicleStatus:
        return cls(flavor=state.flavor or "unknown", mode=state.mode, armed=state.armed,
                   altitude_m=None if state.altitude_m is None else round(state.altitude_m, 2))

    def describe(self) -> str:
        alt = "unknown" if self.altitude_m is None else f"{self.altitude_m:.1f} m"
        return f"{self.flavor}: mode {self.mode}, {'armed' if self.armed else 'disarmed'}, altitude {alt}"

    def to_dict(self) -> dict[str, Any]:
        return {"flavor": self.flavor, "mode": self.mode, "armed": self.armed, "altitude_m": self.altitude_m}


def height_above_home_m(state: VehicleState) -> float | None:
    """Height above home, where take-off altitudes count from: the local origin (``altitude_m``)
    is where the estimator started, and home is where the vehicle last armed; after a landing
    elsewhere they differ (measured on PX4 SIH: 2.2 m)."""
    if state.position_ned_m is None:
        return None
    if state.home_position_ned_m is not None:
        return float(state.home_position_ned_m[2] - state.position_ned_m[2])
    return state.altitude_m


class Operator:
    """Operator commands on ``link``'s vehicle (the link is started here if it is not)."""

    def __init__(
        self,
        link: VehicleLink,
        *,
        time_scale: float = 1.0,
        connect_timeout_s: float = 10.0,
        command_retries: int = 5,
        altitude_tolerance_m: float = 0.5,
        climb_timeout_s: float = 120.0,
        land_timeout_s: float = 180.0,
        arm_timeout_s: float = 120.0,
    ) -> None:
        if not (math.isfinite(time_scale) and time_scale > 0):
            raise ValueError(f"time_scale must be > 0, got {time_scale}")
        if altitude_tolerance_m <= 0:
            raise ValueError(f"altitude_tolerance_m must be > 0, got {altitude_tolerance_m}")
        self.link = link
        self.time_scale = time_scale
        self.connect_timeout_s = connect_timeout_s
        self.command_retries = command_retries
        self.altitude_tolerance_m = altitude_tolerance_m
        self.climb_timeout_s = climb_timeout_s
        self.land_timeout_s = land_timeout_s
        self.arm_timeout_s = arm_timeout_s
        self._streams_asked = False

    # helpers ------------------------------------------------------------------------
    def _flavor(self) -> Flavor:
        self.link.start()
        self.link.wait_heartbeat(timeout_s=self.connect_timeout_s)
        flavor = self.link.flavor
        if not self._streams_asked:
            # ArduCopter sends no position, attitude or status unless asked
            self._streams_asked = True
            request_streams(self.link, streams_for(flavor, rate_hz=5.0, need_global=False), flavor=flavor)
        return flavor

    def status(self) -> VehicleStatus:
        """The vehicle's current mode, armed flag and altitude (after its first heartbeat)."""
        self._flavor()
        self.link.telemetry.wait_for(lambda s: s.position_ned_m is not None, timeout_s=self.connect_timeout_s)
        return self._fresh_status()

    def _fresh_status(self) -> VehicleStatus:
        """The state from a heartbeat received after this call (asked for now): the mode and
        armed flag as they are, not as they were up to a heartbeat period ago."""
        count = self.link.state.heartbeat_count
        commands.request_heartbeat(self.link)
        self.link.telemetry.wait_for(lambda s: s.heartbeat_count > count, timeout_s=2.0)
        return VehicleStatus.of(self.link.state)

    def _wait(self, action: str, predicate: Callable[[VehicleState], bool], *, timeout_s: float, what: str) -> None:
        wall = timeout_s / self.time_scale
        if self.link.telemetry.wait_for(predicate, timeout_s=wall) is None:
            raise OperatorCommandFailed(
                action, f"{what} not seen within {timeout_s:.0f} s; vehicle is {VehicleStatus.of(self.link.state).describe()}"
            )

    def _wait_mode(self, action: str, mode: str, *, timeout_s: float) -> None:
        """Wait (``timeout_s`` vehicle seconds) until a heartbeat received from now on shows ``mode``."""
        deadline = time.monotonic() + timeout_s / self.time_scale
        while True:
            status = self._fresh_status()
            if status.mode == mode:
                return
            if time.monotonic() >= deadline:
                raise OperatorCommandFailed(action, f"mode {mode} not seen within {timeout_s:.0f} s; "
                                                    f"vehicle is {status.describe()}")
            time.sleep(0.05)

    def _set_mode(self, mode: str, flavor: Flavor) -> None:
        commands.set_mode(self.link, mode, flavor=flavor, retries=self.command_retries, confirm_timeout_s=4.0)

    def _airborne(self) -> bool:
        alt = self.link.state.altitude_m
        return self.link.state.armed and alt is not None and alt > AIRBORNE_ALTITUDE_M

    # commands -----------------------------------------------------------------------
    def run(self, action: str, *, altitude_m: float | None = None, wait_landed: bool = False) -> VehicleStatus:
        """Dispatch ``action`` (one of :data:`ACTIONS`); ``altitude_m`` is for take-off only."""
        if action not in ACTIONS:
            raise ValueError(f"action must be one of {list(ACTIONS)}, got {action!r}")
        if action == "takeoff":
            if altitude_m is None:
                raise ValueError("takeoff needs altitude_m")
            return self.takeoff(altitude_m=altitude_m)
        if altitude_m is not None:
            raise ValueError(f"altitude_m is only for takeoff, not for {action}")
        if action == "rtl":
            return self.rtl(wait_landed=wait_landed)
        return getattr(self, action)()

    def arm(self) -> VehicleStatus:
        """Arm on the ground, in a mode the flavour arms in; confirmed by the heartbeat's armed flag.

        It first waits for the vehicle's pre-arm checks (see :func:`gcs.link.readiness.wait_ready`),
        then retries a TEMPORARILY_REJECTED arm, both within ``arm_timeout_s``. Both autopilots disarm by themselves a few seconds later without a
        take-off (PX4 COM_DISARM_PRFLT, ArduCopter DISARM_DELAY).
        """
        return self._arm(confirm=True)

    def _arm(self, *, confirm: bool) -> VehicleStatus:
        flavor = self._flavor()
        state = self.link.state
        if state.armed:
            return self._fresh_status()
        if state.mode in flavor.no_arm_modes:
            self._set_mode(flavor.arm_mode, flavor)
        deadline = time.monotonic() + self.arm_timeout_s / self.time_scale
        # a vehicle just booted is still settling (PX4 20-40 s, ArduCopter's EKF about 40 s)
        wait_ready(self.link, flavor, timeout_s=self.arm_timeout_s / self.time_scale)
        while True:
            try:
                commands.arm(self.link, retries=self.command_retries)
                break
            except CommandDenied as exc:
                if exc.result != MAV_RESULT_TEMPORARILY_REJECTED or time.monotonic() >= deadline:
                    raise
                time.sleep(1.0)
        if confirm:
            commands.request_heartbeat(self.link)  # the armed flag now, not up to 1 s later
            self._wait("arm", lambda s: s.armed, timeout_s=3.0 * self.time_scale, what="armed heartbeat")
        return self._fresh_status()

    def disarm(self) -> VehicleStatus:
        """Disarm (the vehicle refuses in the air); confirmed by the heartbeat."""
        self._flavor()
        if not self.link.state.armed:
            return self._fresh_status()
        commands.disarm(self.link, retries=self.command_retries)
        commands.request_heartbeat(self.link)
        self._wait("disarm", lambda s: not s.armed, timeout_s=3.0 * self.time_scale, what="disarmed heartbeat")
        return self._fresh_status()

    def takeoff(self, *, altitude_m: float) -> VehicleStatus:
        """Arm and climb to ``altitude_m`` above home; returns once within ``altitude_tolerance_m``."""
        if not (math.isfinite(altitude_m) and 1.0 <= altitude_m <= 500.0):
            raise ValueError(f"altitude_m must be between 1 and 500 m, got {altitude_m}")
        flavor = self._flavor()
        self.status()
        if not self.link.state.armed:
            # a vehicle just booted refuses GUIDED (ArduCopter) or arming (PX4) until it settles
            wait_ready(self.link, flavor, timeout_s=self.arm_timeout_s / self.time_scale)
        if self._airborne():
            raise PreflightError(
                f"takeoff refused: the vehicle is already flying ({VehicleStatus.of(self.link.state).describe()}); "
                "hold, land or fly a plan with the airborne option instead")
        # no wait for the armed heartbeat: the take-off must follow the arming before the
        # vehicle's preflight auto-disarm, and the climb proves the arming anyway
        if not flavor.takeoff_mode and self.link.state.mode != flavor.setpoint_mode:
            self._set_mode(flavor.setpoint_mode, flavor)  # it climbs in its setpoint mode
        self._arm(confirm=False)
        home_amsl = self._home_amsl_m() if flavor.takeoff_alt_amsl else None
        self._takeoff_command(flavor, altitude_m=altitude_m, home_amsl_m=home_amsl)
        tol = self.altitude_tolerance_m
        def reached(s: VehicleState) -> bool:
            # Our height above home, or the autopilot's own (GLOBAL_POSITION_INT.relative_alt, against
            # the home it set when it armed): after a re-arm on PX4 SIH our HOME_POSITION copy can lag
            # the new home (seen once: loitering at its 10 m while ours read 6.6 m).
            h = height_above_home_m(s)
            return any(v is not None and abs(v - altitude_m) <= tol for v in (h, s.alt_rel_m))

        self._wait("takeoff", reached, timeout_s=self.climb_timeout_s,
                   what=f"altitude {altitude_m:.1f} +/- {tol:.1f} m")
        if flavor.takeoff_mode:  # its take-off mode ends in the hold mode
            self._wait_mode("takeoff", flavor.hold_mode, timeout_s=10.0)
        return self._fresh_status()

    def _takeoff_command(self, flavor: Flavor, *, altitude_m: float, home_amsl_m: float | None) -> None:
        try:
            commands.takeoff(self.link, altitude_m=altitude_m, flavor=flavor, home_amsl_m=home_amsl_m,
                             retries=self.command_retries)
        except CommandDenied as exc:
            # a refused *retry*: the first was likely executed and its ack lost; believe it if climbing
            if exc.attempt == 0 or self.link.telemetry.wait_for(
                lambda s: s.altitude_m is not None and s.altitude_m > 0.3, timeout_s=5.0 / self.time_scale
            ) is None:
                raise

    def _home_amsl_m(self) -> float:
        """Home altitude AMSL for a vehicle on the ground that has just been armed: where it stands
        (GLOBAL_POSITION_INT's alt: PX4 sets its home there when it arms), else HOME_POSITION, else
        alt - relative_alt. A HOME_POSITION copy can still be the last arming's: on PX4 SIH, after a
        flight and a landing, a take-off to an AMSL target from it loitered at 8.7 m for a 10 m one."""
        state = self.link.telemetry.wait_for(
            lambda s: s.home_alt_amsl_m is not None or s.alt_amsl_m is not None,
            timeout_s=self.connect_timeout_s,
        )
        if state is None:
            raise PreflightError("takeoff: home altitude unknown (no HOME_POSITION or GLOBAL_POSITION_INT); "
                                 "PX4's MAV_CMD_NAV_TAKEOFF needs an AMSL altitude")
        if state.alt_amsl_m is not None:
            return float(state.alt_amsl_m)
        if state.home_alt_amsl_m is not None:
            return float(state.home_alt_amsl_m)
        amsl, rel = state.alt_amsl_m, state.alt_rel_m
        if amsl is None or rel is None:  # the wait above returns only states that have one or the other
            raise PreflightError("takeoff: home altitude unknown (GLOBAL_POSITION_INT without altitudes)")
        return float(amsl - rel)

    def land(self) -> VehicleStatus:
        """Land where the vehicle is; returns once landed and disarmed."""
        flavor = self._flavor()
        self.status()
        if not self.link.state.armed:
            return self._fresh_status()
        self._set_mode(flavor.land_mode, flavor)
        self._wait("land", lambda s: not s.armed and (s.altitude_m is None or s.altitude_m < LANDED_ALTITUDE_M),
                   timeout_s=self.land_timeout_s, what="landed and disarmed")
        return self._fresh_status()

    def rtl(self, *, wait_landed: bool = False) -> VehicleStatus:
        """Return to launch; confirmed by the mode, with ``wait_landed`` also by the landing."""
        flavor = self._flavor()
        self.status()
        self._set_mode(flavor.rtl_mode, flavor)
        if wait_landed:
            self._wait("rtl", lambda s: not s.armed, timeout_s=self.land_timeout_s, what="landed at home and disarmed")
        return self._fresh_status()

    def hold(self) -> VehicleStatus:
        """Hold position and altitude (AUTO.LOITER / BRAKE); confirmed by the mode."""
        flavor = self._flavor()
        self.status()
        self._set_mode(flavor.hold_mode, flavor)
        return self._fresh_status()
