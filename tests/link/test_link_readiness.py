"""Readiness, requested streams, STATUSTEXT and component filtering, over the real wire format.

A tiny scripted vehicle (a UDP socket and pymavlink's codec) stands in where the
behaviour under test is the link's reaction to a vehicle that does *less* than the
fake autopilot: one that ignores stream requests, or refuses to arm for a while.
"""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.link import (
    ARDUPILOT,
    PX4,
    CommandDenied,
    MissingTelemetry,
    NotReadyToArm,
    Telemetry,
    VehicleLink,
    VehicleState,
    commands,
    open_transport,
    readiness,
)
from gcs.link.connection import _statustext

PREARM = readiness.MAV_SYS_STATUS_PREARM_CHECK


class ScriptedVehicle:
    """System 1 component 1: heartbeats and SYS_STATUS at 10 Hz; answers what ``on_command`` says."""

    def __init__(self, *, autopilot: int, health: int = 0, refuse_arms: int = 0, extra: tuple[str, ...] = ()) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.autopilot = autopilot
        self.health = health
        self.refuse_arms = refuse_arms
        self.extra = extra
        self.armed = False
        self.peer: tuple[str, int] | None = None
        self.commands: list[int] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"udpout:127.0.0.1:{self.sock.getsockname()[1]}"

    def send(self, msg, *, component: int = 1) -> None:
        if self.peer is None:
            return
        self.mav.srcComponent = component
        self.sock.sendto(msg.pack(self.mav), self.peer)
        self.mav.srcComponent = 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()

    def _run(self) -> None:
        rx = mavlink.MAVLink(None)
        next_tick = 0.0
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(4096)
                self.peer = addr
                for msg in rx.parse_buffer(data) or []:
                    if msg.get_type() == "COMMAND_LONG":
                        self._command(msg)
            except TimeoutError:
                pass
            now = time.monotonic()
            if now >= next_tick:
                next_tick = now + 0.1
                base = mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
                self.send(self.mav.heartbeat_encode(2, self.autopilot, base | 1, 0, 3))
                self.send(self.mav.sys_status_encode(PREARM, PREARM, self.health, 0, 12000, -1, 50, 0, 0, 0, 0, 0, 0))
                if "LOCAL_POSITION_NED" in self.extra:
                    self.send(self.mav.local_position_ned_encode(0, 1.0, 2.0, 0.0, 0, 0, 0))

    def _command(self, msg) -> None:
        self.commands.append(msg.command)
        if msg.command == commands.MAV_CMD_COMPONENT_ARM_DISARM:
            if self.refuse_arms > 0:
                self.refuse_arms -= 1
                self.send(self.mav.statustext_encode(4, b"Arming denied: Resolve system health failures first"))
                self.send(self.mav.command_ack_encode(msg.command, mavlink.MAV_RESULT_TEMPORARILY_REJECTED))
                return
            self.armed = True
            self.send(self.mav.command_ack_encode(msg.command, mavlink.MAV_RESULT_ACCEPTED))
        # stream requests (SET_MESSAGE_INTERVAL) are ignored: no ack, no stream


@pytest.fixture
def scripted():
    made: list[tuple[ScriptedVehicle, VehicleLink]] = []

    def make(**kw):
        veh = ScriptedVehicle(**kw)
        link = VehicleLink(open_transport(veh.url), heartbeat_rate_hz=10.0)
        link.start()
        link.wait_heartbeat(timeout_s=3.0)
        made.append((veh, link))
        return veh, link

    yield make
    for veh, link in made:
        link.close()
        veh.close()


