"""A small, realistic parameter set per flavour and its wire encoding.

PX4 sends integer parameters byte-wise in the float field of PARAM_VALUE
(MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE); ArduPilot casts them to float
(PARAM_ENCODE_C_CAST). The fake does the same, and reads a few parameters
back for its own behaviour (timeouts, altitudes, speeds): see `Params.get`.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_fixtures.errors import ConfigError
from sitl_fixtures.modes import PX4

FLOAT = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32
INT8 = mavlink.MAV_PARAM_TYPE_INT8
INT16 = mavlink.MAV_PARAM_TYPE_INT16


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name (<= 16 chars), MAV_PARAM_TYPE and default (read back from the real SITL)."""

    name: str
    kind: int
    default: float


# Integer ranges of the MAV_PARAM_TYPEs: ArduPilot saturates a PARAM_SET to them
# (measured: DISARM_DELAY, an INT8, set to 500 reads back 127).
INT_RANGES = {INT8: (-128, 127), INT16: (-32768, 32767), INT32: (-(2**31), 2**31 - 1)}

PX4_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("COM_OF_LOSS_T", FLOAT, 1.0),
    ParamSpec("COM_OBL_RC_ACT", INT32, 0),
    ParamSpec("COM_DISARM_PRFLT", FLOAT, 10.0),
    ParamSpec("COM_DISARM_LAND", FLOAT, 2.0),
    ParamSpec("COM_DL_LOSS_T", INT32, 10),
    ParamSpec("NAV_DLL_ACT", INT32, 0),
    ParamSpec("MIS_TAKEOFF_ALT", FLOAT, 2.5),
    ParamSpec("MPC_XY_CRUISE", FLOAT, 5.0),
    ParamSpec("MPC_XY_VEL_MAX", FLOAT, 12.0),
    ParamSpec("MPC_ACC_HOR", FLOAT, 3.0),
    ParamSpec("MPC_ACC_HOR_MAX", FLOAT, 5.0),
    ParamSpec("MPC_JERK_AUTO", FLOAT, 4.0),
    ParamSpec("MPC_TILTMAX_AIR", FLOAT, 45.0),
    ParamSpec("MPC_YAWRAUTO_MAX", FLOAT, 45.0),
    ParamSpec("MC_YAWRATE_MAX", FLOAT, 200.0),
    ParamSpec("MPC_Z_VEL_MAX_UP", FLOAT, 3.0),
    ParamSpec("MPC_Z_VEL_MAX_DN", FLOAT, 1.5),
    ParamSpec("MPC_LAND_SPEED", FLOAT, 0.7),
    ParamSpec("NAV_ACC_RAD", FLOAT, 2.0),
    ParamSpec("RTL_RETURN_ALT", FLOAT, 30.0),
    ParamSpec("SYS_AUTOSTART", INT32, 10040),
    # SIH's airframe: linear drag F = -SIH_KDV v on SIH_MASS kg (the real SIH's KDV is 1.0; the
    # fake's is its drag_per_s times the mass, 0 unless given, and its physics read it live)
    ParamSpec("SIH_MASS", FLOAT, 1.0),
    ParamSpec("SIH_KDV", FLOAT, 0.0),
    ParamSpec("MAV_SYS_ID", INT32, 1),
)

# ArduCopter 4.7 names its stream rates MAVn_* (older releases: SRn_*); all 0 in SITL with
# copter.parm (measured). The fake has one link, modelled as the first MAVLink port: MAV1_.
STREAM_RATE_PARAMS = ("MAV1_RAW_SENS", "MAV1_EXT_STAT", "MAV1_RC_CHAN", "MAV1_RAW_CTRL",
                      "MAV1_POSITION", "MAV1_EXTRA1", "MAV1_EXTRA2", "MAV1_EXTRA3")

