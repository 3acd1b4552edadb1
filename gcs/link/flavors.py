"""Autopilot flavours: PX4 and ArduPilot Copter (docs/architecture.md#the-link-to-a-vehicle).

What differs between the two on the wire is data, kept here:

- HEARTBEAT.custom_mode encoding. PX4 packs ``main_mode`` in bits 16-23 and
  ``sub_mode`` in bits 24-31 (px4_custom_mode.h); ArduCopter puts its mode
  number in the whole field.
- the mode names the flight uses for "fly setpoints", "hold" and "return".
- how to take off:

  * ArduPilot Copter: GUIDED, arm, ``MAV_CMD_NAV_TAKEOFF`` with the altitude in
    param7; GUIDED then accepts SET_POSITION_TARGET_* directly.
  * PX4: stream setpoints (PX4 refuses OFFBOARD without a stream above 2 Hz),
    switch to OFFBOARD, arm, and climb by the position setpoint itself. Chosen
    over AUTO.TAKEOFF + OFFBOARD because the vehicle then stays in one mode from
    the ground to the end of the plan: no second mode switch mid-air, and the
    climb is flown on our own setpoints, so the "leaves the expected mode" check
    covers the whole flight.

Mode names are PX4's ("OFFBOARD", "AUTO.LOITER", ...) and ArduCopter's ("GUIDED",
"LOITER", ...); an unknown encoding decodes to ``"UNKNOWN(<custom_mode>)"``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

FlavorName = Literal["px4", "ardupilot"]

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128

# PX4 main modes and AUTO sub modes (PX4-Autopilot src/modules/commander/px4_custom_mode.h).
_PX4_MODES: dict[str, tuple[int, int]] = {
    "MANUAL": (1, 0),
    "ALTCTL": (2, 0),
    "POSCTL": (3, 0),
    "AUTO.READY": (4, 1),
    "AUTO.TAKEOFF": (4, 2),
    "AUTO.LOITER": (4, 3),
    "AUTO.MISSION": (4, 4),
    "AUTO.RTL": (4, 5),
    "AUTO.LAND": (4, 6),
    "AUTO.FOLLOW_TARGET": (4, 8),
    "AUTO.PRECLAND": (4, 9),
    "ACRO": (5, 0),
    "OFFBOARD": (6, 0),
    "STABILIZED": (7, 0),
}
_PX4_BY_CODE = {code: name for name, code in _PX4_MODES.items()}

# ArduCopter mode numbers (ArduCopter/mode.h, enum class Mode::Number).
_COPTER_MODES: dict[str, int] = {
    "STABILIZE": 0,
    "ACRO": 1,
    "ALT_HOLD": 2,
    "AUTO": 3,
    "GUIDED": 4,
    "LOITER": 5,
    "RTL": 6,
    "CIRCLE": 7,
    "LAND": 9,
    "DRIFT": 11,
    "SPORT": 13,
    "FLIP": 14,
    "AUTOTUNE": 15,
    "POSHOLD": 16,
    "BRAKE": 17,
    "THROW": 18,
    "AVOID_ADSB": 19,
    "GUIDED_NOGPS": 20,
    "SMART_RTL": 21,
    "FLOWHOLD": 22,
    "FOLLOW": 23,
    "ZIGZAG": 24,
    "SYSTEMID": 25,
    "AUTOROTATE": 26,
    "AUTO_RTL": 27,
}
_COPTER_BY_CODE = {code: name for name, code in _COPTER_MODES.items()}


@dataclass(frozen=True)
class Flavor:
    """One autopilot family: its mode table and the modes a flight uses."""

    name: FlavorName
    autopilot: int
    offboard_mode: str
    hold_mode: str
    rtl_mode: str
    mission_mode: str
    land_mode: str
    takeoff: Literal["offboard_climb", "guided_takeoff"]
    mission_home_item: bool  # ArduPilot treats mission seq 0 as home

    @property
    def modes(self) -> tuple[str, ...]:
        return tuple(_PX4_MODES if self.name == "px4" else _COPTER_MODES)

    def encode_mode(self, mode: str) -> tuple[int, int, int]:
        """``(base_mode, custom_mode, custom_sub_mode)`` of ``mode`` for MAV_CMD_DO_SET_MODE
        params 1-3; ``custom_mode`` is the HEARTBEAT field value. Raises ``ValueError``."""
        name = mode.upper()
        if self.name == "px4":
            if name not in _PX4_MODES:
                raise ValueError(f"unknown PX4 mode {mode!r}, expected one of {sorted(_PX4_MODES)}")
            main, sub = _PX4_MODES[name]
            return MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub
        if name not in _COPTER_MODES:
            raise ValueError(f"unknown ArduCopter mode {mode!r}, expected one of {sorted(_COPTER_MODES)}")
        return MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, _COPTER_MODES[name], 0

    def heartbeat_custom_mode(self, mode: str) -> int:
        """HEARTBEAT.custom_mode of ``mode`` (PX4: main << 16 | sub << 24)."""
        _, main, sub = self.encode_mode(mode)
        if self.name == "px4":
            return (main << 16) | (sub << 24)
        return main

    def decode_mode(self, custom_mode: int) -> str:
        """Mode name from HEARTBEAT.custom_mode."""
        if self.name == "px4":
            main = (custom_mode >> 16) & 0xFF
            sub = (custom_mode >> 24) & 0xFF
            if main == 4:
                return _PX4_BY_CODE.get((4, sub), f"UNKNOWN({custom_mode})")
            return _PX4_BY_CODE.get((main, 0), f"UNKNOWN({custom_mode})")
        return _COPTER_BY_CODE.get(custom_mode, f"UNKNOWN({custom_mode})")


PX4 = Flavor(
    name="px4",
    autopilot=MAV_AUTOPILOT_PX4,
    offboard_mode="OFFBOARD",
    hold_mode="AUTO.LOITER",
    rtl_mode="AUTO.RTL",
    mission_mode="AUTO.MISSION",
    land_mode="AUTO.LAND",
    takeoff="offboard_climb",
    mission_home_item=False,
)

ARDUPILOT = Flavor(
    name="ardupilot",
    autopilot=MAV_AUTOPILOT_ARDUPILOTMEGA,
    offboard_mode="GUIDED",
    # BRAKE holds position and altitude on GPS with no pilot input. LOITER would let a
    # pilot nudge it, but with no RC throttle at centre it descends: measured on ArduCopter
    # 4.7 SITL, a vehicle left in LOITER at 10 m landed and disarmed within 8 s.
    hold_mode="BRAKE",
    rtl_mode="RTL",
    mission_mode="AUTO",
    land_mode="LAND",
    takeoff="guided_takeoff",
    mission_home_item=True,
)

FLAVORS: dict[str, Flavor] = {"px4": PX4, "ardupilot": ARDUPILOT}


def flavor_from_autopilot(autopilot: int) -> Flavor | None:
    """The flavour of a HEARTBEAT.autopilot value, or None for an autopilot we do not fly."""
    for flavor in FLAVORS.values():
        if flavor.autopilot == autopilot:
            return flavor
    return None


def is_armed(base_mode: int) -> bool:
    """HEARTBEAT.base_mode has MAV_MODE_FLAG_SAFETY_ARMED set."""
    return bool(base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
