"""Which telemetry goes out unasked, and how a GCS changes it (wall-clock schedule).

Three sources decide a message's interval, first match wins:

1. MAV_CMD_SET_MESSAGE_INTERVAL (both flavours): per message id, interval in
   microseconds; -1 stops it, 0 restores the default.
2. The flavour's default streams (`Profile.default_streams_s`): PX4 streams a
   dozen messages unasked, ArduCopter only HEARTBEAT and a TIMESYNC request.
3. ArduCopter's stream groups: the rate parameters (MAV1_POSITION,
   MAV1_EXTRA1, ...; 0 by default) as they were at boot, or as a
   REQUEST_DATA_STREAM set them since (it writes the parameter too); every
   message of the group goes out at that rate. A PARAM_SET of a rate parameter
   changes nothing until the next boot (measured). The groups as measured on
   ArduCopter 4.7 SITL, restricted to the messages the fake builds, are
   `ARDUPILOT_STREAM_GROUPS`.

HEARTBEAT stays at 1 Hz (SET_MESSAGE_INTERVAL on it is refused) so link-loss
detection keeps its meaning at any time scale.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

FIXED_RATE = frozenset({mavlink.MAVLINK_MSG_ID_HEARTBEAT})
MIN_INTERVAL_S = 0.005

# MAV_DATA_STREAM id -> (rate parameter, message ids); measured with REQUEST_DATA_STREAM on
# ArduCopter 4.7: EXTENDED_STATUS also carries POWER_STATUS, MEMINFO, NAV_CONTROLLER_OUTPUT,
# EXTRA1 AHRS2 / SIMSTATE, EXTRA3 AHRS / SYSTEM_TIME / TERRAIN / VIBRATION, RAW_SENSORS and
# RC_CHANNELS the IMU, pressure, servo and RC messages: none of which the fake builds.
ARDUPILOT_STREAM_GROUPS: dict[int, tuple[str, tuple[int, ...]]] = {
    mavlink.MAV_DATA_STREAM_RAW_SENSORS: ("MAV1_RAW_SENS", ()),
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: (
        "MAV1_EXT_STAT",
        (mavlink.MAVLINK_MSG_ID_SYS_STATUS, mavlink.MAVLINK_MSG_ID_MISSION_CURRENT,
         mavlink.MAVLINK_MSG_ID_GPS_RAW_INT),
    ),
    mavlink.MAV_DATA_STREAM_RC_CHANNELS: ("MAV1_RC_CHAN", ()),
    mavlink.MAV_DATA_STREAM_RAW_CONTROLLER: ("MAV1_RAW_CTRL", ()),
    mavlink.MAV_DATA_STREAM_POSITION: (
        "MAV1_POSITION",
        (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
    ),
    mavlink.MAV_DATA_STREAM_EXTRA1: ("MAV1_EXTRA1", (mavlink.MAVLINK_MSG_ID_ATTITUDE,)),
    mavlink.MAV_DATA_STREAM_EXTRA2: ("MAV1_EXTRA2", (mavlink.MAVLINK_MSG_ID_VFR_HUD,)),
    mavlink.MAV_DATA_STREAM_EXTRA3: (
        "MAV1_EXTRA3",
        (mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT, mavlink.MAVLINK_MSG_ID_BATTERY_STATUS),
    ),
}
_GROUP_OF = {msg_id: param for param, ids in ARDUPILOT_STREAM_GROUPS.values() for msg_id in ids}


def group_param(msg_id: int) -> str | None:
    """The ArduCopter stream-rate parameter whose group carries `msg_id` (None: no group)."""
    return _GROUP_OF.get(msg_id)


class StreamSchedule:
    """Wall-clock schedule of the telemetry streams (interval <= 0: stream off).

    `group_rate_hz(msg_id)` gives the rate of the message's stream group
    (ArduCopter's rate parameters; 0 or None: no group rate).
    """

    def __init__(
        self,
        *,
        defaults_s: dict[int, float],
        streamable: Iterable[int],
        group_rate_hz: Callable[[int], float] | None = None,
    ) -> None:
        self.defaults_s = dict(defaults_s)
        self.streamable = frozenset(streamable)
        self._group_rate_hz = group_rate_hz
        self._overrides_s: dict[int, float] = {}
        self._next_s: dict[int, float] = {}

    def interval_s(self, msg_id: int) -> float:
        """The interval of `msg_id` now, wall seconds (<= 0: not sent)."""
        if msg_id in self._overrides_s:
            return self._overrides_s[msg_id]
        return self._default_s(msg_id)

    def _default_s(self, msg_id: int) -> float:
        if msg_id in self.defaults_s:
            return self.defaults_s[msg_id]
        rate = 0.0 if self._group_rate_hz is None else float(self._group_rate_hz(msg_id) or 0.0)
        return 1.0 / rate if rate > 0 else -1.0

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        """SET_MESSAGE_INTERVAL semantics: -1 off, 0 default, else microseconds; False if refused."""
        if msg_id in FIXED_RATE or msg_id not in self.streamable:
            return False
        if interval_us == -1:
            self._overrides_s[msg_id] = -1.0
        elif interval_us == 0:
            self._overrides_s.pop(msg_id, None)
        elif interval_us > 0:
            self._overrides_s[msg_id] = max(interval_us * 1e-6, MIN_INTERVAL_S)
        else:
            return False
        self._next_s.pop(msg_id, None)
        return True

    def restart(self) -> None:
        """Make every stream due now (a new peer gets HEARTBEAT at once)."""
        self._next_s.clear()

    def interval_us(self, msg_id: int) -> int:
        """MESSAGE_INTERVAL's value: microseconds, -1 when off, 0 for a message the fake cannot send."""
        if msg_id not in self.streamable:
            return 0
        interval = self.interval_s(msg_id)
        return -1 if interval <= 0 else int(round(interval * 1e6))

    def due(self, now_s: float) -> list[int]:
        """Message ids due now; each is rescheduled one interval later."""
        out = []
        for msg_id in self.streamable:
            interval = self.interval_s(msg_id)
            if interval <= 0:
                self._next_s.pop(msg_id, None)
                continue
            next_s = self._next_s.get(msg_id, now_s)
            if now_s >= next_s:
                out.append(msg_id)
                # Keep the cadence, but do not burst to catch up after a stall.
                self._next_s[msg_id] = max(next_s + interval, now_s)
        return sorted(out)
