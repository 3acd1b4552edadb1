"""Signed links on the fake, as ArduPilot and as PX4 after v1.15 sign (real pymavlink wire format).

A signed flight completes; a captured signed COMMAND_LONG replayed by a second sender and an
unsigned command from a second sender are refused by the vehicle; the ground station refuses
the vehicle's unsigned telemetry; a restarted link resumes from its persisted timestamp
where one started at the wall clock is refused as a replay. SETUP_SIGNING provisioning:
refused while armed, said plainly impossible on PX4 v1.15.
"""

from __future__ import annotations

import socket
import time

import pytest
from link_support import ALTITUDE_M, TIME_SCALE
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.flight import fly_plan
from gcs.link import commands, provisioning, read_tlog
from gcs.link import signing as link_signing

KEY = bytes(range(1, 33))
SIGNED_FLAVORS = ["ardupilot", "px4-signing"]
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM


def _second_sender(fake, packet: bytes, *, times: int = 3) -> None:
    """Another radio on the vehicle's port sends ``packet`` (the raw bytes) a few times."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        for _ in range(times):
            sock.sendto(packet, fake.address)
            time.sleep(0.05)
    time.sleep(0.3)


def _signed_commands(tlog_path, command: int) -> list[bytes]:
    return [bytes(m.get_msgbuf()) for _, m in read_tlog(tlog_path)
            if m.get_type() == "COMMAND_LONG" and m.command == command and link_signing.is_signed_packet(m.get_msgbuf())]


def _arm(link, fake) -> None:
    link.wait_heartbeat(timeout_s=5.0)
    assert fake.wait_for(lambda s: s.ready and s.prearm_ok, 5.0)
    commands.send_command_long(link, ARM, (1,))
    assert fake.wait_for(lambda s: s.armed, 2.0)


@pytest.mark.parametrize("flavor", SIGNED_FLAVORS)
def test_a_signed_flight_completes(flavor, make_fake, make_link, trajectory):
    fake = make_fake(flavor, signing_key=KEY, time_scale=TIME_SCALE)
    link = make_link(fake, signing=link_signing.SigningConfig(key=KEY))
    report = fly_plan(link, trajectory, altitude_m=ALTITUDE_M, rate_hz=20.0, time_scale=TIME_SCALE)
    assert report.outcome == "completed", report.message
    assert fake.state.rejected_signatures == 0
    counters = link.signing_counters
    assert counters.signed_accepted > 100 and counters.rejected == 0
    link.close()
    kinds = [(m.get_type(), link_signing.is_signed_packet(m.get_msgbuf())) for _, m in read_tlog(report.tlog_path)]
    sent = [k for k in kinds if k[0] == "SET_POSITION_TARGET_LOCAL_NED"]
    assert sent and all(signed for _, signed in sent)  # everything the GCS sends is signed


@pytest.mark.parametrize("flavor", SIGNED_FLAVORS)
def test_replayed_and_unsigned_commands_from_a_second_sender_are_refused(flavor, make_fake, make_link, tmp_path):
    fake = make_fake(flavor, signing_key=KEY)
    link = make_link(fake, signing=link_signing.SigningConfig(key=KEY), tlog_path=tmp_path / "gcs.tlog")
    link.wait_heartbeat(timeout_s=5.0)
    _arm(link, fake)
    commands.send_command_long(link, ARM, (0,))
    assert fake.wait_for(lambda s: not s.armed, 2.0)
    link.tlog.flush()
    captured = _signed_commands(tmp_path / "gcs.tlog", ARM)[0]  # the signed "arm"
    before = fake.state.rejected_signatures
    _second_sender(fake, captured)
    assert not fake.state.armed  # the replay was refused
    assert fake.state.rejected_signatures >= before + 3
    intruder = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    unsigned = intruder.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(intruder)
    _second_sender(fake, unsigned)
    assert not fake.state.armed
    assert fake.state.rejected_signatures >= before + 6
    # the genuine link still commands the vehicle
    _arm(link, fake)


@pytest.mark.parametrize("flavor", SIGNED_FLAVORS)
def test_the_gcs_refuses_the_vehicles_unsigned_telemetry(flavor, make_fake, make_link):
    fake = make_fake("ardupilot" if flavor == "ardupilot" else "px4")  # a vehicle that does not sign
    link = make_link(fake, signing=link_signing.SigningConfig(key=KEY))
    link.wait_heartbeat(timeout_s=5.0)  # HEARTBEAT is on the unsigned allowlist
    time.sleep(1.5)
    assert link.last_received_s("ATTITUDE") is None and link.last_received_s("SYS_STATUS") is None
    counters = link.signing_counters
    assert counters.unsigned_rejected >= 2 and counters.unsigned_allowed >= 1
    assert counters.signed_accepted == 0


@pytest.mark.parametrize("flavor", SIGNED_FLAVORS)
def test_a_wrong_key_is_counted_as_a_bad_signature(flavor, make_fake, make_link):
    fake = make_fake(flavor, signing_key=KEY)
    link = make_link(fake, signing=link_signing.SigningConfig(key=bytes(reversed(KEY))))
    time.sleep(1.2)
    assert fake.state.rejected_signatures > 0  # the vehicle refuses our packets
    # on its USB link the vehicle takes anything and answers, signed with its own key
    usb = make_fake(flavor, signing_key=KEY, usb=True)
    link = make_link(usb, signing=link_signing.SigningConfig(key=bytes(reversed(KEY))))
    time.sleep(1.5)
    assert link.state.heartbeat_time_s is None  # a badly signed HEARTBEAT is on no allowlist
    assert link.signing_counters.bad_signature > 3


@pytest.mark.parametrize("flavor", SIGNED_FLAVORS)
def test_a_restarted_link_resumes_from_its_persisted_timestamp(flavor, make_fake, make_link, tmp_path):
    fake = make_fake(flavor, usb=True)  # provisioned over its trusted (USB) link
    trusted = make_link(fake)
    ahead = link_signing.now_ticks() + 3600 * 100_000  # the vehicle's clock runs an hour ahead of ours
    stamps = tmp_path / "link.stamp"
    provisioning.provision(trusted, link_signing.SigningConfig(key=KEY, timestamp_path=stamps), initial_timestamp=ahead)
    assert fake.state.signing_enabled and fake.state.signing_setups == 1
    fake.signing.usb = False  # from here on, the radio: signed only
    _arm(trusted, fake)  # signed past the vehicle's clock, which it has heard
    commands.send_command_long(trusted, ARM, (0,))
    trusted.close()
    assert link_signing.TimestampStore(stamps).load() >= ahead

    naive = make_link(fake, signing=link_signing.SigningConfig(key=KEY))  # no persisted timestamp: the wall clock
    before = fake.state.rejected_signatures
    for _ in range(3):  # it never hears the vehicle (its packets are refused): no target known
        naive.send(naive.mav.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0))
        time.sleep(0.1)
    time.sleep(0.3)
    assert naive.state.heartbeat_time_s is None
    assert not fake.state.armed and fake.state.rejected_signatures > before  # refused as a replay
    naive.close()

    resumed = make_link(fake, signing=link_signing.SigningConfig(key=KEY, timestamp_path=stamps))
    assert resumed.signing_timestamp > ahead
    before = fake.state.rejected_signatures
    _arm(resumed, fake)
    assert fake.state.rejected_signatures == before


def test_setup_signing_is_refused_while_armed(make_fake, make_link):
    fake = make_fake("ardupilot", usb=True, params={"DISARM_DELAY": 0})  # stays armed on the ground
    link = make_link(fake)
    link.wait_heartbeat(timeout_s=5.0)
    _arm(link, fake)
    assert link.telemetry.wait_for(lambda s: s.armed, timeout_s=3.0) is not None
    with pytest.raises(link_signing.SigningError, match="armed"):
        provisioning.provision(link, KEY)
    assert not fake.state.signing_enabled


def test_the_fake_ardupilot_refuses_setup_signing_while_armed(make_fake, make_link):
    """The vehicle side of the rule: SETUP_SIGNING sent anyway is refused with ArduPilot's text."""
    fake = make_fake("ardupilot", usb=True, params={"DISARM_DELAY": 0})  # stays armed on the ground
    link = make_link(fake)
    link.wait_heartbeat(timeout_s=5.0)
    _arm(link, fake)
    link.send(link.mav.setup_signing_encode(1, 1, KEY, link_signing.now_ticks()))
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline and not any("signing" in t for t in link.texts_since(0.0)):
        time.sleep(0.05)
    assert "ERROR: Won't setup signing when armed" in link.texts_since(0.0)
    assert not fake.state.signing_enabled


