"""COMMAND_LONG with retries and COMMAND_ACK matching; arming and mode changes on top of it.

Every call either returns the accepting COMMAND_ACK or raises: a negative
result is :class:`CommandDenied`, silence after every retry is
:class:`CommandTimeout` (nothing returns None for "timed out").
Retries resend the same command with ``confirmation`` incremented, as the
MAVLink command protocol asks; an IN_PROGRESS ack extends the wait.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

from gcs.link.connection import VehicleLink
from gcs.link.errors import CommandDenied, CommandTimeout, ModeChangeRejected
from gcs.link.flavors import Flavor

MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_MISSION_START = 300
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
MSG_ID_HEARTBEAT = 0
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_FAILED = 4
MAV_RESULT_IN_PROGRESS = 5

_COMMAND_NAMES = {
    MAV_CMD_NAV_TAKEOFF: "MAV_CMD_NAV_TAKEOFF",
    MAV_CMD_DO_SET_MODE: "MAV_CMD_DO_SET_MODE",
    MAV_CMD_MISSION_START: "MAV_CMD_MISSION_START",
    MAV_CMD_COMPONENT_ARM_DISARM: "MAV_CMD_COMPONENT_ARM_DISARM",
    MAV_CMD_SET_MESSAGE_INTERVAL: "MAV_CMD_SET_MESSAGE_INTERVAL",
}


def command_name(command: int) -> str:
    return _COMMAND_NAMES.get(command, f"MAV_CMD {command}")


def send_command_long(
    link: VehicleLink,
    command: int,
    params: tuple[float, ...] = (),
    *,
    timeout_s: float = 1.0,
    retries: int = 3,
    in_progress_timeout_s: float = 10.0,
) -> Any:
    """Send COMMAND_LONG ``command`` with up to 7 ``params``; return the ACCEPTED COMMAND_ACK.

    Waits ``timeout_s`` per attempt, ``retries`` attempts in all. Raises
    :class:`CommandDenied` (any result but ACCEPTED/IN_PROGRESS) or :class:`CommandTimeout`.
    """
    if len(params) > 7:
        raise ValueError(f"COMMAND_LONG takes at most 7 params, got {len(params)}")
    if retries < 1:
        raise ValueError(f"retries must be >= 1, got {retries}")
    full = tuple(float(p) for p in params) + (0.0,) * (7 - len(params))
    target_sys, target_comp = link.target_system, link.target_component
    name = command_name(command)

    def is_ack(msg: Any) -> bool:
        return (
            msg.get_type() == "COMMAND_ACK"
            and msg.command == command
            and msg.get_srcSystem() == target_sys
            and msg.get_srcComponent() == target_comp
            and getattr(msg, "target_system", 0) in (0, link.mav.srcSystem)
            # behind a router (MAVProxy) another GCS may send the same command: not our ack
            and getattr(msg, "target_component", 0) in (0, link.mav.srcComponent)
        )

    sent_at = time.monotonic()
    with link.expect(is_ack) as acks:
        for attempt in range(retries):
            link.send(link.mav.command_long_encode(target_sys, target_comp, command, attempt, *full))
            deadline = time.monotonic() + timeout_s
            while True:
                ack = acks.get(deadline - time.monotonic())
                if ack is None:
                    break
                if ack.result == MAV_RESULT_ACCEPTED:
                    return ack
                if ack.result == MAV_RESULT_IN_PROGRESS:
                    deadline = time.monotonic() + in_progress_timeout_s
                    continue
                raise CommandDenied(command, ack.result, name=name, attempt=attempt, reasons=_reasons(link, sent_at))
    raise CommandTimeout(command, attempts=retries, timeout_s=timeout_s, name=name)


def _reasons(link: VehicleLink, since_s: float, *, grace_s: float = 0.3) -> tuple[str, ...]:
    """The vehicle's STATUSTEXTs since ``since_s``; waits ``grace_s`` for one (they often trail the ack)."""
    deadline = time.monotonic() + grace_s
    while True:
        texts = link.texts_since(since_s - 0.5)
        if texts or time.monotonic() >= deadline:
            return tuple(dict.fromkeys(texts))  # each line once, in order
        time.sleep(0.02)


