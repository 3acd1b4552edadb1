"""Dispatch of incoming MAVLink messages to the vehicle, parameters and mission.

Messages addressed to another system (target_system not 0 and not ours) are
ignored, as a real autopilot on a shared link ignores them. Replies are
addressed to the sender's system and component.

The dispatcher sees its autopilot only through `AutopilotPort` (what a
handler may touch), so this module does not import `autopilot`.
"""

from __future__ import annotations

from typing import Protocol, TypeAlias

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_fixtures import modes
from sitl_fixtures.commands import Command
from sitl_fixtures.geo import FlatEarth
from sitl_fixtures.mission import MissionServer
from sitl_fixtures.params import Params, decode_value
from sitl_fixtures.setpoints import from_global_int, from_local_ned
from sitl_fixtures.streams import ARDUPILOT_STREAM_GROUPS
from sitl_fixtures.vehicle import Vehicle


class AutopilotPort(Protocol):
    """What the message handlers need from the autopilot that owns them."""

    @property
    def system_id(self) -> int: ...

    @property
    def vehicle(self) -> Vehicle: ...

    @property
    def origin(self) -> FlatEarth: ...

    @property
    def params(self) -> Params: ...

    @property
    def mission_server(self) -> MissionServer: ...

    def run_command(self, cmd: Command) -> tuple[int, list[mavlink.MAVLink_message]]: ...

    def send(self, msg: mavlink.MAVLink_message) -> None: ...

    def gcs_heard(self) -> None: ...

    def set_stream_rate(self, param: str, rate_hz: float) -> None: ...

    def setup_signing(self, msg: mavlink.MAVLink_message) -> None: ...


Msg: TypeAlias = mavlink.MAVLink_message
_MISSION_TYPES = frozenset(
    {"MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST",
     "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_CLEAR_ALL", "MISSION_ACK"}
)


