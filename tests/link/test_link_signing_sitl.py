"""Signed links on the real ArduCopter SITL (4.7, ``../shared/sitl``), in file order on one vehicle.

ArduCopter's SERIAL0 (TCP 5760+10N) is channel 0, the "USB" link it accepts unsigned packets
on: the trusted link the key is provisioned over. SERIAL1 (``sitl.gcs_url``) is the radio the
ground station flies on; SERIAL2 (TCP 5763+10N) is a second sender's radio. Marked slow (a
SITL boot and a flight): ``make test-slow``. Skipped, saying why, without the SITL builds;
a failure under ``GCS_REQUIRE_SITL=1``.
"""

from __future__ import annotations

import socket
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.flight import FailurePolicy, Flight, FlightOptions
from gcs.link import Operator, VehicleLink, open_transport, provisioning, read_tlog
from gcs.link import signing as link_signing
from planner import parse_mission, plan_mission
from sitl_fixtures import real_sitl
from tests.real_sitl import SITL_DIR, require_sitl

pytestmark = pytest.mark.slow

SPEEDUP = 4.0
KEY = bytes(range(100, 132))
ALTITUDE_M = 10.0
MAV_CMD_DO_SET_MODE = 176
COPTER_GUIDED, COPTER_LAND = 4, 9
MISSION = {
    "name": "signed-sitl",
    "area": {"x_min_m": -20, "x_max_m": 80, "y_min_m": -20, "y_max_m": 80},
    "flight_altitude_m": ALTITUDE_M,
    "obstacles": [],
    "safety_distance_m": 2.0,
    "vehicle": {"v_min_m_s": 0, "v_max_m_s": 5.0, "turn_rate_max_deg_s": 40},
    "start": {"position_m": [5, 10]},
    "goal": {"position_m": [40, 30]},
    "duration_s": 14,
    "planner": {"objective": "length", "degree": 5},
}


@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    require_sitl("ardupilot")
    proc = real_sitl.start("ardupilot", SITL_DIR, tmp_path_factory.mktemp("sitl-signing"), speedup=SPEEDUP)
    yield proc
    proc.stop()


@pytest.fixture(scope="module")
def captured() -> dict[str, bytes]:
    """What one test of the module hands the next (file order): the flight's signed packets."""
    return {}


