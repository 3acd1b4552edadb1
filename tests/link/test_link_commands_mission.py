"""COMMAND_LONG / COMMAND_ACK and the mission protocol against the fake autopilot."""

from __future__ import annotations

import numpy as np
import pytest
from link_support import ALTITUDE_M, RATE_HZ, TIME_SCALE
from numpy.testing import assert_allclose

from gcs.flight import fly_plan
from gcs.link import (
    CommandDenied,
    CommandTimeout,
    LocalTangentPlane,
    MissionUploadError,
    ModeChangeRejected,
    commands,
    mission_items,
    read_tlog,
    sample_waypoints,
    upload_mission,
)


@pytest.fixture
def px4(make_fake, make_link):
    fake = make_fake("px4")
    link = make_link(fake)
    link.wait_heartbeat(timeout_s=5.0)
    return fake, link


def test_accepted_command_returns_its_ack(px4):
    _, link = px4
    ack = commands.set_message_interval(link, 32, rate_hz=25.0)
    assert (ack.command, ack.result) == (commands.MAV_CMD_SET_MESSAGE_INTERVAL, 0)


def test_unsupported_command_is_denied_with_its_result(px4):
    _, link = px4
    with pytest.raises(CommandDenied) as info:
        commands.send_command_long(link, 42424, (1.0,), timeout_s=0.5)
    assert info.value.command == 42424 and info.value.result == 3
    assert "UNSUPPORTED" in str(info.value)


def test_silence_is_a_timeout_after_every_retry_never_none(px4):
    fake, link = px4
    fake.faults.link_up = False
    with pytest.raises(CommandTimeout, match="no COMMAND_ACK after 3 attempt"):
        commands.send_command_long(link, commands.MAV_CMD_SET_MESSAGE_INTERVAL, (32, 1e5), timeout_s=0.2, retries=3)
    link.close()
    sent = [m for _, m in read_tlog(link.tlog.path) if m.get_type() == "COMMAND_LONG" and m.command == 511]
    assert [m.confirmation for m in sent] == [0, 1, 2]  # retries bump the confirmation field


def test_mode_change_rejected_and_unknown_mode(px4):
    fake, link = px4
    fake.faults.reject_mode = {"AUTO"}
    with pytest.raises(ModeChangeRejected, match="AUTO.MISSION"):
        commands.set_mode(link, "AUTO.MISSION", retries=1)
    with pytest.raises(ValueError, match="unknown PX4 mode 'GUIDED'"):
        commands.set_mode(link, "GUIDED")
    commands.set_mode(link, "AUTO.LOITER")
    assert link.state.mode == "AUTO.LOITER"


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_mission_upload_is_stored_exactly(flavor, make_fake, make_link, trajectory):
    fake = make_fake(flavor)
    link = make_link(fake)
    link.wait_heartbeat(timeout_s=5.0)
    plane = LocalTangentPlane(lat_deg=45.0, lon_deg=7.0)
    _, wp = sample_waypoints(trajectory, tolerance_m=0.5)
    items = mission_items(wp, altitude_m=ALTITUDE_M, plane=plane, home_item=link.flavor.mission_home_item)
    upload_mission(link, items)
    stored = fake.state.mission_items
    assert len(stored) == len(items)
    assert [(s.seq, s.x, s.y) for s in stored] == [(i.seq, i.x, i.y) for i in items]
    first = 1 if flavor == "ardupilot" else 0
    back = plane.to_mission(np.array([stored[first].x * 1e-7]), np.array([stored[first].y * 1e-7]))
    assert_allclose(back[0], trajectory.position(np.array([0.0]))[0], atol=0.05)


def test_mission_upload_survives_packet_loss_with_retries(make_fake, make_link, trajectory):
    fake = make_fake("ardupilot")
    link = make_link(fake)
    link.wait_heartbeat(timeout_s=5.0)
    fake.faults.packet_loss = 0.2
    _, wp = sample_waypoints(trajectory, tolerance_m=1.0)
    items = mission_items(wp, altitude_m=ALTITUDE_M, home_item=True)
    upload_mission(link, items, timeout_s=0.3, retries=10)
    assert len(fake.state.mission_items) == len(items)


def test_mission_upload_gives_up_with_a_typed_error(make_fake, make_link):
    fake = make_fake("px4")
    link = make_link(fake)
    link.wait_heartbeat(timeout_s=5.0)
    fake.faults.link_up = False
    items = mission_items(np.array([[0.0, 0.0], [10.0, 0.0]]), altitude_m=ALTITUDE_M)
    with pytest.raises(MissionUploadError, match="no reply after 2 retries"):
        upload_mission(link, items, timeout_s=0.2, retries=2)
    assert fake.state.mission_items == []  # nothing half-stored


def test_fly_plan_as_an_auto_mission(make_fake, make_link, trajectory):
    # ArduPilot: home in slot 0, AUTO from item 1 (the PX4 side of the protocol is covered above)
    fake = make_fake("ardupilot")
    link = make_link(fake)
    report = fly_plan(link, trajectory, altitude_m=ALTITUDE_M, rate_hz=RATE_HZ, time_scale=TIME_SCALE, mission_upload=True)
    assert report.outcome == "completed", (report.message, report.events)
    assert "mission_uploaded" in [e.kind for e in report.events]
    # AUTO flies the waypoint polyline at its own pace: the path error is what is meaningful
    assert report.tracking.path_p95_m < 2.0, report.tracking