class Dispatcher:
    """Routes each message type to its handler; owned by one FakeAutopilot."""

    def __init__(self, autopilot: AutopilotPort) -> None:
        self._ap = autopilot
        self.ignored_setpoints = 0
        self._handlers = {
            "HEARTBEAT": self._on_heartbeat,
            "SETUP_SIGNING": self._ap.setup_signing,
            "COMMAND_LONG": self._on_command,
            "COMMAND_INT": self._on_command,
            "SET_MODE": self._on_set_mode,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_setpoint,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_setpoint,
            "PARAM_REQUEST_LIST": self._on_param_list,
            "PARAM_REQUEST_READ": self._on_param_read,
            "PARAM_SET": self._on_param_set,
            "MISSION_SET_CURRENT": self._on_mission_set_current,
            "REQUEST_DATA_STREAM": self._on_request_data_stream,
            "TIMESYNC": self._on_timesync,
            "PING": self._on_ping,
        }

    def handle(self, msg: Msg, *, now_s: float) -> None:
        """Handle one message (already through the inbound fault gate)."""
        target = getattr(msg, "target_system", 0)
        if target not in (0, self._ap.system_id):
            return
        kind = msg.get_type()
        if kind in _MISSION_TYPES:
            self._ap.mission_server.handle(msg, now_s=now_s)
            return
        handler = self._handlers.get(kind)
        if handler is not None:
            handler(msg)

    def _on_heartbeat(self, msg: Msg) -> None:
        if msg.type == mavlink.MAV_TYPE_GCS:
            self._ap.gcs_heard()

    def _reply_to(self, msg: Msg) -> tuple[int, int]:
        return msg.get_srcSystem(), msg.get_srcComponent()

    def _on_command(self, msg: Msg) -> None:
        cmd = Command.from_message(msg)
        result, extra = self._ap.run_command(cmd)
        self._ap.send(mavlink.MAVLink_command_ack_message(
            cmd.command, result, 0, 0, *self._reply_to(msg)))
        for reply in extra:
            self._ap.send(reply)

    def _on_set_mode(self, msg: Msg) -> None:
        vehicle = self._ap.vehicle
        if msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = vehicle.request_mode(modes.decode_custom_mode(vehicle.flavor, msg.custom_mode))
        else:
            result = mavlink.MAV_RESULT_UNSUPPORTED
        # ArduPilot ACKs SET_MODE with command = the message id (11); PX4 turns it
        # into MAV_CMD_DO_SET_MODE and ACKs that.
        command = vehicle.profile.set_mode_ack_command
        self._ap.send(mavlink.MAVLink_command_ack_message(command, result, 0, 0, *self._reply_to(msg)))

    def _on_setpoint(self, msg: Msg) -> None:
        if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            sp = from_local_ned(msg)
        else:
            sp = from_global_int(msg, self._ap.origin)
        if sp is None:
            self.ignored_setpoints += 1
            return
        self._ap.vehicle.on_setpoint(sp)

    def _on_param_list(self, msg: Msg) -> None:
        params = self._ap.params
        for index in range(len(params)):
            self._ap.send(params.value_message(index))

    def _param_index(self, msg: Msg) -> int | None:
        index = int(getattr(msg, "param_index", -1))
        params = self._ap.params
        if index >= 0:
            return index if index < len(params) else None
        name = _param_name(msg.param_id)
        found = params.index_of(name)
        if found is None:
            self._ap.vehicle.say(f"Parameter {name} not found", mavlink.MAV_SEVERITY_WARNING)
        return found

    def _on_param_read(self, msg: Msg) -> None:
        index = self._param_index(msg)
        if index is not None:
            self._ap.send(self._ap.params.value_message(index))

    def _on_param_set(self, msg: Msg) -> None:
        """PARAM_SET as the firmware does it: no range check; the new value is echoed.

        Unknown names get no answer (measured on both); a value the flavour
        refuses (ArduPilot: NaN or inf) gets none either.
        """
        params = self._ap.params
        index = params.index_of(_param_name(msg.param_id))
        if index is None:
            return
        spec = params.specs[index]
        value = decode_value(params.flavor, spec.kind, float(msg.param_value))
        if params.set(index, value):
            self._ap.send(params.value_message(index))

    def _on_mission_set_current(self, msg: Msg) -> None:
        vehicle = self._ap.vehicle
        vehicle.set_mission_current(int(msg.seq))
        self._ap.send(mavlink.MAVLink_mission_current_message(vehicle.mission_current,
                                                              len(vehicle.mission)))

    def _on_request_data_stream(self, msg: Msg) -> None:
        """ArduPilot: set the stream group's rate parameter (MAV_DATA_STREAM_ALL: every group).

        PX4 does not take REQUEST_DATA_STREAM; the PX4 fake ignores it.
        """
        if not self._ap.vehicle.profile.stream_groups:
            return
        rate = float(msg.req_message_rate) if msg.start_stop else 0.0
        stream = int(msg.req_stream_id)
        groups = ARDUPILOT_STREAM_GROUPS if stream == mavlink.MAV_DATA_STREAM_ALL \
            else {stream: ARDUPILOT_STREAM_GROUPS[stream]} if stream in ARDUPILOT_STREAM_GROUPS else {}
        for param, _ in groups.values():
            self._ap.set_stream_rate(param, rate)

    def _on_timesync(self, msg: Msg) -> None:
        """A TIMESYNC request (tc1 = 0) is answered with our clock in tc1 and theirs in ts1."""
        if msg.tc1 == 0:
            now_ns = int(self._ap.vehicle.time_s * 1e9)
            self._ap.send(mavlink.MAVLink_timesync_message(now_ns, int(msg.ts1)))

    def _on_ping(self, msg: Msg) -> None:
        """A PING to all (target 0/0) is answered to its sender; a PING to us is an answer."""
        if msg.target_system == 0 and msg.target_component == 0:
            self._ap.send(mavlink.MAVLink_ping_message(int(msg.time_usec), int(msg.seq),
                                                       *self._reply_to(msg)))


def _param_name(raw: object) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0]
