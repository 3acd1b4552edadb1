"""The BP as a MAVLink mission of waypoints, and the upload protocol (docs/architecture.md#the-link-to-a-vehicle).

Sampling: waypoints at equal plan-time steps ``h``. Between two samples the
chord of a C2 curve strays from it by at most ``h^2 / 8 * max|C''|``
(interpolation error of the linear interpolant), and ``max|C''|`` is bounded
by the largest norm of the second-derivative control points (convex hull
property, eq. 2.9-2.16). So ``h = sqrt(8 * tolerance_m / a_bound)`` keeps the
polyline within ``tolerance_m`` of the curve for every t, not just at samples.

Upload: MISSION_COUNT -> (MISSION_REQUEST_INT or legacy MISSION_REQUEST)* ->
MISSION_ITEM_INT each -> MISSION_ACK. A silent vehicle gets the last message
again after ``timeout_s``, up to ``retries`` times; a negative MISSION_ACK or
exhausted retries raise :class:`MissionUploadError`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs.link.connection import VehicleLink
from gcs.link.errors import MissionUploadError
from gcs.link.setpoints import (
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    MAV_FRAME_LOCAL_NED,
    LocalTangentPlane,
)

MAV_CMD_NAV_WAYPOINT = 16
MAV_MISSION_ACCEPTED = 0
MAV_MISSION_TYPE_MISSION = 0


@dataclass(frozen=True)
class MissionItem:
    """One MISSION_ITEM_INT: ``x``/``y`` are degE7 (global) or metres * 1e4 (local NED: x north,
    y east); ``z`` is metres, altitude in global frames and down (-altitude) in local NED."""

    seq: int
    frame: int
    command: int
    x: int
    y: int
    z: float
    params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    current: int = 0
    autocontinue: int = 1


def sample_waypoints(trajectory: Any, *, tolerance_m: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Plan times ``(k,)`` and positions ``(k, 2)`` (mission frame, m) whose polyline stays
    within ``tolerance_m`` of the BP for every t (see the module docstring)."""
    if not (math.isfinite(tolerance_m) and tolerance_m > 0):
        raise ValueError(f"tolerance_m must be > 0, got {tolerance_m}")
    pieces = getattr(trajectory, "segments", None) or (trajectory,)  # a composite plan: each segment
    times = [np.zeros(1)]
    begin = 0.0
    for piece in pieces:
        times.append(begin + _piece_times(piece, tolerance_m)[1:])
        begin += float(piece.duration_s)
    t_s = np.concatenate(times)
    return t_s, trajectory.position(t_s)


def _piece_times(piece: Any, tolerance_m: float) -> np.ndarray:
    """Uniform times over one BP whose chords stay within ``tolerance_m`` (chord error <= a T^2 / 8)."""
    duration = float(piece.duration_s)
    cpts = np.asarray(piece.cpts, dtype=float)
    degree = cpts.shape[0] - 1
    if degree < 2:
        n_seg = 1
    else:
        d1 = degree * np.diff(cpts, axis=0) / duration
        d2 = (degree - 1) * np.diff(d1, axis=0) / duration
        a_bound = float(np.linalg.norm(d2, axis=1).max())
        n_seg = 1 if a_bound == 0 else max(1, math.ceil(duration / math.sqrt(8.0 * tolerance_m / a_bound)))
    return np.linspace(0.0, duration, n_seg + 1)


