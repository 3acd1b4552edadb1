"""The MAVLink parameter protocol: read parameters by name, set them with read-back.

- Read: PARAM_REQUEST_READ by name (``param_index = -1``); the answer is the
  PARAM_VALUE whose ``param_id`` matches, from the vehicle's own system and
  component id (a router may carry other vehicles and GCSs). Several names are
  requested at once and the silent ones asked again, so reading eight
  parameters costs one round trip, not eight. A name the vehicle does not
  have gets no answer (or a PARAM_ERROR): :class:`ParameterNotFound` names it.
- Set: PARAM_SET, then wait for the PARAM_VALUE the vehicle echoes and compare
  it with what was asked (float32 precision); a different value or no echo is
  :class:`ParameterSetFailed` with both values.
- Encoding of integer parameters in the float field: PX4 copies the integer's
  bytes into the float (AUTOPILOT_VERSION capability
  MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE), ArduPilot converts the value
  (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST). :meth:`ParamClient.encoding`
  asks AUTOPILOT_VERSION once and falls back to the flavour's convention.
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Literal

from gcs.link import commands
from gcs.link.connection import VehicleLink
from gcs.link.errors import CommandDenied, CommandTimeout, ParameterNotFound, ParameterSetFailed

Encoding = Literal["bytewise", "c_cast"]

MAV_PARAM_TYPE_REAL32 = 9
MAV_PARAM_TYPE_REAL64 = 10
MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE = 16
MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST = 131072
MSG_ID_AUTOPILOT_VERSION = 148
MAV_PARAM_ERROR_DOES_NOT_EXIST = 1

# MAV_PARAM_TYPE -> struct format of the integer types that fit the 4-byte float field
_INT_FORMATS = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}


def encode_param(value: float, param_type: int, encoding: Encoding) -> float:
    """The float to put in PARAM_SET.param_value for ``value`` of MAV_PARAM_TYPE ``param_type``."""
    fmt = _INT_FORMATS.get(param_type)
    if fmt is None:
        return float(value)
    if not (math.isfinite(value) and float(value).is_integer()):
        raise ValueError(f"parameter of integer type {param_type} needs an integer value, got {value}")
    if encoding == "c_cast":
        return float(value)
    raw = struct.pack(fmt, int(value)).ljust(4, b"\0")
    return struct.unpack("<f", raw)[0]


def decode_param(wire: float, param_type: int, encoding: Encoding) -> float:
    """The value carried by PARAM_VALUE.param_value ``wire`` of MAV_PARAM_TYPE ``param_type``."""
    fmt = _INT_FORMATS.get(param_type)
    if fmt is None:
        return float(wire)
    if encoding == "c_cast":
        return float(round(wire))
    raw = struct.pack("<f", wire)
    return float(struct.unpack(fmt, raw[: struct.calcsize(fmt)])[0])


@dataclass(frozen=True)
class ParamValue:
    """One parameter as the vehicle reported it; ``value`` is decoded (integers as whole floats)."""

    name: str
    value: float
    param_type: int
    index: int
    count: int

    @property
    def is_integer(self) -> bool:
        return self.param_type in _INT_FORMATS


def _param_id(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0]


class ParamClient:
    """Parameter reads and writes on ``link``'s vehicle (after its first heartbeat).

    ``timeout_s`` per attempt, ``retries`` attempts in all; ``encoding`` overrides
    what AUTOPILOT_VERSION (or the flavour) says.
    """

    def __init__(
        self, link: VehicleLink, *, timeout_s: float = 0.5, retries: int = 4, encoding: Encoding | None = None
    ) -> None:
        if timeout_s <= 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        if retries < 1:
            raise ValueError(f"retries must be >= 1, got {retries}")
        self.link = link
        self.timeout_s = timeout_s
        self.retries = retries
        self._encoding = encoding

    # encoding -----------------------------------------------------------------------
    def encoding(self) -> Encoding:
        """How the vehicle puts integers in the float field, from AUTOPILOT_VERSION.capabilities;
        the flavour's convention (PX4 byte-wise, ArduPilot C cast) when it does not answer."""
        if self._encoding is None:
            self._encoding = self._encoding_from_version() or self.link.flavor.param_encoding
        return self._encoding

    def _encoding_from_version(self) -> Encoding | None:
        link = self.link
        sysid, compid = link.target_system, link.target_component

        def is_version(msg: Any) -> bool:
            return msg.get_type() == "AUTOPILOT_VERSION" and msg.get_srcSystem() == sysid \
                and msg.get_srcComponent() == compid

        with link.expect(is_version) as versions:
            try:
                commands.send_command_long(link, commands.MAV_CMD_REQUEST_MESSAGE, (MSG_ID_AUTOPILOT_VERSION,),
                                           timeout_s=self.timeout_s, retries=2)
            except (CommandDenied, CommandTimeout):
                return None
            msg = versions.get(self.timeout_s)
        if msg is None:
            return None
        caps = int(msg.capabilities)
        if caps & MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE:
            return "bytewise"
        if caps & MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST:
            return "c_cast"
        return None

    # reading ------------------------------------------------------------------------
    def read(self, name: str) -> ParamValue:
        """Parameter ``name``; raises :class:`ParameterNotFound` naming it."""
        found = self.read_many([name])
        return found[name]

    def read_many(self, names: Iterable[str], *, missing_ok: bool = False) -> dict[str, ParamValue]:
        """Every parameter of ``names``, requested together; absent names are left out with
        ``missing_ok``, else the first raises :class:`ParameterNotFound`."""
        wanted = list(dict.fromkeys(_check_name(n) for n in names))
        link = self.link
        sysid, compid = link.target_system, link.target_component
        encoding = self.encoding()
        found: dict[str, ParamValue] = {}
        refused: dict[str, str] = {}

        def is_answer(msg: Any) -> bool:
            kind = msg.get_type()
            return kind in ("PARAM_VALUE", "PARAM_ERROR") and msg.get_srcSystem() == sysid \
                and msg.get_srcComponent() == compid and _param_id(msg.param_id) in wanted

        with link.expect(is_answer) as answers:
            for _attempt in range(self.retries):
                pending = [n for n in wanted if n not in found and n not in refused]
                if not pending:
                    break
                for name in pending:
                    link.send(link.mav.param_request_read_encode(sysid, compid, name.encode("ascii"), -1))
                deadline = time.monotonic() + self.timeout_s
                while any(n not in found and n not in refused for n in wanted):
                    msg = answers.get(deadline - time.monotonic())
                    if msg is None:
                        break
                    name = _param_id(msg.param_id)
                    if msg.get_type() == "PARAM_ERROR":
                        if int(msg.error) == MAV_PARAM_ERROR_DOES_NOT_EXIST:
                            refused[name] = "the vehicle answered PARAM_ERROR DOES_NOT_EXIST"
                        continue
                    found[name] = ParamValue(
                        name=name, value=decode_param(float(msg.param_value), int(msg.param_type), encoding),
                        param_type=int(msg.param_type), index=int(msg.param_index), count=int(msg.param_count),
                    )
        if not missing_ok:
            for name in wanted:
                if name not in found:
                    raise ParameterNotFound(name, attempts=self.retries, timeout_s=self.timeout_s,
                                            detail=refused.get(name, ""))
        return found

    # writing ------------------------------------------------------------------------
    def set(self, name: str, value: float) -> ParamValue:
        """Set ``name`` to ``value`` and return the echoed PARAM_VALUE once it reads ``value``.

        The parameter's type comes from a read first (PARAM_SET must carry it).
        Raises :class:`ParameterNotFound` or :class:`ParameterSetFailed` (both values named).
        """
        if not math.isfinite(value):
            raise ValueError(f"parameter {name} must be set to a finite value, got {value}")
        current = self.read(name)
        if current.is_integer and not float(value).is_integer():
            raise ValueError(f"parameter {name} is an integer parameter, got {value}")
        link = self.link
        sysid, compid = link.target_system, link.target_component
        encoding = self.encoding()
        wire = encode_param(value, current.param_type, encoding)
        last: float | None = None

        def is_echo(msg: Any) -> bool:
            return msg.get_type() == "PARAM_VALUE" and msg.get_srcSystem() == sysid \
                and msg.get_srcComponent() == compid and _param_id(msg.param_id) == name

        with link.expect(is_echo) as echoes:
            for _attempt in range(self.retries):
                link.send(link.mav.param_set_encode(sysid, compid, name.encode("ascii"), wire, current.param_type))
                deadline = time.monotonic() + self.timeout_s
                while True:
                    msg = echoes.get(deadline - time.monotonic())
                    if msg is None:
                        break
                    got = decode_param(float(msg.param_value), int(msg.param_type), encoding)
                    last = got
                    if _same(got, value, integer=current.is_integer):
                        return ParamValue(name, got, int(msg.param_type), int(msg.param_index), int(msg.param_count))
        raise ParameterSetFailed(name, requested=value, actual=last,
                                 detail=f"{self.retries} PARAM_SET of {self.timeout_s:.2f} s each")


def _same(got: float, wanted: float, *, integer: bool) -> bool:
    if integer:
        return got == wanted
    # the wire carries float32: compare at its precision
    return abs(got - wanted) <= 1e-6 * max(1.0, abs(wanted))


def _check_name(name: str) -> str:
    if not (1 <= len(name) <= 16) or not name.isascii():
        raise ValueError(f"a MAVLink parameter name is 1-16 ASCII characters, got {name!r}")
    return name
