"""Flight-mode tables and the custom_mode encodings of the two flavours.

The fake names modes with one vocabulary (`VehicleTruth.mode`) and converts to
the wire encoding of the flavour it imitates (docs/architecture.md#the-link-to-a-vehicle):

- PX4: ``custom_mode = main_mode << 16 | sub_mode << 24`` (px4_custom_mode).
  Main modes: MANUAL 1, ALTCTL 2, POSCTL 3, AUTO 4, ACRO 5, OFFBOARD 6,
  STABILIZED 7. AUTO sub modes: TAKEOFF 2, LOITER 3 (called "HOLD" here, as
  QGroundControl does), MISSION 4 ("AUTO" here), RTL 5, LAND 6.
- ArduCopter: ``custom_mode`` is the mode number: STABILIZE 0, ALT_HOLD 2,
  AUTO 3, GUIDED 4, LOITER 5, RTL 6, LAND 9, POSHOLD 16, BRAKE 17.
"""

from __future__ import annotations

from typing import Final

PX4: Final = "px4"
ARDUPILOT: Final = "ardupilot"
FLAVORS: Final = (PX4, ARDUPILOT)

# name -> (main_mode, sub_mode)
PX4_MODES: Final[dict[str, tuple[int, int]]] = {
    "MANUAL": (1, 0),
    "ALTCTL": (2, 0),
    "POSCTL": (3, 0),
    "TAKEOFF": (4, 2),
    "HOLD": (4, 3),
    "AUTO": (4, 4),
    "RTL": (4, 5),
    "LAND": (4, 6),
    "ACRO": (5, 0),
    "OFFBOARD": (6, 0),
    "STABILIZED": (7, 0),
}

ARDUPILOT_MODES: Final[dict[str, int]] = {
    "STABILIZE": 0,
    "ALT_HOLD": 2,
    "AUTO": 3,
    "GUIDED": 4,
    "LOITER": 5,
    "RTL": 6,
    "LAND": 9,
    "POSHOLD": 16,
    "BRAKE": 17,
}

# What each flavour does with its modes (boot mode, hold mode, no-arm modes) is in `profiles`.


def mode_names(flavor: str) -> tuple[str, ...]:
    """All mode names the flavour knows, in table order."""
    table = PX4_MODES if flavor == PX4 else ARDUPILOT_MODES
    return tuple(table)


def encode_custom_mode(flavor: str, mode: str) -> int:
    """The HEARTBEAT.custom_mode of `mode` for `flavor` (see module docstring)."""
    if flavor == PX4:
        main, sub = PX4_MODES[mode]
        return (main << 16) | (sub << 24)
    return ARDUPILOT_MODES[mode]


def decode_custom_mode(flavor: str, custom_mode: int) -> str | None:
    """The mode name of a 32-bit custom_mode, or None when the flavour has no such mode."""
    if flavor == PX4:
        main = (custom_mode >> 16) & 0xFF
        sub = (custom_mode >> 24) & 0xFF
        return _decode_px4(main, sub)
    for name, number in ARDUPILOT_MODES.items():
        if number == custom_mode:
            return name
    return None


def decode_do_set_mode(flavor: str, param2: int, param3: int) -> str | None:
    """The mode name requested by MAV_CMD_DO_SET_MODE (param2 custom mode, param3 PX4 sub mode)."""
    if flavor == PX4:
        return _decode_px4(param2, param3)
    return decode_custom_mode(flavor, param2)


def _decode_px4(main: int, sub: int) -> str | None:
    for name, (m, s) in PX4_MODES.items():
        # Non-AUTO main modes have no sub mode; PX4 ignores whatever is sent there.
        if m == main and (m != 4 or s == sub):
            return name
    return None
