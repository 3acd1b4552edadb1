"""COMMAND_LONG / COMMAND_INT handling: every command gets one COMMAND_ACK.

`execute` maps a command onto the vehicle and returns the MAV_RESULT plus any
messages to send after the ACK (e.g. the HOME_POSITION a REQUEST_MESSAGE asked
for). Supported: COMPONENT_ARM_DISARM (400; force 21196), DO_SET_MODE (176),
NAV_TAKEOFF (22), NAV_LAND (21), NAV_RETURN_TO_LAUNCH (20),
SET_MESSAGE_INTERVAL (511), GET_MESSAGE_INTERVAL (510), REQUEST_MESSAGE (512),
REQUEST_AUTOPILOT_CAPABILITIES (520), MISSION_START (300), DO_REPOSITION (192).
Anything else: MAV_RESULT_UNSUPPORTED.

NaN in a parameter (MAVSDK sends NaN in every parameter it does not set, to
PX4; it sends 0 to ArduPilot):

- a parameter the command does not read is ignored, as both autopilots do;
- an optional one takes its default, as PX4 does (arm param2 NaN: not forced;
  MISSION_START param1 NaN: from the current item; DO_SET_MODE param3 NaN:
  no sub mode);
- a required one (arm param1, the mode of DO_SET_MODE, the message id of
  SET_MESSAGE_INTERVAL / REQUEST_MESSAGE) is answered MAV_RESULT_DENIED;
- where ArduCopter SITL aborts on a NaN (measured: floating-point exception in
  arm param2, NAV_TAKEOFF, SET_MESSAGE_INTERVAL params 3-7, MISSION_START;
  `Profile.nan_aborts`) the ArduPilot fake answers DENIED with a STATUSTEXT
  saying so, rather than dying. Never an exception in the vehicle loop.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeAlias

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_fixtures import modes
from sitl_fixtures.setpoints import GLOBAL_RELATIVE_FRAMES
from sitl_fixtures.streams import StreamSchedule
from sitl_fixtures.vehicle import ACCEPTED, DENIED, FORCE_MAGIC, UNSUPPORTED, Vehicle

Msg: TypeAlias = mavlink.MAVLink_message
_INT_LIMIT = 2**31


class InvalidParam(ValueError):
    """A command parameter that cannot be used (internal: turned into MAV_RESULT_DENIED)."""


def param_int(value: float, *, default: int | None = None) -> int:
    """`value` as an integer; NaN gives `default` (None: InvalidParam), so do inf and overflow."""
    if not math.isfinite(value) or abs(value) >= _INT_LIMIT:
        if default is not None and math.isnan(value):
            return default
        raise InvalidParam(f"expected a finite integer parameter, got {value!r}")
    return int(round(value))


@dataclass(frozen=True)
class Command:
    """A decoded command: id, param1..param7, and the COMMAND_INT frame (None for COMMAND_LONG).

    For COMMAND_INT, param5/param6 hold x/y as sent (degE7 for global frames).
    """

    command: int
    params: tuple[float, float, float, float, float, float, float]
    frame: int | None = None

    @classmethod
    def from_message(cls, msg: Msg) -> Command:
        """From a COMMAND_LONG or COMMAND_INT message."""
        frame: int | None = None
        if msg.get_type() == "COMMAND_INT":
            last, frame = (msg.x, msg.y, msg.z), int(msg.frame)
        else:
            last = (msg.param5, msg.param6, msg.param7)
        p1, p2, p3, p4 = (float(p) for p in (msg.param1, msg.param2, msg.param3, msg.param4))
        p5, p6, p7 = (float(p) for p in last)
        return cls(int(msg.command), (p1, p2, p3, p4, p5, p6, p7), frame)

    def lat_lon_deg(self) -> tuple[float, float]:
        """param5/param6 as degrees (COMMAND_INT carries degE7)."""
        scale = 1e-7 if self.frame is not None else 1.0
        return self.params[4] * scale, self.params[5] * scale


def execute(
    vehicle: Vehicle, cmd: Command, *, schedule: StreamSchedule,
    builders: dict[int, Callable[[], Msg]],
) -> tuple[int, list[Msg]]:
    """Run `cmd`; returns (MAV_RESULT, messages to send after the ACK)."""
    aborts = vehicle.profile.nan_aborts.get(cmd.command, frozenset())
    bad = [i for i in sorted(aborts) if math.isnan(cmd.params[i - 1])]
    if bad:
        vehicle.say(f"NaN in param{bad[0]}: ArduCopter SITL aborts on this",
                    mavlink.MAV_SEVERITY_WARNING)
        return DENIED, []
    try:
        return _execute(vehicle, cmd, schedule=schedule, builders=builders)
    except InvalidParam as exc:
        vehicle.say(f"Command {cmd.command} denied: {exc}"[:50], mavlink.MAV_SEVERITY_WARNING)
        return DENIED, []


def _execute(
    vehicle: Vehicle, cmd: Command, *, schedule: StreamSchedule,
    builders: dict[int, Callable[[], Msg]],
) -> tuple[int, list[Msg]]:
    p = cmd.params
    c = cmd.command
    if c == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
        arm = param_int(p[0])
        force = param_int(p[1], default=0) == FORCE_MAGIC
        return vehicle.request_arm(arm=arm >= 1, force=force), []
    if c == mavlink.MAV_CMD_DO_SET_MODE:
        if not param_int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return UNSUPPORTED, []
        name = modes.decode_do_set_mode(vehicle.flavor, param_int(p[1]), param_int(p[2], default=0))
        return vehicle.request_mode(name), []
    if c == mavlink.MAV_CMD_NAV_TAKEOFF:
        alt = p[6]
        if vehicle.profile.takeoff_alt_amsl and cmd.frame in GLOBAL_RELATIVE_FRAMES:
            alt = alt + vehicle.origin.alt0_m  # PX4 takes AMSL
        return vehicle.takeoff(alt_param_m=alt), []
    if c == mavlink.MAV_CMD_NAV_LAND:
        return vehicle.command_mode("LAND"), []
    if c == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        return vehicle.command_mode("RTL"), []
    if c == mavlink.MAV_CMD_MISSION_START:
        return vehicle.start_mission(first_seq=param_int(p[0], default=0)), []
    if c == mavlink.MAV_CMD_DO_REPOSITION:
        return _reposition(vehicle, cmd), []
    if c == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
        msg_id = param_int(p[0])
        if msg_id not in builders:
            return UNSUPPORTED, []
        if not math.isfinite(p[1]):
            raise InvalidParam(f"expected an interval in microseconds, got {p[1]!r}")
        return (ACCEPTED if schedule.set_interval(msg_id, p[1]) else DENIED), []
    if c == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
        msg_id = param_int(p[0])
        reply = mavlink.MAVLink_message_interval_message(msg_id, schedule.interval_us(msg_id))
        return ACCEPTED, [reply]
    if c == mavlink.MAV_CMD_REQUEST_MESSAGE:
        build = builders.get(param_int(p[0]))
        return (UNSUPPORTED, []) if build is None else (ACCEPTED, [build()])
    if c == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
        return ACCEPTED, [builders[mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION]()]
    return UNSUPPORTED, []


def _reposition(vehicle: Vehicle, cmd: Command) -> int:
    lat, lon = cmd.lat_lon_deg()
    alt = cmd.params[6]
    here = vehicle.body.position_ned_m
    if cmd.frame in GLOBAL_RELATIVE_FRAMES and math.isfinite(alt):
        alt = alt + vehicle.origin.alt0_m
    target = np.array(here, dtype=float)
    if math.isfinite(lat) and math.isfinite(lon) and (lat, lon) != (0.0, 0.0):
        target[:2] = vehicle.origin.to_ned(lat, lon, 0.0)[:2]
    if math.isfinite(alt):
        target[2] = vehicle.origin.alt0_m - alt
    flags = param_int(cmd.params[1], default=0)
    change_mode = bool(flags & mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE)
    return vehicle.reposition(target_ned_m=target, change_mode=change_mode)
