"""The vehicle side of the MAVLink mission protocol (mission_type MISSION only).

Upload: MISSION_COUNT -> MISSION_REQUEST_INT(0) -> MISSION_ITEM_INT(0) -> ...
-> MISSION_ACK. A request unanswered for `retry_s` (wall seconds) is sent
again up to `max_retries` times, then the transfer is cancelled with
MAV_MISSION_OPERATION_CANCELLED. The stored mission is replaced only when the
last item arrives and every item is valid: nothing is half-stored. Errors:
MAV_MISSION_NO_SPACE (count above capacity), MAV_MISSION_INVALID_SEQUENCE (an
item out of order that is not a repeat of the previous one),
MAV_MISSION_UNSUPPORTED_FRAME, MAV_MISSION_UNSUPPORTED (command or
mission_type), MAV_MISSION_DENIED (upload while flying that mission in AUTO is
allowed; nothing is denied today).

Download: MISSION_REQUEST_LIST -> MISSION_COUNT, then each MISSION_REQUEST_INT
(or legacy MISSION_REQUEST) is answered with MISSION_ITEM_INT. With `home_item`
(ArduPilot) slot 0 reads back as the current home, as AP_Mission stores it.

MISSION_ITEM_INT coordinates: global frames carry degrees * 1e7 in x, y and
metres in z; local frames carry metres * 1e4 in x, y (MAVLink spec).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

MISSION = mavlink.MAV_MISSION_TYPE_MISSION
GLOBAL_FRAMES = frozenset(
    {
        mavlink.MAV_FRAME_GLOBAL,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        mavlink.MAV_FRAME_GLOBAL_INT,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    }
)
LOCAL_FRAMES = frozenset({mavlink.MAV_FRAME_LOCAL_NED})
FRAMES = GLOBAL_FRAMES | LOCAL_FRAMES | {mavlink.MAV_FRAME_MISSION}
COMMANDS = frozenset(
    {
        mavlink.MAV_CMD_NAV_WAYPOINT,
        mavlink.MAV_CMD_NAV_LOITER_UNLIM,
        mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
        mavlink.MAV_CMD_NAV_LAND,
        mavlink.MAV_CMD_NAV_TAKEOFF,
        mavlink.MAV_CMD_DO_CHANGE_SPEED,
    }
)


@dataclass(frozen=True)
class MissionItem:
    """One stored mission item, as in MISSION_ITEM_INT (x, y integers; z float)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float

    @classmethod
    def from_message(cls, msg: mavlink.MAVLink_message) -> MissionItem:
        """From MISSION_ITEM_INT, or legacy MISSION_ITEM (float x, y scaled to the int encoding)."""
        x, y = msg.x, msg.y
        if msg.get_type() == "MISSION_ITEM":
            scale = 1e7 if msg.frame in GLOBAL_FRAMES else 1e4
            x, y = round(msg.x * scale), round(msg.y * scale)
        return cls(
            int(msg.seq), int(msg.frame), int(msg.command), int(msg.current),
            int(msg.autocontinue), float(msg.param1), float(msg.param2),
            float(msg.param3), float(msg.param4), int(x), int(y), float(msg.z),
        )

    def to_message(self, target_system: int, target_component: int) -> mavlink.MAVLink_message:
        """The MISSION_ITEM_INT carrying this item."""
        return mavlink.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.frame, self.command,
            self.current, self.autocontinue, self.param1, self.param2, self.param3,
            self.param4, self.x, self.y, self.z, MISSION,
        )


def item_error(item: MissionItem) -> int | None:
    """The MAV_MISSION_RESULT that rejects `item`, or None when it is acceptable."""
    if item.frame not in FRAMES:
        return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    if item.command not in COMMANDS:
        return mavlink.MAV_MISSION_UNSUPPORTED
    return None


