"""The flight's offboard-loss failsafe (gcs.link.failsafe) on the fake autopilots, over the
real MAVLink parameter protocol: PX4 holds when the stream stops, and the operator's value
comes back after the flight; an operator's Return, Land or Hold, and ArduCopter, are left alone."""

from __future__ import annotations

import pytest

from gcs.link import ParamClient, offboard_loss_hold


def _connected(make_fake, make_link, flavor, **params):
    fake = make_fake(flavor, params=params)
    link = make_link(fake)
    link.wait_heartbeat(timeout_s=5.0)
    return fake, link


def test_px4_position_fallback_becomes_hold_for_the_block_and_is_restored(make_fake, make_link):
    fake, link = _connected(make_fake, make_link, "px4")
    assert fake.params.get("COM_OBL_RC_ACT") == 0  # PX4's default: Position, which needs RC
    with offboard_loss_hold(link, client=ParamClient(link, timeout_s=0.3, retries=3)) as note:
        assert note == "COM_OBL_RC_ACT 0 -> 5 (Hold)"
        assert fake.params.get("COM_OBL_RC_ACT") == 5  # what the vehicle itself holds
    assert fake.params.get("COM_OBL_RC_ACT") == 0
    with pytest.raises(RuntimeError, match="flight crashed"), offboard_loss_hold(link):
        assert fake.params.get("COM_OBL_RC_ACT") == 5
        raise RuntimeError("flight crashed")
    assert fake.params.get("COM_OBL_RC_ACT") == 0
    assert ParamClient(link).read("COM_OBL_RC_ACT").value == 0


@pytest.mark.parametrize("chosen", [3, 4, 5])
def test_px4_operators_return_land_or_hold_is_kept(chosen, make_fake, make_link):
    fake, link = _connected(make_fake, make_link, "px4", COM_OBL_RC_ACT=chosen)
    with offboard_loss_hold(link) as note:
        assert note is None
        assert fake.params.get("COM_OBL_RC_ACT") == chosen
    assert fake.params.get("COM_OBL_RC_ACT") == chosen


def test_ardupilot_guided_needs_nothing_set(make_fake, make_link):
    fake, link = _connected(make_fake, make_link, "ardupilot")
    before = {name: fake.params.get(name) for name in ("FS_GCS_ENABLE", "GUID_TIMEOUT")}
    with offboard_loss_hold(link) as note:
        assert note is None
    assert {name: fake.params.get(name) for name in before} == before