def arm_when_ready(
    link: VehicleLink, *, timeout_s: float = 60.0, retry_every_s: float = 1.0,
    on_refusal: Callable[[CommandDenied], None] | None = None,
) -> Any:
    """Arm, retrying a TEMPORARILY_REJECTED (PX4 still settling) or FAILED (ArduPilot
    "PreArm: ...") refusal every ``retry_every_s`` until ``timeout_s``; the accepting ack.

    ``on_refusal`` sees every refusal (for progress). The last refusal is raised,
    with the vehicle's STATUSTEXTs, when the time is up; DENIED or UNSUPPORTED at once.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return arm(link, retries=3)
        except CommandDenied as exc:
            retryable = exc.result in (MAV_RESULT_TEMPORARILY_REJECTED, MAV_RESULT_FAILED)
            if not retryable or time.monotonic() + retry_every_s > deadline:
                raise
            if on_refusal is not None:
                on_refusal(exc)
            time.sleep(retry_every_s)


def arm(link: VehicleLink, *, timeout_s: float = 1.0, retries: int = 3, confirm_timeout_s: float | None = None) -> Any:
    """MAV_CMD_COMPONENT_ARM_DISARM param1 = 1; the accepting COMMAND_ACK.

    With ``confirm_timeout_s`` also waits for a heartbeat with the armed flag (up to
    1 s more at 1 Hz heartbeats); the flight does not, because its climb check
    (altitude reached) proves the arming anyway.
    """
    ack = send_command_long(link, MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), timeout_s=timeout_s, retries=retries)
    if confirm_timeout_s is not None and link.telemetry.wait_for(lambda s: s.armed, timeout_s=confirm_timeout_s) is None:
        raise CommandTimeout(
            MAV_CMD_COMPONENT_ARM_DISARM, attempts=1, timeout_s=confirm_timeout_s, name="arm (heartbeat still disarmed)"
        )
    return ack


def disarm(link: VehicleLink, *, timeout_s: float = 1.0, retries: int = 3) -> Any:
    """MAV_CMD_COMPONENT_ARM_DISARM param1 = 0."""
    return send_command_long(link, MAV_CMD_COMPONENT_ARM_DISARM, (0.0,), timeout_s=timeout_s, retries=retries)


def set_mode(
    link: VehicleLink,
    mode: str,
    *,
    flavor: Flavor | None = None,
    timeout_s: float = 1.0,
    retries: int = 3,
    confirm_timeout_s: float = 3.0,
    busy_timeout_s: float = 3.0,
) -> None:
    """MAV_CMD_DO_SET_MODE to ``mode`` (a flavour mode name), then wait for a heartbeat in it.

    A TEMPORARILY_REJECTED answer is asked again every 0.25 s for ``busy_timeout_s``.
    Raises :class:`ModeChangeRejected` on a negative ack, no ack, or a heartbeat
    that never shows the mode within ``confirm_timeout_s``.
    """
    flavor = flavor or link.flavor
    base, custom, sub = flavor.encode_mode(mode)
    busy_until = time.monotonic() + busy_timeout_s
    while True:
        try:
            send_command_long(link, MAV_CMD_DO_SET_MODE, (base, custom, sub), timeout_s=timeout_s, retries=retries)
            break
        except CommandDenied as exc:
            # PX4 answers TEMPORARILY_REJECTED while it checks a mission just uploaded
            # ("Switching to Mission is currently not available"): ask again for a while
            if exc.result != MAV_RESULT_TEMPORARILY_REJECTED or time.monotonic() + 0.25 > busy_until:
                raise ModeChangeRejected(mode, str(exc)) from exc
            time.sleep(0.25)
        except CommandTimeout as exc:
            raise ModeChangeRejected(mode, str(exc)) from exc
    wanted = mode.upper()
    if link.state.mode != wanted:
        request_heartbeat(link)
    if link.telemetry.wait_for(lambda s: s.mode == wanted, timeout_s=confirm_timeout_s) is None:
        raise ModeChangeRejected(
            mode, f"acknowledged, but the heartbeat still shows {link.state.mode} after {confirm_timeout_s:.1f} s"
        )


def request_heartbeat(link: VehicleLink) -> None:
    """Ask for one HEARTBEAT now (MAV_CMD_REQUEST_MESSAGE), without waiting for the ack.

    Heartbeats come at 1 Hz; after a mode change this shows the new mode about
    0.5 s sooner on average. A vehicle that does not support it answers
    UNSUPPORTED, which nobody waits for, and the next periodic heartbeat serves.
    """
    link.send(link.mav.command_long_encode(
        link.target_system, link.target_component, MAV_CMD_REQUEST_MESSAGE, 0,
        MSG_ID_HEARTBEAT, 0, 0, 0, 0, 0, 0,
    ))


def takeoff(
    link: VehicleLink, *, altitude_m: float, flavor: Flavor, home_amsl_m: float | None = None,
    timeout_s: float = 1.0, retries: int = 3,
) -> Any:
    """MAV_CMD_NAV_TAKEOFF to ``altitude_m`` above home, param7 as the flavour reads it.

    Above home (ArduPilot, every other param 0), or AMSL (PX4: ``home_amsl_m + altitude_m``,
    the unused params NaN, "keep the current value"); ``ValueError`` without ``home_amsl_m`` then.
    """
    if not flavor.takeoff_alt_amsl:
        params: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, altitude_m)
    elif home_amsl_m is None:
        raise ValueError(f"{flavor.mode_table.autopilot} takes off to an AMSL altitude: home_amsl_m is needed")
    else:
        nan = math.nan
        params = (nan, 0.0, 0.0, nan, nan, nan, home_amsl_m + altitude_m)
    return send_command_long(link, MAV_CMD_NAV_TAKEOFF, params, timeout_s=timeout_s, retries=retries)


def set_message_interval(link: VehicleLink, message_id: int, *, rate_hz: float, retries: int = 3) -> Any:
    """MAV_CMD_SET_MESSAGE_INTERVAL: ask for ``message_id`` at ``rate_hz``."""
    if rate_hz <= 0:
        raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
    return send_command_long(link, MAV_CMD_SET_MESSAGE_INTERVAL, (message_id, 1e6 / rate_hz), retries=retries)
