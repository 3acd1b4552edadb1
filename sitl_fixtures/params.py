"""A small, realistic parameter set per flavour and its wire encoding.

PX4 sends integer parameters byte-wise in the float field of PARAM_VALUE
(MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE); ArduPilot casts them to float
(PARAM_ENCODE_C_CAST). The fake does the same, and reads a few parameters
back for its own behaviour (timeouts, altitudes, speeds): see `Params.get`.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_fixtures.modes import PX4

FLOAT = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32
INT8 = mavlink.MAV_PARAM_TYPE_INT8
INT16 = mavlink.MAV_PARAM_TYPE_INT16


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name (<= 16 chars), MAV_PARAM_TYPE, default, allowed [min, max]."""

    name: str
    kind: int
    default: float
    minimum: float
    maximum: float


PX4_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("COM_OF_LOSS_T", FLOAT, 0.5, 0.0, 60.0),
    ParamSpec("COM_OBL_RC_ACT", INT32, 5, 0, 7),
    ParamSpec("COM_DISARM_PRFLT", FLOAT, 10.0, -1.0, 20.0),
    ParamSpec("COM_DL_LOSS_T", INT32, 10, 5, 300),
    ParamSpec("NAV_DLL_ACT", INT32, 0, 0, 6),
    ParamSpec("MIS_TAKEOFF_ALT", FLOAT, 2.5, 0.0, 80.0),
    ParamSpec("MPC_XY_CRUISE", FLOAT, 5.0, 3.0, 20.0),
    ParamSpec("MPC_XY_VEL_MAX", FLOAT, 12.0, 0.0, 20.0),
    ParamSpec("MPC_Z_VEL_MAX_UP", FLOAT, 3.0, 0.5, 8.0),
    ParamSpec("MPC_LAND_SPEED", FLOAT, 0.7, 0.6, 3.0),
    ParamSpec("NAV_ACC_RAD", FLOAT, 2.0, 0.05, 200.0),
    ParamSpec("RTL_RETURN_ALT", FLOAT, 30.0, 0.0, 150.0),
    ParamSpec("SYS_AUTOSTART", INT32, 4001, 0, 9999999),
    ParamSpec("MAV_SYS_ID", INT32, 1, 1, 250),
)

ARDUPILOT_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("WPNAV_SPEED", FLOAT, 1000.0, 10.0, 2000.0),
    ParamSpec("WPNAV_SPEED_UP", FLOAT, 250.0, 10.0, 1000.0),
    ParamSpec("WPNAV_RADIUS", FLOAT, 200.0, 5.0, 1000.0),
    ParamSpec("LAND_SPEED", FLOAT, 50.0, 30.0, 200.0),
    ParamSpec("RTL_ALT", FLOAT, 1500.0, 200.0, 300000.0),
    ParamSpec("DISARM_DELAY", INT8, 10, 0, 127),
    ParamSpec("FS_GCS_ENABLE", INT8, 0, 0, 7),
    ParamSpec("FS_GCS_TIMEOUT", FLOAT, 5.0, 2.0, 120.0),
    ParamSpec("GUID_TIMEOUT", FLOAT, 3.0, 0.1, 5.0),
    ParamSpec("FRAME_CLASS", INT8, 1, 0, 15),
    ParamSpec("SYSID_THISMAV", INT16, 1, 1, 255),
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

    def __init__(self, flavor: str) -> None:
        self.flavor = flavor
        self.specs = PX4_PARAMS if flavor == PX4 else ARDUPILOT_PARAMS
        self._index = {spec.name: i for i, spec in enumerate(self.specs)}
        self._values = [float(spec.default) for spec in self.specs]

    def __len__(self) -> int:
        return len(self.specs)

    def index_of(self, name: str) -> int | None:
        """The index of `name`, or None when the flavour has no such parameter."""
        return self._index.get(name)

    def get(self, name: str) -> float:
        """The current value of `name` (KeyError for names not in the table: a fake bug)."""
        return self._values[self._index[name]]

    def set(self, index: int, value: float) -> bool:
        """Store `value` if it is finite and within the parameter's range; True when stored."""
        spec = self.specs[index]
        if not spec.minimum <= value <= spec.maximum:
            return False
        self._values[index] = float(round(value)) if spec.kind != FLOAT else float(value)
        return True

    def value_message(self, index: int) -> mavlink.MAVLink_param_value_message:
        """The PARAM_VALUE message reporting parameter `index`."""
        spec = self.specs[index]
        wire = encode_value(self.flavor, spec.kind, self._values[index])
        return mavlink.MAVLink_param_value_message(
            spec.name.encode("ascii"), wire, spec.kind, len(self.specs), index
        )
