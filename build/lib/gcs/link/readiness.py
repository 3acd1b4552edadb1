"""Telemetry the link relies on, and the wait until the vehicle is ready to arm.

Real autopilots differ from a fake that streams everything: ArduCopter sends
only what a ground station asks for (SET_MESSAGE_INTERVAL, or the older
REQUEST_DATA_STREAM), and both refuse to arm for tens of seconds after boot
while their estimators settle. So before a flight the link

1. asks for every message it uses (:func:`request_streams`), and checks that
   each one it relies on arrives (:func:`check_streams`, which names what is
   missing in :class:`~gcs.link.errors.MissingTelemetry`);
2. waits, bounded, until the vehicle says it can arm (:func:`wait_ready`):

   * PX4: SYS_STATUS ``onboard_control_sensors_health`` has
     MAV_SYS_STATUS_PREARM_CHECK (PX4 v1.15 sets it there, not in ``present``),
   * ArduPilot: the same bit, EKF_STATUS_REPORT with a horizontal and vertical
     absolute position (not in constant-position mode), and a 3-D GPS fix.

   The vehicle's STATUSTEXTs ("PreArm: ...", "Preflight Fail: ...") go to the
   progress while it waits, and into the error when it does not get ready.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from gcs.link import commands
from gcs.link.connection import VehicleLink
from gcs.link.errors import (
    CommandDenied,
    CommandTimeout,
    LinkError,
    MissingTelemetry,
    NotReadyToArm,
)
from gcs.link.flavors import Flavor
from gcs.link.telemetry import VehicleState

MAV_SYS_STATUS_PREARM_CHECK = 0x10000000
GPS_FIX_TYPE_3D = 3
# ArduPilot EKF_STATUS_FLAGS
EKF_ATTITUDE = 0x001
EKF_VELOCITY_HORIZ = 0x002
EKF_POS_HORIZ_ABS = 0x010
EKF_POS_VERT_ABS = 0x020
EKF_CONST_POS_MODE = 0x080
EKF_UNINITIALIZED = 0x400
EKF_NEEDED = EKF_ATTITUDE | EKF_VELOCITY_HORIZ | EKF_POS_HORIZ_ABS | EKF_POS_VERT_ABS

MAV_DATA_STREAM_EXTENDED_STATUS = 2
MAV_DATA_STREAM_POSITION = 6
MAV_DATA_STREAM_EXTRA1 = 10
MAV_DATA_STREAM_EXTRA3 = 12


@dataclass(frozen=True)
class Stream:
    """A message the link asks for: its name, id, rate and whether the flight needs it."""

    name: str
    msg_id: int
    rate_hz: float
    required: bool = True


def streams_for(flavor: Flavor, *, rate_hz: float, need_global: bool) -> tuple[Stream, ...]:
    """The messages a flight of ``flavor`` asks for; ``rate_hz`` for the position and attitude ones."""
    out = [
        Stream("SYS_STATUS", 1, 2.0),
        Stream("GPS_RAW_INT", 24, 2.0, required=flavor.gps_fix_required),
        Stream("ATTITUDE", 30, rate_hz),
        Stream("LOCAL_POSITION_NED", 32, rate_hz),
        Stream("GLOBAL_POSITION_INT", 33, rate_hz, required=need_global),
        Stream("HOME_POSITION", 242, 0.5, required=False),
        Stream("EXTENDED_SYS_STATE", 245, 2.0, required=False),
    ]
    if flavor.ekf_status_report:
        out.append(Stream("EKF_STATUS_REPORT", 193, 2.0))
    return tuple(out)


# ArduPilot's REQUEST_DATA_STREAM groups holding each message (GCS_MAVLink/GCS_Common.cpp)
_ARDUPILOT_GROUPS = {
    "SYS_STATUS": MAV_DATA_STREAM_EXTENDED_STATUS,
    "GPS_RAW_INT": MAV_DATA_STREAM_EXTENDED_STATUS,
    "LOCAL_POSITION_NED": MAV_DATA_STREAM_POSITION,
    "GLOBAL_POSITION_INT": MAV_DATA_STREAM_POSITION,
    "ATTITUDE": MAV_DATA_STREAM_EXTRA1,
    "EKF_STATUS_REPORT": MAV_DATA_STREAM_EXTRA3,
}


def request_streams(link: VehicleLink, streams: tuple[Stream, ...], *, flavor: Flavor) -> list[str]:
    """Ask for each stream with SET_MESSAGE_INTERVAL; where the flavour has stream groups
    (ArduPilot), a refused one falls back to REQUEST_DATA_STREAM for its group. Returns one note per refusal (not fatal here:
    :func:`check_streams` decides). Once a request has gone unanswered through all its
    retries, the vehicle is taken to be one that does not answer, and the next are asked once
    each until one is answered (8 streams then cost 10 s, not 24 s)."""
    notes: list[str] = []
    groups: dict[int, float] = {}
    retries = 3
    for stream in streams:
        try:
            commands.set_message_interval(link, stream.msg_id, rate_hz=stream.rate_hz, retries=retries)
            retries = 3  # it answers: a lost request was the link's, not a silent vehicle's
        except (CommandDenied, CommandTimeout) as exc:
            retries = 1 if isinstance(exc, CommandTimeout) else 3
            notes.append(f"{stream.name} at {stream.rate_hz:g} Hz: {exc}")
            group = _ARDUPILOT_GROUPS.get(stream.name)
            if flavor.stream_groups and group is not None:
                groups[group] = max(groups.get(group, 0.0), stream.rate_hz)
    for group, rate in groups.items():
        link.send(link.mav.request_data_stream_encode(
            link.target_system, link.target_component, group, max(1, round(rate)), 1
        ))
    return notes


def check_streams(
    link: VehicleLink, streams: tuple[Stream, ...], *, since_s: float, timeout_s: float
) -> None:
    """Wait until every required stream has arrived after ``since_s``; raise
    :class:`MissingTelemetry` naming those that did not within ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        missing = tuple(
            s.name for s in streams
            if s.required and (link.last_received_s(s.name) or -1.0) < since_s
        )
        if not missing:
            return
        if time.monotonic() >= deadline:
            raise MissingTelemetry(missing, timeout_s=timeout_s)
        time.sleep(0.05)