@pytest.fixture(scope="module")
def stamps(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("signing") / "gcs.stamp"


def _serial(sitl, n: int) -> int:
    return 5760 + n + 10 * sitl.instance


def _wait(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return predicate()


def _second_sender(sitl, packets: list[bytes]) -> bytes:
    """Send ``packets`` from another radio (SERIAL2); return what the vehicle answered there."""
    heard = b""
    with socket.create_connection(("127.0.0.1", _serial(sitl, 3)), timeout=5.0) as sock:
        sock.settimeout(0.2)
        for packet in packets:
            sock.sendall(packet)
            time.sleep(0.1)
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            try:
                heard += sock.recv(65535)
            except TimeoutError:
                pass
    return heard


def _ask_streams(link) -> None:
    """SET_MESSAGE_INTERVAL for ATTITUDE and GLOBAL_POSITION_INT at 5 Hz, without waiting for the ack."""
    for _ in range(3):
        for msg_id in (30, 33):
            link.send(link.mav.command_long_encode(link.target_system, link.target_component, 511, 0,
                                                   msg_id, 200_000, 0, 0, 0, 0, 0))
        time.sleep(0.2)


def test_the_gcs_refuses_the_unsigned_telemetry_of_a_vehicle_without_the_key(sitl):
    with VehicleLink(open_transport(sitl.gcs_url), signing=link_signing.SigningConfig(key=KEY)) as link:
        link.wait_heartbeat(timeout_s=60.0)  # HEARTBEAT is on the unsigned allowlist
        _ask_streams(link)  # ArduCopter takes them (it has no key yet) and answers unsigned
        assert _wait(lambda: link.signing_counters.unsigned_rejected > 20, 10.0), link.signing_counters
        assert link.last_received_s("ATTITUDE") is None and link.last_received_s("GLOBAL_POSITION_INT") is None
        assert link.signing_counters.signed_accepted == 0


def test_provision_over_usb_then_a_signed_flight_completes(sitl, stamps, captured, tmp_path):
    with VehicleLink(open_transport(f"tcp:127.0.0.1:{_serial(sitl, 0)}")) as usb:
        usb.wait_heartbeat(timeout_s=30.0)
        provisioning.provision(usb, KEY, timeout_s=10.0)
    trajectory = plan_mission(parse_mission(MISSION)).plan.trajectory()
    link = VehicleLink(open_transport(sitl.gcs_url), signing=link_signing.SigningConfig(key=KEY, timestamp_path=stamps),
                       tlog_path=tmp_path / "signed.tlog")
    with link:
        options = FlightOptions(altitude_m=ALTITUDE_M, time_scale=SPEEDUP, rate_hz=20.0, ready_timeout_s=150.0,
                                phase_timeout_s=150.0, policy=FailurePolicy(heartbeat_timeout_s=3.0))
        report = Flight(link, trajectory, options).run()
        assert report.outcome == "completed", report.message
        counters = link.signing_counters
        assert counters.signed_accepted > 200
        assert counters.bad_signature == counters.replay == 0
        assert link.state.armed and link.state.mode == "BRAKE"
    sent = [m for _, m in read_tlog(tmp_path / "signed.tlog") if m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT"
            or m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert sent and all(link_signing.is_signed_packet(m.get_msgbuf()) for m in sent)
    captured["guided"] = next(
        bytes(m.get_msgbuf()) for _, m in read_tlog(tmp_path / "signed.tlog")
        if m.get_type() == "COMMAND_LONG" and m.command == MAV_CMD_DO_SET_MODE and int(m.param2) == COPTER_GUIDED
        and link_signing.is_signed_packet(m.get_msgbuf()))


def test_a_replayed_signed_command_and_an_unsigned_one_are_refused_and_the_restarted_link_resumes(
        sitl, stamps, captured):
    guided = captured["guided"]  # the flight's signed "GUIDED", captured from its .tlog

    intruder = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    land = intruder.command_long_encode(1, 1, MAV_CMD_DO_SET_MODE, 0, 1, COPTER_LAND, 0, 0, 0, 0, 0).pack(intruder)
    # the ground station restarts: a new link, its timestamp from the persisted one
    with VehicleLink(open_transport(sitl.gcs_url), signing=link_signing.SigningConfig(key=KEY, timestamp_path=stamps)) as link:
        link.wait_heartbeat(timeout_s=10.0)
        _ask_streams(link)
        assert _wait(lambda: link.last_received_s("GLOBAL_POSITION_INT") is not None, 10.0)
        assert link.state.mode == "BRAKE"
        heard = _second_sender(sitl, [guided] * 3 + [land] * 3)
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        acks = [m for m in parser.parse_buffer(heard) or [] if m.get_type() == "COMMAND_ACK"]
        assert acks == []  # neither the replay nor the unsigned command was taken
        time.sleep(1.0)
        assert link.state.mode == "BRAKE" and link.state.armed
        # the restarted link commands the vehicle: no stale-timestamp rejection on either side
        op = Operator(link, time_scale=SPEEDUP)
        op.land()
        assert link.signing_counters.stale_timestamp == 0 and link.signing_counters.replay == 0
        assert _wait(lambda: not link.state.armed, 90.0)


def test_px4_v1_15_sitl_says_plainly_it_has_no_signing(tmp_path):
    require_sitl("px4")
    with real_sitl.start("px4", SITL_DIR, tmp_path / "px4") as px4, \
            VehicleLink(open_transport(px4.gcs_url)) as link:
        link.wait_heartbeat(timeout_s=30.0)
        with pytest.raises(link_signing.SigningUnsupported, match=r"PX4 1\.15\.2 has no MAVLink 2 message signing"):
            provisioning.provision(link, KEY)
        assert link.signing is None
