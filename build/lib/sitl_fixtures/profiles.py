"""One profile per flavour: everything that differs between the fake PX4 and the fake ArduCopter.

The vehicle, the telemetry and the command handlers are written once and read
what differs from a `Profile`: parameter names and their scales, refusal
texts, result codes, the boot mode, mission numbering, stream defaults and the
failsafe choices. Each value is what the real firmware does, measured on PX4
v1.15.2 SIH and ArduCopter 4.7.0-dev SITL (the SITL builds beside the checkout,
`GCS_SITL_DIR`; `sitl_fixtures/README.md` has the numbers) or, where stated, read from their
sources.

`ParamRef(name, scale)` turns a parameter in its wire unit into SI:
``ParamRef("WPNAV_SPEED", 0.01).read(params)`` is metres per second. Limits
are read live from the parameter table, so a PARAM_SET takes effect at once,
as on the real autopilots.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_fixtures import modes
from sitl_fixtures.signing import ARDUPILOT_SIGNING, PX4_SIGNING, SigningRules

GRAVITY_M_S2 = 9.80665


class ParamSource(Protocol):
    """What a profile needs from the parameter table."""

    def get(self, name: str) -> float: ...


@dataclass(frozen=True)
class ParamRef:
    """A parameter read in SI units: value * scale (NaN or inf: `fallback`)."""

    name: str
    scale: float = 1.0
    fallback: float = math.nan

    def read(self, params: ParamSource) -> float:
        value = params.get(self.name) * self.scale
        return value if math.isfinite(value) else self.fallback


@dataclass(frozen=True)
class Texts:
    """STATUSTEXT lines of one flavour (what the real firmware says)."""

    arm_denied: str  # prefix of an arming refusal
    not_ready: str  # arming in a position mode refused while the estimator settles
    early: str  # arming refused before the pre-arm checks can pass at all
    boot: tuple[str, ...]  # said once soon after boot while not ready
    mode_not_armable: str
    armed: str
    disarmed: str
    landed: str
    landed_disarm: str
    preflight_disarm: str


@dataclass(frozen=True)
class KinematicRefs:
    """Parameters bounding the controller in one group of modes (None: no such parameter)."""

    speed_xy: ParamRef
    accel_xy: ParamRef
    climb: ParamRef
    descent: ParamRef
    yaw_rate_deg_s: ParamRef
    tilt_deg: ParamRef | None = None


@dataclass(frozen=True)
class Profile:
    """What one flavour does differently; see the module docstring."""

    flavor: str
    autopilot: int
    version: int  # AUTOPILOT_VERSION flight_sw_version
    param_encoding: int  # MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_*
    boot_mode: str
    hold_mode: str
    setpoint_mode: str
    no_arm_modes: frozenset[str]
    after_landing_mode: str | None  # PX4 switches to HOLD once LAND/RTL has landed and disarmed
    position_modes: frozenset[str]  # modes that need a position estimate
    refused: int  # MAV_RESULT of a refused arm or mode change
    unknown_mode: int  # MAV_RESULT for a mode the flavour does not have
    set_mode_ack_command: int  # the `command` of the COMMAND_ACK answering SET_MODE
    texts: Texts
    mode_refusal_says: bool  # a refused mode change is announced in STATUSTEXT
    first_mission_seq: int  # ArduPilot keeps home in slot 0
    mission_capacity: int
    mission_end_hold: bool  # PX4 switches to HOLD at the end, ArduCopter stays in AUTO
    auto_needs_takeoff_on_ground: bool
    takeoff_mode: bool  # PX4: NAV_TAKEOFF switches to TAKEOFF; ArduCopter climbs in GUIDED
    takeoff_alt_amsl: bool  # NAV_TAKEOFF param7 is AMSL on PX4, relative on ArduPilot
    takeoff_alt: ParamRef | None  # used when param7 is NaN or not positive
    takeoff_alt_default_m: float
    setpoints_need_armed: bool
    ground_setpoints_need_takeoff: bool
    reposition_mode: str
    land_speed: ParamRef
    rtl_alt: ParamRef
    cruise: ParamRef
    acceptance_radius: ParamRef
    preflight_disarm: ParamRef
    landed_disarm: ParamRef | None  # seconds on the ground after a flight before disarming
    landed_disarm_s: float  # used when landed_disarm is None
    statustext_chunks: bool  # PX4 splits texts over 50 characters into chunks; ArduPilot cuts
    setpoint_timeout: ParamRef | None  # PX4 COM_OF_LOSS_T
    velocity_timeout: ParamRef | None  # ArduCopter GUID_TIMEOUT
    gcs_timeout: ParamRef
    gcs_enable: str
    setpoint_limits: KinematicRefs
    auto_limits: KinematicRefs
    default_ready_after_s: float
    gps_fix_type: int
    # Fractions of ready_after_s at which the GPS reports its fix and the pre-arm
    # health bit comes up (ArduCopter: GPS at 9.8 s, pre-arm at 23.7 s, GUIDED at 44.6 s).
    gps_at: float
    prearm_at: float
    prearm_in_present: bool  # ArduPilot sets the PREARM bit in present/enabled; PX4 1.15 does not
    home_at: float  # fraction of ready_after_s at which home is set (ArduCopter: EKF origin, 20 s)
    home_announced: bool  # ArduCopter sends HOME_POSITION once when home is set (PX4 streams it)
    modes_wait_for_ready: bool  # ArduCopter refuses position modes until the EKF has a position
    manual_modes_need_rc: bool  # PX4 cannot arm or fly POSCTL/ALTCTL/... without RC
    auto_flag_modes: frozenset[str]  # modes with MAV_MODE_FLAG_AUTO_ENABLED in the heartbeat
    active_when_armed: bool  # PX4: MAV_STATE_ACTIVE when armed; ArduCopter: when airborne
    default_streams_s: dict[int, float]  # sent unasked: message id -> wall interval
    ekf_status_report: bool  # ArduPilot has EKF_STATUS_REPORT (PX4 reports ESTIMATOR_STATUS)
    stream_groups: bool  # ArduPilot honours REQUEST_DATA_STREAM and its MAVn_ rate params
    # PX4 announces a new current mission item at once; ArduCopter only streams MISSION_CURRENT
    # in its EXTENDED_STATUS group (measured: MAVSDK saw no mission progress on ArduCopter).
    pushes_mission_current: bool
    # COMMAND_LONG params (1-based) in which a NaN aborts ArduCopter SITL (floating-point
    # exception, measured); the fake denies those instead. Empty for PX4, which reads NaN
    # as "unset" where a param is optional.
    nan_aborts: dict[int, frozenset[int]]

    signing: SigningRules | None = None  # None: no MAVLink signing (PX4 v1.15)

    def gcs_loss_action(self, params: ParamSource, mode: str) -> str | None:
        """The mode the data-link failsafe switches to (None: no action)."""
        choice = int(params.get(self.gcs_enable))
        if self.flavor == modes.PX4:
            return {1: "HOLD", 2: "RTL", 3: "LAND"}.get(choice)
        if choice == 0 or (choice == 2 and mode == "AUTO"):
            return None  # 2: continue the mission in AUTO
        return "LAND" if choice in (4, 5) else "RTL"

    def gcs_loss_enabled(self, params: ParamSource) -> bool:
        """Whether the data-link failsafe is armed at all."""
        return int(params.get(self.gcs_enable)) != 0

    def setpoint_loss_mode(self, params: ParamSource) -> str:
        """PX4 COM_OBL_RC_ACT: where OFFBOARD goes when the setpoint stream stops."""
        choice = int(params.get("COM_OBL_RC_ACT")) if self.flavor == modes.PX4 else 5
        return PX4_OFFBOARD_LOSS_MODES.get(choice, "HOLD")


# PX4 1.15 COM_OBL_RC_ACT: 0 Position, 1 Altitude, 2 Manual, 3 Return, 4 Land, 5 Hold,
# 6 Terminate, 7 Disarm (the last two are modelled as LAND: the fake has no termination).
PX4_OFFBOARD_LOSS_MODES = {0: "POSCTL", 1: "ALTCTL", 2: "STABILIZED", 3: "RTL", 4: "LAND",
                           5: "HOLD", 6: "LAND", 7: "LAND"}
# Modes that a pilot flies with sticks: with no RC (there is none in SITL) PX4 cannot run them
# ("Matching flight task was not able to run") and the vehicle descends at MPC_LAND_SPEED
# while the heartbeat keeps the mode (measured: 0.65 m/s down in POSCTL after offboard loss).
MANUAL_MODES = frozenset({"POSCTL", "ALTCTL", "MANUAL", "STABILIZED", "ACRO",
                          "STABILIZE", "ALT_HOLD", "POSHOLD"})

PX4_PROFILE = Profile(
    flavor=modes.PX4,
    autopilot=mavlink.MAV_AUTOPILOT_PX4,
    version=1 << 24 | 15 << 16 | 2 << 8 | 0xFF,
    param_encoding=mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
    boot_mode="HOLD",
    hold_mode="HOLD",
    setpoint_mode="OFFBOARD",
    # Measured: PX4 arms after an auto-land (it is in HOLD then) and in RTL on the ground.
    no_arm_modes=frozenset(),
    after_landing_mode="HOLD",
    position_modes=frozenset({"HOLD", "AUTO", "RTL", "TAKEOFF", "POSCTL", "OFFBOARD"}),
    refused=mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
    unknown_mode=mavlink.MAV_RESULT_UNSUPPORTED,
    set_mode_ack_command=mavlink.MAV_CMD_DO_SET_MODE,
    texts=Texts(
        arm_denied="Arming denied: ",
        not_ready="Arming denied: Resolve system health failures first",
        early="Arming denied: Resolve system health failures first",
        boot=("Preflight Fail: vertical velocity unstable",),
        mode_not_armable="Arming denied: not possible in {mode}",
        armed="Armed by external command",
        disarmed="Disarmed by external command",
        landed="Landing detected",
        landed_disarm="Disarmed by landing",
        preflight_disarm="Disarmed by auto preflight disarming",
    ),
    mode_refusal_says=True,
    first_mission_seq=0,
    mission_capacity=500,
    mission_end_hold=True,
    auto_needs_takeoff_on_ground=False,
    takeoff_mode=True,
    takeoff_alt_amsl=True,
    takeoff_alt=ParamRef("MIS_TAKEOFF_ALT", fallback=2.5),
    takeoff_alt_default_m=2.5,
    setpoints_need_armed=False,
    ground_setpoints_need_takeoff=False,
    reposition_mode="HOLD",
    land_speed=ParamRef("MPC_LAND_SPEED", fallback=0.7),
    rtl_alt=ParamRef("RTL_RETURN_ALT", fallback=30.0),
    cruise=ParamRef("MPC_XY_CRUISE", fallback=5.0),
    acceptance_radius=ParamRef("NAV_ACC_RAD", fallback=2.0),
    preflight_disarm=ParamRef("COM_DISARM_PRFLT", fallback=10.0),
    landed_disarm=ParamRef("COM_DISARM_LAND", fallback=2.0),
    landed_disarm_s=2.0,
    statustext_chunks=True,
    setpoint_timeout=ParamRef("COM_OF_LOSS_T", fallback=1.0),
    velocity_timeout=None,
    gcs_timeout=ParamRef("COM_DL_LOSS_T", fallback=10.0),
    gcs_enable="NAV_DLL_ACT",
    setpoint_limits=KinematicRefs(
        speed_xy=ParamRef("MPC_XY_VEL_MAX", fallback=12.0),
        accel_xy=ParamRef("MPC_ACC_HOR_MAX", fallback=5.0),
        climb=ParamRef("MPC_Z_VEL_MAX_UP", fallback=3.0),
        descent=ParamRef("MPC_Z_VEL_MAX_DN", fallback=1.5),
        yaw_rate_deg_s=ParamRef("MC_YAWRATE_MAX", fallback=200.0),
        tilt_deg=ParamRef("MPC_TILTMAX_AIR", fallback=45.0),
    ),
    auto_limits=KinematicRefs(
        speed_xy=ParamRef("MPC_XY_VEL_MAX", fallback=12.0),
        accel_xy=ParamRef("MPC_ACC_HOR", fallback=3.0),
        climb=ParamRef("MPC_Z_VEL_MAX_UP", fallback=3.0),
        descent=ParamRef("MPC_Z_VEL_MAX_DN", fallback=1.5),
        yaw_rate_deg_s=ParamRef("MPC_YAWRAUTO_MAX", fallback=45.0),
        tilt_deg=ParamRef("MPC_TILTMAX_AIR", fallback=45.0),
    ),
    default_ready_after_s=35.0,
    gps_fix_type=mavlink.GPS_FIX_TYPE_3D_FIX,
    gps_at=0.0,
    prearm_at=1.0,
    prearm_in_present=False,
    home_at=0.0,
    home_announced=False,
    modes_wait_for_ready=False,
    manual_modes_need_rc=True,
    auto_flag_modes=frozenset({"AUTO", "RTL", "LAND", "TAKEOFF", "HOLD"}),
    active_when_armed=True,
    # Measured on PX4 SIH's GCS link (mavlink normal mode plus px4-rc.mavlink): HEARTBEAT 1 Hz,
    # LOCAL_POSITION_NED / GLOBAL_POSITION_INT / ATTITUDE 50 Hz (10 Hz here: see the README),
    # GPS_RAW_INT 5, VFR_HUD 4, SYS_STATUS / EXTENDED_SYS_STATE / MISSION_CURRENT 1,
    # HOME_POSITION / BATTERY_STATUS 0.5, PING 0.1.
    default_streams_s={
        mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.1,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.1,
        mavlink.MAVLINK_MSG_ID_ATTITUDE: 0.1,
        mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 0.2,
        mavlink.MAVLINK_MSG_ID_VFR_HUD: 0.25,
        mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
        mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
        mavlink.MAVLINK_MSG_ID_HOME_POSITION: 2.0,
        mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 2.0,
        mavlink.MAVLINK_MSG_ID_PING: 10.0,
    },
    ekf_status_report=False,
    stream_groups=False,
    pushes_mission_current=True,
    nan_aborts={},
)

_AP_SPEED = ParamRef("WPNAV_SPEED", 0.01, fallback=10.0)
ARDUCOPTER_PROFILE = Profile(
    flavor=modes.ARDUPILOT,
    autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
    version=4 << 24 | 7 << 16 | 0 << 8 | 0,  # 4.7.0-dev
    param_encoding=mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST,
    boot_mode="STABILIZE",
    hold_mode="LOITER",
    setpoint_mode="GUIDED",
    no_arm_modes=frozenset({"AUTO", "RTL", "LAND", "BRAKE"}),
    after_landing_mode=None,  # ArduCopter stays in LAND (where it cannot arm)
    position_modes=frozenset({"GUIDED", "LOITER", "AUTO", "RTL", "POSHOLD", "BRAKE"}),
    refused=mavlink.MAV_RESULT_FAILED,
    unknown_mode=mavlink.MAV_RESULT_FAILED,
    set_mode_ack_command=mavlink.MAVLINK_MSG_ID_SET_MODE,
    texts=Texts(
        arm_denied="PreArm: ",
        not_ready="PreArm: Need Position Estimate",
        early="PreArm: AHRS: waiting for home",
        boot=(),
        mode_not_armable="Arm: {mode} mode not armable",  # measured: "Arm: BRAKE mode not armable"
        armed="Arming motors",
        disarmed="Disarming motors",
        landed="Land complete",
        landed_disarm="Disarming motors",
        preflight_disarm="Disarming motors",
    ),
    mode_refusal_says=False,
    first_mission_seq=1,
    mission_capacity=700,
    mission_end_hold=False,
    auto_needs_takeoff_on_ground=True,
    takeoff_mode=False,
    takeoff_alt_amsl=False,
    takeoff_alt=None,
    takeoff_alt_default_m=2.5,
    setpoints_need_armed=True,
    ground_setpoints_need_takeoff=True,
    reposition_mode="GUIDED",
    land_speed=ParamRef("LAND_SPEED", 0.01, fallback=0.5),
    rtl_alt=ParamRef("RTL_ALT", 0.01, fallback=15.0),
    cruise=_AP_SPEED,
    acceptance_radius=ParamRef("WPNAV_RADIUS", 0.01, fallback=2.0),
    preflight_disarm=ParamRef("DISARM_DELAY", fallback=10.0),
    # ArduCopter disarms once land_complete is set, about 1 s of land detection after touchdown.
    landed_disarm=None,
    landed_disarm_s=1.0,
    statustext_chunks=False,
    setpoint_timeout=None,
    velocity_timeout=ParamRef("GUID_TIMEOUT", fallback=3.0),
    gcs_timeout=ParamRef("FS_GCS_TIMEOUT", fallback=5.0),
    gcs_enable="FS_GCS_ENABLE",
    setpoint_limits=KinematicRefs(
        speed_xy=_AP_SPEED,
        accel_xy=ParamRef("WPNAV_ACCEL", 0.01, fallback=2.5),
        climb=ParamRef("WPNAV_SPEED_UP", 0.01, fallback=2.5),
        descent=ParamRef("WPNAV_SPEED_DN", 0.01, fallback=1.5),
        yaw_rate_deg_s=ParamRef("ATC_SLEW_YAW", 0.01, fallback=60.0),
        tilt_deg=ParamRef("ANGLE_MAX", 0.01, fallback=30.0),
    ),
    auto_limits=KinematicRefs(
        speed_xy=_AP_SPEED,
        accel_xy=ParamRef("WPNAV_ACCEL", 0.01, fallback=2.5),
        climb=ParamRef("WPNAV_SPEED_UP", 0.01, fallback=2.5),
        descent=ParamRef("WPNAV_SPEED_DN", 0.01, fallback=1.5),
        yaw_rate_deg_s=ParamRef("ATC_SLEW_YAW", 0.01, fallback=60.0),
        tilt_deg=ParamRef("ANGLE_MAX", 0.01, fallback=30.0),
    ),
    default_ready_after_s=44.0,
    gps_fix_type=mavlink.GPS_FIX_TYPE_RTK_FIXED,
    gps_at=0.22,
    prearm_at=0.53,
    prearm_in_present=True,
    home_at=0.45,
    home_announced=True,
    modes_wait_for_ready=True,
    manual_modes_need_rc=False,
    auto_flag_modes=frozenset(),
    active_when_armed=False,
    # Measured: with copter.parm's stream rates (MAVn_* = 0) ArduCopter sends only HEARTBEAT,
    # STATUSTEXT, PARAM_VALUE changes, a TIMESYNC request every 10 s and HOME_POSITION when home
    # is set; everything else only when asked (REQUEST_DATA_STREAM, SET_MESSAGE_INTERVAL).
    default_streams_s={
        mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
        mavlink.MAVLINK_MSG_ID_TIMESYNC: 10.0,
    },
    ekf_status_report=True,
    stream_groups=True,
    pushes_mission_current=False,
    nan_aborts={
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM: frozenset({1, 2}),
        mavlink.MAV_CMD_NAV_TAKEOFF: frozenset({1, 2, 3, 4, 5, 6, 7}),
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: frozenset({1, 2, 3, 4, 5, 6, 7}),
        mavlink.MAV_CMD_MISSION_START: frozenset({1, 2}),
    },
    signing=ARDUPILOT_SIGNING,
)

# PX4 after v1.15 (mavlink_sign_control.cpp): the same vehicle, with MAVLink signing
PX4_SIGNING_PROFILE = dataclasses.replace(PX4_PROFILE, version=1 << 24 | 16 << 16 | 0 << 8 | 0xFF,
                                          signing=PX4_SIGNING)

PROFILES = {modes.PX4: PX4_PROFILE, modes.ARDUPILOT: ARDUCOPTER_PROFILE, "px4-signing": PX4_SIGNING_PROFILE}


def profile_for(flavor: str) -> Profile:
    """The profile of `flavor`: "px4" (v1.15), "ardupilot", or "px4-signing" (PX4 after v1.15)."""
    try:
        return PROFILES[flavor]
    except KeyError:
        raise ValueError(f"flavor must be one of {tuple(PROFILES)}, got {flavor!r}") from None


def tilt_accel_m_s2(tilt_deg: float) -> float:
    """The horizontal acceleration a multirotor reaches at `tilt_deg` of tilt: g tan(tilt)."""
    return GRAVITY_M_S2 * math.tan(math.radians(min(max(tilt_deg, 1.0), 89.0)))