def test_px4_v1_15_says_it_has_no_signing(make_fake, make_link):
    fake = make_fake("px4")
    link = make_link(fake)
    with pytest.raises(link_signing.SigningUnsupported, match=r"PX4 1\.15\.2 has no MAVLink 2 message signing"):
        provisioning.provision(link, KEY)
    assert link.signing is None


def test_the_vehicle_keeps_its_key_and_timestamp_across_a_restart(make_fake, make_link, tmp_path):
    store = tmp_path / "storage.bin"
    fake = make_fake("ardupilot", usb=True, signing_store=store)
    link = make_link(fake)
    provisioning.provision(link, KEY)
    stamp = fake.state.signing_timestamp
    link.close()
    fake.stop()
    assert store.stat().st_mode & 0o777 == 0o600
    again = make_fake("ardupilot", signing_store=store)
    assert again.state.signing_enabled
    assert again.state.signing_timestamp >= stamp + 60 * 100_000 - 1  # ArduPilot: a minute past
    signed = make_link(again, signing=link_signing.SigningConfig(key=KEY))
    _arm(signed, again)


def test_the_key_never_reaches_the_tlog(make_fake, make_link, tmp_path):
    fake = make_fake("ardupilot", usb=True)
    link = make_link(fake, tlog_path=tmp_path / "provision.tlog")
    provisioning.provision(link, KEY)
    link.close()
    data = (tmp_path / "provision.tlog").read_bytes()
    assert KEY not in data
    kinds = {m.get_type() for _, m in read_tlog(tmp_path / "provision.tlog")}
    assert "SETUP_SIGNING" not in kinds and "HEARTBEAT" in kinds  # the rest of the link is there


def test_the_installed_pymavlink_refuses_a_replay_of_an_older_packet():
    """The upstream fix pyproject.toml pins (pymavlink >= 2.4.48): each packet moves its stream's
    timestamp, so a replay of any earlier one is refused, not only of the first."""
    sent: list[bytes] = []

    class Capture:
        def write(self, data: bytes) -> None:
            sent.append(bytes(data))

    sender = mavlink.MAVLink(Capture(), srcSystem=255, srcComponent=190)
    sender.signing.secret_key, sender.signing.sign_outgoing = KEY, True
    sender.signing.timestamp = link_signing.now_ticks()
    for n in range(3):
        sender.send(sender.command_long_encode(1, 1, ARM, 0, n, 0, 0, 0, 0, 0, 0))
    receiver = mavlink.MAVLink(None)  # pymavlink's own codec, not ours
    receiver.robust_parsing = True
    receiver.signing.secret_key = KEY
    kinds = [[m.get_type() for m in receiver.parse_buffer(p) or []] for p in [*sent, sent[1]]]
    assert kinds == [["COMMAND_LONG"]] * 3 + [["BAD_DATA"]]