ARDUPILOT_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("WPNAV_SPEED", FLOAT, 1000.0),
    ParamSpec("WPNAV_ACCEL", FLOAT, 250.0),
    ParamSpec("WPNAV_SPEED_UP", FLOAT, 250.0),
    ParamSpec("WPNAV_SPEED_DN", FLOAT, 150.0),
    ParamSpec("WPNAV_RADIUS", FLOAT, 200.0),
    ParamSpec("ANGLE_MAX", INT16, 3000),
    ParamSpec("ATC_SLEW_YAW", FLOAT, 6000.0),
    # deg/s, 0 = no limit: ArduCopter SITL reads it back as 0 (the yaw is bounded by ATC_SLEW_YAW).
    # Absent, every limits read (each flight's preflight check) waited out its retries for it.
    ParamSpec("ATC_RATE_Y_MAX", FLOAT, 0.0),
    ParamSpec("LAND_SPEED", INT16, 50),
    ParamSpec("RTL_ALT", INT32, 1500),
    ParamSpec("DISARM_DELAY", INT8, 10),
    ParamSpec("FS_GCS_ENABLE", INT8, 0),
    ParamSpec("FS_GCS_TIMEOUT", FLOAT, 5.0),
    ParamSpec("GUID_TIMEOUT", FLOAT, 3.0),
    ParamSpec("WP_YAW_BEHAVIOR", INT8, 2),
    ParamSpec("FRAME_CLASS", INT8, 1),
    ParamSpec("MAV_SYSID", INT16, 1),
    *(ParamSpec(name, INT16, 0) for name in STREAM_RATE_PARAMS),
)


def encode_value(flavor: str, kind: int, value: float) -> float:
    """The float put on the wire for `value` of type `kind` (byte-wise for PX4 integers)."""
    if kind == FLOAT or flavor != PX4:
        return float(value)
    return struct.unpack("<f", struct.pack("<i", int(value)))[0]


def decode_value(flavor: str, kind: int, wire: float) -> float:
    """The value carried by a PARAM_SET float field of type `kind`."""
    if kind == FLOAT or flavor != PX4:
        return float(wire)
    return float(struct.unpack("<i", struct.pack("<f", wire))[0])


class Params:
    """The live parameter table of one fake vehicle."""

    def __init__(self, flavor: str, *, system_id: int = 1) -> None:
        self.flavor = flavor
        self.specs = PX4_PARAMS if flavor == PX4 else ARDUPILOT_PARAMS
        self._index = {spec.name: i for i, spec in enumerate(self.specs)}
        self._values = [float(spec.default) for spec in self.specs]
        sysid = self._index["MAV_SYS_ID" if flavor == PX4 else "MAV_SYSID"]
        self._values[sysid] = float(system_id)

    def __len__(self) -> int:
        return len(self.specs)

    def index_of(self, name: str) -> int | None:
        """The index of `name`, or None when the flavour has no such parameter."""
        return self._index.get(name)

    def get(self, name: str) -> float:
        """The current value of `name` (KeyError for names not in the table: a fake bug)."""
        return self._values[self._index[name]]

    def has(self, name: str) -> bool:
        """Whether the flavour has parameter `name`."""
        return name in self._index

    def set(self, index: int, value: float) -> bool:
        """Store `value` as the real firmware does a PARAM_SET; True when stored.

        Neither autopilot checks a parameter's documented range on PARAM_SET
        (measured: PX4 took MPC_XY_VEL_MAX 100, ArduCopter WPNAV_SPEED 50000).
        PX4 stores even NaN (measured); ArduPilot ignores NaN and inf (its
        GCS_Param::handle_param_set returns on them) and saturates integers to
        their type (measured: INT8 DISARM_DELAY 500 reads back 127).
        """
        spec = self.specs[index]
        value = float(value)
        if spec.kind == FLOAT:
            if not math.isfinite(value) and self.flavor != PX4:
                return False
            self._values[index] = value
            return True
        if not math.isfinite(value):
            return False
        low, high = INT_RANGES.get(spec.kind, INT_RANGES[INT32])
        self._values[index] = float(min(max(round(value), low), high))
        return True

    def set_by_name(self, name: str, value: float) -> None:
        """Set `name` (ConfigError for a name the flavour does not have, or a refused value)."""
        index = self.index_of(name)
        if index is None:
            raise ConfigError(f"the {self.flavor} fake has no parameter {name!r}")
        if not self.set(index, value):
            raise ConfigError(f"parameter {name} cannot be set to {value!r}")

    def value_message(self, index: int) -> mavlink.MAVLink_param_value_message:
        """The PARAM_VALUE message reporting parameter `index`."""
        spec = self.specs[index]
        wire = encode_value(self.flavor, spec.kind, self._values[index])
        return mavlink.MAVLink_param_value_message(
            spec.name.encode("ascii"), wire, spec.kind, len(self.specs), index
        )
