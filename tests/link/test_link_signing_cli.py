"""``gcs vehicle setup-signing`` and ``--signing-key FILE`` on ``gcs vehicle`` and ``gcs fly``, on the fake."""

from __future__ import annotations

import pytest
from click.testing import CliRunner
from link_support import RATE_HZ, TIME_SCALE
from test_link_fly_cli import _files

from gcs.cli import main
from gcs.link import signing as link_signing


def _url(fake) -> str:
    return f"udpout:127.0.0.1:{fake.address[1]}"


def _setup(fake, key_file, runner):
    setup = runner.invoke(main, ["vehicle", "setup-signing", "--connect", _url(fake),
                                 "--signing-key", str(key_file), "--generate"])
    assert setup.exit_code == 0, setup.output
    key = link_signing.read_key_file(key_file)
    assert key_file.stat().st_mode & 0o777 == 0o600 and key.hex() not in setup.output
    assert fake.state.signing_enabled
    fake.signing.usb = False  # the radio from now on: signed only


def test_setup_signing_generates_a_key_and_gcs_vehicle_signs_with_it(make_fake, tmp_path):
    fake = make_fake("ardupilot", usb=True, params={"DISARM_DELAY": 0})
    key_file = tmp_path / "quad.key"
    runner = CliRunner()
    _setup(fake, key_file, runner)
    assert fake.wait_for(lambda s: s.ready and s.prearm_ok, 5.0)
    armed = runner.invoke(main, ["vehicle", "arm", "--connect", _url(fake), "--signing-key", str(key_file)])
    assert armed.exit_code == 0, armed.output
    assert fake.state.armed
    assert link_signing.TimestampStore(tmp_path / "quad.key.stamp").load() is not None
    unsigned = runner.invoke(main, ["vehicle", "disarm", "--connect", _url(fake), "--timeout", "1.5"])
    assert unsigned.exit_code == 1  # the vehicle ignores an unsigned ground station
    assert fake.state.armed
    again = runner.invoke(main, ["vehicle", "setup-signing", "--connect", _url(fake),
                                 "--signing-key", str(key_file), "--generate"])
    assert again.exit_code == 2 and "never overwrites" in again.output


@pytest.mark.slow
def test_gcs_fly_signs_with_the_key_file(make_fake, tmp_path):
    fake = make_fake("ardupilot", usb=True)
    key_file = tmp_path / "quad.key"
    runner = CliRunner()
    _setup(fake, key_file, runner)
    before = fake.state.rejected_signatures
    plan_path, mission_path = _files(tmp_path)
    flown = runner.invoke(main, ["fly", str(plan_path), "--mission", str(mission_path), "--connect", _url(fake),
                                 "--rate", str(RATE_HZ), "--time-scale", str(TIME_SCALE),
                                 "--log-dir", str(tmp_path / "logs"), "--signing-key", str(key_file)])
    assert flown.exit_code == 0, flown.output
    assert "outcome: completed" in flown.output
    assert fake.state.rejected_signatures == before


@pytest.mark.parametrize("content, says", [
    (b"abcd", "64 digits"),
    (b"not a key!", "neither hex"),
    (b"\x00\xff" * 8, "not text"),
    (b"QUJD", "base64 decodes to 3 bytes"),
])
def test_a_malformed_key_file_is_a_usage_error(content, says, tmp_path):
    key_file = tmp_path / "bad.key"
    key_file.write_bytes(content)
    result = CliRunner().invoke(main, ["vehicle", "arm", "--connect", "udpout:127.0.0.1:9",
                                       "--signing-key", str(key_file)])
    assert result.exit_code == 2 and says in result.output and str(key_file) in result.output


def test_an_unreadable_key_file_and_px4_v1_15_are_clear_errors(make_fake, tmp_path):
    missing = CliRunner().invoke(main, ["vehicle", "arm", "--connect", "udpout:127.0.0.1:9",
                                        "--signing-key", str(tmp_path / "none.key")])
    assert missing.exit_code == 2 and "cannot read it" in missing.output
    fake = make_fake("px4")
    key_file = tmp_path / "px4.key"
    px4 = CliRunner().invoke(main, ["vehicle", "setup-signing", "--connect", _url(fake),
                                    "--signing-key", str(key_file), "--generate"])
    assert px4.exit_code == 1 and "PX4 1.15.2 has no MAVLink 2 message signing" in px4.output
    assert not key_file.exists()  # nothing stored
