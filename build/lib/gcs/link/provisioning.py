"""Giving a vehicle its signing key: SETUP_SIGNING while disarmed, then proof that it signs.

:func:`provision` sends SETUP_SIGNING to an ArduPilot (or PX4 after v1.15) vehicle over the
link the operator trusts and waits for a packet signed with the new key; PX4 v1.15 and
earlier have no signing and :class:`~gcs.link.signing.SigningUnsupported` says so, naming
the firmware version :func:`read_autopilot_version` read.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs.link import commands
from gcs.link.errors import CommandDenied, CommandTimeout
from gcs.link.signing import (
    SignedMAVLink,
    SigningConfig,
    SigningError,
    SigningUnsupported,
    check_key,
    is_signed_packet,
    now_ticks,
)

if TYPE_CHECKING:
    from gcs.link.connection import VehicleLink


def autopilot_version_text(version: int | None) -> str:
    """``flight_sw_version`` as "1.15.2" (None: "unknown version")."""
    if not version:
        return "unknown version"
    return f"{version >> 24 & 0xFF}.{version >> 16 & 0xFF}.{version >> 8 & 0xFF}"


def version_signs(version: int | None, unsigned_through: tuple[int, int]) -> bool:
    """Whether firmware ``version`` (flight_sw_version) is past ``unsigned_through`` (major, minor),
    the last version without signing (PX4: (1, 15)); an unknown version counts as unsigned."""
    if not version:
        return False
    return (version >> 24 & 0xFF, version >> 16 & 0xFF) > unsigned_through


def unsupported_message(autopilot: str, version: int | None, unsigned_through: tuple[int, int]) -> str:
    major, minor = unsigned_through
    return (f"{autopilot} {autopilot_version_text(version)} has no MAVLink 2 message signing ({autopilot} "
            f"added it after v{major}.{minor}): it cannot be provisioned and would accept unsigned commands; "
            "fly it unsigned on a link you trust, or update its firmware")


def provision(
    link: VehicleLink,
    key: bytes | SigningConfig,
    *,
    initial_timestamp: int | None = None,
    timeout_s: float = 5.0,
    version_fn: Callable[..., int | None] | None = None,
) -> None:
    """Give the vehicle ``key`` with SETUP_SIGNING over ``link`` (the trusted one), then prove it.

    ``link`` is unsigned when the vehicle has no key yet (ArduPilot also accepts unsigned
    packets on its USB link, channel 0, whatever its key), or signs with the vehicle's
    current key to change it. Raises :class:`SigningUnsupported` for
    PX4 v1.15 and earlier (naming the version), :class:`SigningError` when the vehicle is
    armed (ArduPilot refuses: "Won't setup signing when armed") or when no packet signed
    with ``key`` comes back within ``timeout_s``. On success the link itself signs with
    ``key`` from then on.
    """
    config = key if isinstance(key, SigningConfig) else SigningConfig(key=check_key(key))
    key = config.key
    state = link.wait_heartbeat(timeout_s=timeout_s)
    flavor = link.flavor
    if flavor.unsigned_through is not None:
        version = (version_fn or read_autopilot_version)(link, timeout_s=timeout_s)
        if not version_signs(version, flavor.unsigned_through):
            raise SigningUnsupported(unsupported_message(flavor.mode_table.autopilot, version,
                                                         flavor.unsigned_through))
    if state.armed:
        raise SigningError(
            f"the {flavor.mode_table.autopilot} vehicle is armed: SETUP_SIGNING is refused while armed "
            "(ArduPilot: \"Won't setup signing when armed\"); land and disarm, then provision"
        )
    stamp = now_ticks() if initial_timestamp is None else int(initial_timestamp)
    msg = link.mav.setup_signing_encode(link.target_system, link.target_component, key, stamp)
    deadline = time.monotonic() + timeout_s
    probe = SignedMAVLink(None, 255, 190)
    probe.configure(SigningConfig(key=key), start_ticks=0)
    proven = threading.Event()

    def check(m: Any) -> None:
        buf = bytes(m.get_msgbuf())
        if m.get_srcSystem() != link.target_system or not is_signed_packet(buf):
            return
        with contextlib.suppress(Exception):  # pymavlink raises bare MAVError on a bad packet
            if any(p.get_type() != "BAD_DATA" for p in probe.parse_buffer(buf) or []):
                proven.set()

    unsubscribe = link.subscribe(check)
    try:
        while not proven.is_set() and time.monotonic() < deadline:
            link.send(msg, tlog=False)  # the key, in clear: never into the .tlog
            proven.wait(min(1.0, max(deadline - time.monotonic(), 0.0)))
    finally:
        unsubscribe()
    if not proven.is_set():
        said = " | ".join(t for t in link.texts_since(deadline - timeout_s) if "sign" in t.lower())
        raise SigningError(
            f"no packet signed with the new key came back within {timeout_s:.1f} s of SETUP_SIGNING"
            + (f"; vehicle says: {said}" if said else "")
        )
    link.enable_signing(config)


def read_autopilot_version(link: VehicleLink, *, timeout_s: float = 3.0) -> int | None:
    """AUTOPILOT_VERSION.flight_sw_version of the vehicle on ``link`` (None: no answer)."""
    sysid, compid = link.target_system, link.target_component

    def is_version(m: Any) -> bool:
        return bool(m.get_type() == "AUTOPILOT_VERSION" and m.get_srcSystem() == sysid
                    and m.get_srcComponent() == compid)

    with link.expect(is_version) as versions:
        try:
            commands.send_command_long(link, commands.MAV_CMD_REQUEST_MESSAGE,
                                       (mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION,),
                                       timeout_s=min(timeout_s, 1.0), retries=2)
        except (CommandDenied, CommandTimeout):
            return None
        msg = versions.get(timeout_s)
    return None if msg is None else int(msg.flight_sw_version)