def test_a_stream_that_never_comes_is_named(scripted):
    veh, link = scripted(autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
    streams = readiness.streams_for(ARDUPILOT, rate_hz=10.0, need_global=False)
    asked = time.monotonic()
    notes = readiness.request_streams(link, streams, flavor=ARDUPILOT)
    assert any("ATTITUDE" in n for n in notes)  # SET_MESSAGE_INTERVAL went unanswered
    # the first unanswered request is tried three times; after it, the vehicle is known to stay
    # silent and each other stream is asked once
    silent = [n for n in notes if "no COMMAND_ACK" in n]
    assert "after 3 attempt(s)" in silent[0] and all("after 1 attempt(s)" in n for n in silent[1:]), notes
    with pytest.raises(MissingTelemetry) as err:
        readiness.check_streams(link, streams, since_s=asked, timeout_s=0.5)
    missing = set(err.value.missing)
    assert {"ATTITUDE", "LOCAL_POSITION_NED", "EKF_STATUS_REPORT", "GPS_RAW_INT"} <= missing
    assert "SYS_STATUS" not in missing and "HOME_POSITION" not in missing  # arrived / optional
    assert "ATTITUDE" in str(err.value)


def test_arming_is_retried_while_the_vehicle_settles_and_its_words_reach_the_error(scripted):
    veh, link = scripted(autopilot=mavlink.MAV_AUTOPILOT_PX4, health=PREARM, refuse_arms=2)
    seen: list[CommandDenied] = []
    commands.arm_when_ready(link, timeout_s=10.0, retry_every_s=0.2, on_refusal=seen.append)
    assert veh.armed and len(seen) == 2
    assert "TEMPORARILY_REJECTED" in str(seen[0]) and "Resolve system health failures" in str(seen[0])

    veh.armed, veh.refuse_arms = False, 100
    with pytest.raises(CommandDenied, match="Arming denied"):
        commands.arm_when_ready(link, timeout_s=0.6, retry_every_s=0.2)


def test_wait_ready_times_out_with_the_reason(scripted):
    veh, link = scripted(autopilot=mavlink.MAV_AUTOPILOT_PX4, health=0, extra=("LOCAL_POSITION_NED",))
    with pytest.raises(NotReadyToArm, match="pre-arm checks failing"):
        readiness.wait_ready(link, PX4, timeout_s=0.5)
    veh.health = PREARM
    waited = readiness.wait_ready(link, PX4, timeout_s=3.0)
    assert waited < 3.0


def test_a_camera_component_of_the_same_system_does_not_move_the_vehicle(scripted):
    veh, link = scripted(autopilot=mavlink.MAV_AUTOPILOT_PX4, extra=("LOCAL_POSITION_NED",))
    assert link.telemetry.wait_for(lambda s: s.position_ned_m is not None, timeout_s=2.0)
    veh.extra = ()
    for _ in range(5):
        veh.send(veh.mav.local_position_ned_encode(0, 99.0, 99.0, -5.0, 0, 0, 0), component=100)
        time.sleep(0.05)
    np.testing.assert_allclose(link.state.position_ned_m, [1.0, 2.0, 0.0])


def _state(**kw) -> VehicleState:
    base = {"sensors_health": PREARM, "position_ned_m": np.zeros(3), "gps_fix_type": 3, "ekf_flags": 0x33F}
    base.update(kw)
    return VehicleState(**base)


@pytest.mark.parametrize(
    ("flavor", "fields", "reason"),
    [
        (PX4, {}, None),
        (PX4, {"sensors_health": 0}, "pre-arm"),
        (PX4, {"sensors_health": None}, "no SYS_STATUS"),
        (PX4, {"position_ned_m": None}, "no position"),
        (PX4, {"gps_fix_type": None, "ekf_flags": None}, None),  # PX4's own pre-arm bit covers both
        (ARDUPILOT, {}, None),
        (ARDUPILOT, {"gps_fix_type": 1}, "GPS"),
        (ARDUPILOT, {"ekf_flags": 0xA7}, "EKF"),  # constant-position mode, as measured before GPS
        (ARDUPILOT, {"ekf_flags": None}, "EKF_STATUS_REPORT"),
    ],
)
def test_not_ready_reason(flavor, fields, reason):
    got = readiness.not_ready_reason(_state(**fields), flavor)
    if reason is None:
        assert got is None
    else:
        assert got is not None and reason in got


def test_chunked_statustext_is_reassembled():
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    chunks: dict[int, list[str]] = {}
    first = "x" * 50
    a = mav.statustext_encode(6, first.encode(), id=7, chunk_seq=0)
    b = mav.statustext_encode(6, b"tail", id=7, chunk_seq=1)
    assert _statustext(a, chunks) is None
    assert _statustext(b, chunks) == first + "tail"
    assert _statustext(mav.statustext_encode(6, b"PreArm: Gyros inconsistent"), chunks) == "PreArm: Gyros inconsistent"


def test_telemetry_reads_readiness_fields():
    tel = Telemetry()
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    rx = mavlink.MAVLink(None)
    for msg in (
        mav.heartbeat_encode(2, 3, 0, 0, 3),
        mav.gps_raw_int_encode(0, 3, 0, 0, 0, 0, 0, 0, 0, 10),
        mav.ekf_status_report_encode(0x33F, 0, 0, 0, 0, 0),
        mav.extended_sys_state_encode(0, 1),
    ):
        (decoded,) = rx.parse_buffer(msg.pack(mav))
        tel.handle(decoded)
    st = tel.state
    assert (st.gps_fix_type, st.gps_satellites, st.ekf_flags, st.landed_state) == (3, 10, 0x33F, 1)