class MissionServer:
    """Mission upload/download state machine; `send` puts a message on the link."""

    def __init__(
        self,
        *,
        capacity: int,
        send: Callable[[mavlink.MAVLink_message], None],
        on_new_mission: Callable[[tuple[MissionItem, ...]], None],
        retry_s: float = 0.4,
        max_retries: int = 5,
        home_item: Callable[[], MissionItem] | None = None,
    ) -> None:
        self.capacity = capacity
        self._home_item = home_item
        self.items: tuple[MissionItem, ...] = ()
        self._send = send
        self._on_new_mission = on_new_mission
        self._retry_s = retry_s
        self._max_retries = max_retries
        self._pending: list[MissionItem] | None = None
        self._expected = 0
        self._count = 0
        self._partner = (0, 0)
        self._last_request_s = 0.0
        self._retries = 0
        self._done_partner: tuple[int, int] | None = None
        self._done_count = 0

    @property
    def uploading(self) -> bool:
        """True while an upload transfer is in progress."""
        return self._pending is not None

    def handle(self, msg: mavlink.MAVLink_message, *, now_s: float) -> None:
        """Process one mission-protocol message from the GCS."""
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        kind = msg.get_type()
        mission_type = getattr(msg, "mission_type", MISSION)
        if kind == "MISSION_COUNT":
            self._on_count(msg, partner, mission_type, now_s)
        elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self._on_item(msg, partner, now_s)
        elif kind == "MISSION_REQUEST_LIST":
            count = len(self.items) if mission_type == MISSION else 0
            self._send(mavlink.MAVLink_mission_count_message(*partner, count, mission_type))
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self._on_request(msg, partner, mission_type)
        elif kind == "MISSION_CLEAR_ALL":
            if mission_type == MISSION:
                self._replace(())
            self._ack(partner, mavlink.MAV_MISSION_ACCEPTED, mission_type)
        elif kind == "MISSION_ACK":
            pass  # the end of a download; nothing to release

    def tick(self, *, now_s: float) -> None:
        """Re-request the expected item after a timeout, or give up after max_retries."""
        if self._pending is None or now_s - self._last_request_s < self._retry_s:
            return
        if self._retries >= self._max_retries:
            self._ack(self._partner, mavlink.MAV_MISSION_OPERATION_CANCELLED, MISSION)
            self._pending = None
            return
        self._retries += 1
        self._request(now_s)

    def _on_count(self, msg: mavlink.MAVLink_message, partner: tuple[int, int],
                  mission_type: int, now_s: float) -> None:
        if mission_type != MISSION:
            self._ack(partner, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)
            return
        count = int(msg.count)
        if count > self.capacity:
            self._ack(partner, mavlink.MAV_MISSION_NO_SPACE, mission_type)
            return
        self._done_partner = None
        if count == 0:
            self._pending = None
            self._replace(())
            self._ack(partner, mavlink.MAV_MISSION_ACCEPTED, mission_type)
            return
        self._pending, self._expected, self._count = [], 0, count
        self._partner, self._retries = partner, 0
        self._request(now_s)

    def _on_item(self, msg: mavlink.MAVLink_message, partner: tuple[int, int], now_s: float) -> None:
        seq = int(msg.seq)
        if self._pending is None:
            # The final ACK was lost and the GCS resent the last item: ACK again.
            if self._done_partner == partner and seq == self._done_count - 1:
                self._ack(partner, mavlink.MAV_MISSION_ACCEPTED, MISSION)
            return
        if partner != self._partner:
            self._ack(partner, mavlink.MAV_MISSION_DENIED, MISSION)  # another GCS is uploading
            return
        if seq != self._expected:
            if seq == self._expected - 1:
                self._request(now_s)  # a duplicate of the previous item: ask again for ours
                return
            self._pending = None
            self._ack(partner, mavlink.MAV_MISSION_INVALID_SEQUENCE, MISSION)
            return
        item = MissionItem.from_message(msg)
        error = item_error(item)
        if error is not None:
            self._pending = None
            self._ack(partner, error, MISSION)
            return
        self._pending.append(item)
        self._expected += 1
        self._retries = 0
        if self._expected < self._count:
            self._request(now_s)
            return
        items = tuple(self._pending)
        self._pending = None
        self._done_partner, self._done_count = partner, len(items)
        self._replace(items)
        self._ack(partner, mavlink.MAV_MISSION_ACCEPTED, MISSION)

    def _on_request(self, msg: mavlink.MAVLink_message, partner: tuple[int, int],
                    mission_type: int) -> None:
        seq = int(msg.seq)
        if mission_type != MISSION or not 0 <= seq < len(self.items):
            self._ack(partner, mavlink.MAV_MISSION_INVALID_SEQUENCE, mission_type)
            return
        item = self.items[seq]
        if seq == 0 and self._home_item is not None:
            item = self._home_item()  # ArduPilot: slot 0 is home, whatever was uploaded there
        self._send(item.to_message(*partner))

    def _request(self, now_s: float) -> None:
        self._last_request_s = now_s
        self._send(mavlink.MAVLink_mission_request_int_message(*self._partner, self._expected, MISSION))

    def _ack(self, partner: tuple[int, int], result: int, mission_type: int) -> None:
        self._send(mavlink.MAVLink_mission_ack_message(*partner, result, mission_type))

    def _replace(self, items: tuple[MissionItem, ...]) -> None:
        self.items = items
        self._on_new_mission(items)
