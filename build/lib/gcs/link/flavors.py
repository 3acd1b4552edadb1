"""Autopilot flavours: PX4 and ArduPilot Copter (docs/architecture.md#the-link-to-a-vehicle).

Everything that differs between the two on the link side is data on a :class:`Flavor`
(as the fake autopilot's ``sitl_fixtures.profiles.Profile`` is for the other side, with the
same field names where they name the same thing), so no module of the link asks which
autopilot it talks to:

- HEARTBEAT.custom_mode encoding (:class:`ModeTable`). PX4 packs ``main_mode`` in bits
  16-23 and ``sub_mode`` in bits 24-31 (px4_custom_mode.h); ArduCopter puts its mode
  number in the whole field.
- the modes a flight uses to fly setpoints, hold, return, land and fly a mission, and
  those it cannot arm in or look ready in;
- how ``MAV_CMD_NAV_TAKEOFF`` behaves (``takeoff_mode``, ``takeoff_alt_amsl``), which
  decides how a flight and an operator's take-off leave the ground:

  * ArduPilot Copter climbs in GUIDED, its setpoint mode: GUIDED, arm,
    ``MAV_CMD_NAV_TAKEOFF`` with the altitude above home in param7; GUIDED then accepts
    SET_POSITION_TARGET_* directly.
  * PX4's take-off runs in a mode of its own (AUTO.TAKEOFF, ending in AUTO.LOITER) with
    an AMSL altitude. An operator's take-off uses it; a flight instead streams setpoints
    (PX4 refuses OFFBOARD without a stream above 2 Hz), switches to OFFBOARD, arms and
    climbs by the position setpoint itself, so the vehicle stays in one mode from the
    ground to the end of the plan: no second mode switch mid-air, and the "leaves the
    expected mode" check covers the whole flight.
- the telemetry it needs asking for and reports readiness by (GPS fix, EKF_STATUS_REPORT,
  REQUEST_DATA_STREAM groups), how it puts integers in PARAM_VALUE's float, and the
  parameter that says what it does when the setpoint stream stops.

Mode names are PX4's ("OFFBOARD", "AUTO.LOITER", ...) and ArduCopter's ("GUIDED",
"LOITER", ...); an unknown encoding decodes to ``"UNKNOWN(<custom_mode>)"``.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass, field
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


@dataclass(frozen=True)
class ModeTable:
    """An autopilot's custom modes and how HEARTBEAT.custom_mode carries them.

    ``codes``: mode name -> ``(main, sub)``; ``custom_mode = main << main_shift | sub << sub_shift``,
    ``main`` in ``main_bits`` bits. ``sub_shift`` None: no sub modes (``sub`` is 0). A sub mode
    is read only for the main modes that have them (PX4's AUTO).
    """

    autopilot: str  # how error messages name it
    codes: Mapping[str, tuple[int, int]]
    main_shift: int
    main_bits: int
    sub_shift: int | None

    def encode(self, mode: str) -> tuple[int, int]:
        """``(main, sub)`` of ``mode`` (any case); ``ValueError`` naming the known modes."""
        code = self.codes.get(mode.upper())
        if code is None:
            raise ValueError(f"unknown {self.autopilot} mode {mode!r}, expected one of {sorted(self.codes)}")
        return code

    def custom_mode(self, mode: str) -> int:
        """HEARTBEAT.custom_mode of ``mode``."""
        main, sub = self.encode(mode)
        return (main << self.main_shift) | (sub << self.sub_shift if self.sub_shift is not None else 0)

    def decode(self, custom_mode: int) -> str:
        """Mode name from HEARTBEAT.custom_mode; ``"UNKNOWN(<custom_mode>)"`` when not in the table."""
        main = (custom_mode >> self.main_shift) & ((1 << self.main_bits) - 1)
        sub = 0
        if self.sub_shift is not None and main in self._mains_with_subs:
            sub = (custom_mode >> self.sub_shift) & 0xFF
        return self._by_code.get((main, sub), f"UNKNOWN({custom_mode})")

    @functools.cached_property
    def _by_code(self) -> dict[tuple[int, int], str]:
        return {code: name for name, code in self.codes.items()}

    @functools.cached_property
    def _mains_with_subs(self) -> frozenset[int]:
        return frozenset(main for main, sub in self.codes.values() if sub)


@dataclass(frozen=True)
class OffboardLossParam:
    """The parameter naming the mode the autopilot takes when the setpoint stream stops
    (:mod:`gcs.link.failsafe`): its value for a hold, and the values an operator chose on purpose."""

    name: str
    hold: int
    kept: Mapping[int, str]


@dataclass(frozen=True)
class Flavor:
    """One autopilot family: its mode table and everything a flight does differently on it."""

    name: FlavorName
    autopilot: int
    mode_table: ModeTable
    setpoint_mode: str  # the mode that flies streamed SET_POSITION_TARGET_* (PX4 OFFBOARD, ArduCopter GUIDED)
    # the mode the ground station commands to hold; the fake's Profile.hold_mode is the one the
    # autopilot picks by itself (the same on PX4; ArduCopter's LOITER, which a flight avoids)
    hold_mode: str
    rtl_mode: str
    mission_mode: str
    land_mode: str
    # arming is refused in these; an operator's arm first selects arm_mode
    no_arm_modes: frozenset[str]
    arm_mode: str
    # on the ground in these, the vehicle never reports ready (PX4 clears its pre-arm bit)
    # until another mode is chosen: the readiness wait selects hold_mode
    not_ready_modes: frozenset[str]
    # MAV_CMD_NAV_TAKEOFF switches to a take-off mode of the autopilot's own that ends in
    # hold_mode (PX4); False: it climbs in setpoint_mode, which must be selected first
    takeoff_mode: bool
    takeoff_alt_amsl: bool  # NAV_TAKEOFF param7 is AMSL (PX4), else above home (ArduPilot)
    mission_home_item: bool  # mission seq 0 is home (ArduPilot)
    gps_fix_required: bool  # ready only with a 3-D fix in GPS_RAW_INT (ArduPilot)
    ekf_status_report: bool  # has EKF_STATUS_REPORT and reports its position estimate there (ArduPilot)
    stream_groups: bool  # honours REQUEST_DATA_STREAM where SET_MESSAGE_INTERVAL is refused (ArduPilot)
    param_encoding: Literal["bytewise", "c_cast"]  # integers in PARAM_VALUE when AUTOPILOT_VERSION does not say
    offboard_loss: OffboardLossParam | None = field(default=None)  # None: it holds by itself
    # MAVLink 2 signing: versions up to this (major, minor) have none (PX4 v1.15); None: all sign
    unsigned_through: tuple[int, int] | None = field(default=None)
    # the acceleration of SET_POSITION_TARGET_* goes to the thrust as a feed-forward (PX4's
    # mc_pos_control), so the airframe's drag k v belongs in it; ArduCopter's GUIDED takes it as
    # the target's own acceleration, integrates its target with it between setpoints and carries
    # the drag in its velocity controller (measured on ArduCopter 4.7 SITL at speed-up 4, a 9 m/s
    # pattern: on-time p95 0.76 m without k v, 6.6 m with it): the estimate is only recorded there
    drag_feed_forward: bool = False
    # with a mission origin, position targets go out in the autopilot's own LOCAL_NED frame tied to
    # the globe at its home (SetpointEncoder ``home``), not as GLOBAL_RELATIVE_ALT: PX4 v1.15 SIH holds
    # a GLOBAL_RELATIVE_ALT height off the height above home it then reports, by twice its home's
    # offset from its local origin (measured: 20 m commanded, 24 m flown, home 1.97 m below the
    # origin; 0.7-1.2 m on other boots), while its local frame and HOME_POSITION agree with it
    setpoints_about_home: bool = False

    @property
    def modes(self) -> tuple[str, ...]:
        return tuple(self.mode_table.codes)

    def encode_mode(self, mode: str) -> tuple[int, int, int]:
        """``(base_mode, custom_mode, custom_sub_mode)`` of ``mode`` for MAV_CMD_DO_SET_MODE
        params 1-3; ``custom_mode`` is the HEARTBEAT field value. Raises ``ValueError``."""
        main, sub = self.mode_table.encode(mode)
        return MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub

    def heartbeat_custom_mode(self, mode: str) -> int:
        """HEARTBEAT.custom_mode of ``mode`` (PX4: main << 16 | sub << 24)."""
        return self.mode_table.custom_mode(mode)

    def decode_mode(self, custom_mode: int) -> str:
        """Mode name from HEARTBEAT.custom_mode."""
        return self.mode_table.decode(custom_mode)


PX4 = Flavor(
    name="px4",
    autopilot=MAV_AUTOPILOT_PX4,
    mode_table=ModeTable("PX4", _PX4_MODES, main_shift=16, main_bits=8, sub_shift=24),
    setpoint_mode="OFFBOARD",
    hold_mode="AUTO.LOITER",
    rtl_mode="AUTO.RTL",
    mission_mode="AUTO.MISSION",
    land_mode="AUTO.LAND",
    # OFFBOARD without a stream is refused; LAND and RTL are left first too, as a precaution
    # (the fake measured PX4 v1.15 arming in both on the ground, so its profile has none)
    no_arm_modes=frozenset({"OFFBOARD", "AUTO.LAND", "AUTO.RTL"}),
    arm_mode="AUTO.LOITER",
    # a vehicle that landed in AUTO.LAND (or was left in RTL) never looks ready in it
    not_ready_modes=frozenset({"AUTO.LAND", "AUTO.RTL", "AUTO.TAKEOFF", "AUTO.MISSION", "AUTO.PRECLAND"}),
    takeoff_mode=True,
    takeoff_alt_amsl=True,
    mission_home_item=False,
    gps_fix_required=False,
    ekf_status_report=False,
    stream_groups=False,
    param_encoding="bytewise",
    drag_feed_forward=True,
    setpoints_about_home=True,
    # COM_OBL_RC_ACT: 5 is Hold; 3 Return, 4 Land and 5 are an operator's pilot-free choice
    offboard_loss=OffboardLossParam("COM_OBL_RC_ACT", hold=5, kept={3: "Return", 4: "Land", 5: "Hold"}),
    unsigned_through=(1, 15),  # signing came after v1.15 (mavlink_sign_control.cpp)
)

ARDUPILOT = Flavor(
    name="ardupilot",
    autopilot=MAV_AUTOPILOT_ARDUPILOTMEGA,
    mode_table=ModeTable("ArduCopter", {name: (number, 0) for name, number in _COPTER_MODES.items()},
                         main_shift=0, main_bits=32, sub_shift=None),
    setpoint_mode="GUIDED",
    # BRAKE holds position and altitude on GPS with no pilot input. LOITER would let a
    # pilot nudge it, but with no RC throttle at centre it descends: measured on ArduCopter
    # 4.7 SITL, a vehicle left in LOITER at 10 m landed and disarmed within 8 s.
    hold_mode="BRAKE",
    rtl_mode="RTL",
    mission_mode="AUTO",
    land_mode="LAND",
    no_arm_modes=frozenset({"AUTO", "RTL", "LAND", "BRAKE"}),
    arm_mode="GUIDED",
    not_ready_modes=frozenset(),
    takeoff_mode=False,
    takeoff_alt_amsl=False,
    mission_home_item=True,
    gps_fix_required=True,
    ekf_status_report=True,
    stream_groups=True,
    param_encoding="c_cast",
    # GUIDED keeps its last position target and brakes when the stream stops
    offboard_loss=None,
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