def not_ready_reason(state: VehicleState, flavor: Flavor) -> str | None:
    """Why the vehicle cannot arm yet according to its telemetry, or None when it can."""
    if state.sensors_health is None:
        return "no SYS_STATUS yet"
    if not state.sensors_health & MAV_SYS_STATUS_PREARM_CHECK:
        return "pre-arm checks failing (SYS_STATUS)"
    if state.position_ned_m is None:
        return "no position estimate (LOCAL_POSITION_NED)"
    if flavor.gps_fix_required and (state.gps_fix_type is None or state.gps_fix_type < GPS_FIX_TYPE_3D):
        return f"no 3-D GPS fix (fix type {state.gps_fix_type})"
    if flavor.ekf_status_report:
        flags = state.ekf_flags
        if flags is None:
            return "no EKF_STATUS_REPORT yet"
        if flags & (EKF_CONST_POS_MODE | EKF_UNINITIALIZED) or (flags & EKF_NEEDED) != EKF_NEEDED:
            return f"EKF has no absolute position yet (flags {flags:#x})"
    return None


_MODE_RETRY_S = 5.0


def wait_ready(
    link: VehicleLink,
    flavor: Flavor,
    *,
    timeout_s: float,
    on_wait: Callable[[str], None] | None = None,
) -> float:
    """Block until :func:`not_ready_reason` is None; the seconds waited.

    A vehicle on the ground in one of its flavour's ``not_ready_modes`` (PX4 clears its
    pre-arm bit there: one that landed in AUTO.LAND never looks ready) is put in its hold
    mode (every 5 s until it takes it: early after boot it refuses any mode). ``on_wait(detail)`` is
    called when the reason or the vehicle's latest STATUSTEXT changes. Raises
    :class:`NotReadyToArm` after ``timeout_s`` with the reason and the vehicle's recent
    STATUSTEXTs.
    """
    t0 = time.monotonic()
    last_detail = None
    last_switch = -_MODE_RETRY_S
    while True:
        state = link.state
        if state.mode in flavor.not_ready_modes and not state.armed:
            if time.monotonic() - last_switch >= _MODE_RETRY_S:
                last_switch = time.monotonic()
                if on_wait is not None:
                    on_wait(f"vehicle on the ground in {state.mode}, where {flavor.mode_table.autopilot} cannot arm: "
                            f"selecting {flavor.hold_mode}")
                try:
                    commands.set_mode(link, flavor.hold_mode, flavor=flavor, busy_timeout_s=0.0)
                except LinkError:
                    pass  # refused while the estimator settles: the next round asks again
        reason = not_ready_reason(link.state, flavor)
        if reason is None:
            return time.monotonic() - t0
        texts = link.texts_since(t0 - 5.0)
        detail = f"waiting for the vehicle to be ready to arm: {reason}" + (f"; vehicle says: {texts[-1]}" if texts else "")
        if detail != last_detail and on_wait is not None:
            on_wait(detail)
        last_detail = detail
        if time.monotonic() - t0 >= timeout_s:
            raise NotReadyToArm(
                f"vehicle not ready to arm after {timeout_s:.0f} s: {reason}",
                reasons=tuple(dict.fromkeys(texts[-5:])),
            )
        time.sleep(0.1)