def mission_items(
    positions_m: np.ndarray,
    *,
    altitude_m: float,
    plane: LocalTangentPlane | None = None,
    acceptance_radius_m: float = 1.0,
    home_item: bool = False,
) -> list[MissionItem]:
    """NAV_WAYPOINT items through ``positions_m`` ``(k, 2)``: global (relative altitude) with a
    ``plane``, else MAV_FRAME_LOCAL_NED. ``home_item`` prepends the seq-0 placeholder
    ArduPilot overwrites with home."""
    pos = np.atleast_2d(np.asarray(positions_m, dtype=float))
    if plane is not None:
        lat, lon = plane.to_geodetic(pos)
        xs, ys, frame = np.round(lat * 1e7), np.round(lon * 1e7), MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    else:  # local NED: x north, y east, both metres * 1e4 in MISSION_ITEM_INT
        xs, ys, frame = np.round(pos[:, 1] * 1e4), np.round(pos[:, 0] * 1e4), MAV_FRAME_LOCAL_NED
    params = (0.0, float(acceptance_radius_m), 0.0, float("nan"))
    # global frames carry the altitude in z; MAV_FRAME_LOCAL_NED carries "down"
    z = float(altitude_m) if plane is not None else -float(altitude_m)
    items = [
        MissionItem(seq=i, frame=frame, command=MAV_CMD_NAV_WAYPOINT, x=int(x), y=int(y), z=z, params=params)
        for i, (x, y) in enumerate(zip(xs, ys, strict=True))
    ]
    if home_item:
        home = MissionItem(seq=0, frame=frame, command=MAV_CMD_NAV_WAYPOINT, x=0, y=0, z=0.0)
        items = [home] + [MissionItem(**{**item.__dict__, "seq": item.seq + 1}) for item in items]
    return items


def upload_mission(
    link: VehicleLink, items: list[MissionItem], *, timeout_s: float = 1.0, retries: int = 5
) -> None:
    """Upload ``items`` with the MAVLink mission protocol; raises :class:`MissionUploadError`."""
    if not items:
        raise ValueError("a mission needs at least 1 item, got 0")
    if [it.seq for it in items] != list(range(len(items))):
        raise ValueError("mission items must have seq 0..n-1 in order")
    sysid, compid = link.target_system, link.target_component

    def is_reply(msg: Any) -> bool:
        return msg.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK") and (
            msg.get_srcSystem() == sysid
        )

    def send_item(seq: int) -> None:
        it = items[seq]
        link.send(link.mav.mission_item_int_encode(
            sysid, compid, it.seq, it.frame, it.command, it.current, it.autocontinue,
            *it.params, it.x, it.y, it.z, MAV_MISSION_TYPE_MISSION,
        ))

    with link.expect(is_reply) as replies:
        last_sent: tuple[str, int] = ("count", -1)
        link.send(link.mav.mission_count_encode(sysid, compid, len(items), MAV_MISSION_TYPE_MISSION))
        silent = 0
        while True:
            msg = replies.get(timeout_s)
            if msg is None:
                silent += 1
                if silent > retries:
                    raise MissionUploadError(
                        f"mission upload: no reply after {retries} retries of {timeout_s:.1f} s "
                        f"(last sent: {last_sent[0]} {last_sent[1]})"
                    )
                if last_sent[0] == "count":
                    link.send(link.mav.mission_count_encode(sysid, compid, len(items), MAV_MISSION_TYPE_MISSION))
                else:
                    send_item(last_sent[1])
                continue
            silent = 0
            if getattr(msg, "mission_type", 0) != MAV_MISSION_TYPE_MISSION:
                continue
            if msg.get_type() == "MISSION_ACK":
                if msg.type == MAV_MISSION_ACCEPTED:
                    return
                raise MissionUploadError(f"mission upload rejected: MAV_MISSION_RESULT {msg.type}", result=msg.type)
            if not 0 <= msg.seq < len(items):
                raise MissionUploadError(f"vehicle requested item {msg.seq}, mission has {len(items)} items")
            send_item(msg.seq)
            last_sent = ("item", msg.seq)


def mission_complete(*, last_seq: int) -> Callable[[Any], bool]:
    """Predicate for :meth:`VehicleLink.expect`: MISSION_ITEM_REACHED ``last_seq`` (or later),
    or MISSION_CURRENT reporting MISSION_STATE_COMPLETE."""

    def done(msg: Any) -> bool:
        kind = msg.get_type()
        return (kind == "MISSION_ITEM_REACHED" and msg.seq >= last_seq) or (
            kind == "MISSION_CURRENT" and getattr(msg, "mission_state", 0) == 5  # MISSION_STATE_COMPLETE
        )

    return done


def wait_mission_progress(link: VehicleLink, *, last_seq: int, timeout_s: float) -> bool:
    """Block until the mission is complete (see :func:`mission_complete`); False on timeout."""
    with link.expect(mission_complete(last_seq=last_seq)) as waiter:
        return waiter.get(timeout_s) is not None
