"""Fixtures for the fake-autopilot tests: a real pymavlink GCS on 127.0.0.1."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from pymavlink import mavutil
from sitl_support import POSITION_ONLY, mavlink  # noqa: F401  (the fixtures below use them)

from sitl_fixtures import FakeAutopilot

GCS_SYSID = 255
GCS_COMPID = mavlink.MAV_COMP_ID_MISSIONPLANNER


class Gcs:
    """A minimal test-side ground station: pymavlink's mavutil over a loopback socket."""

    def __init__(self, fake: FakeAutopilot, *, tcp: bool = False,
                 signing_key: bytes | None = None, sign: bool = True) -> None:
        _, port = fake.address
        url = f"tcp:127.0.0.1:{port}" if tcp else f"udpout:127.0.0.1:{port}"
        self.conn = mavutil.mavlink_connection(url, source_system=GCS_SYSID,
                                               source_component=GCS_COMPID, autoreconnect=False)
        if signing_key is not None and sign:
            self.conn.setup_signing(signing_key, sign_outgoing=True)
        elif signing_key is not None:
            # Verify what we receive, but send unsigned.
            self.conn.setup_signing(signing_key, sign_outgoing=False)
        self.mav = self.conn.mav
        self.fake = fake

    def close(self) -> None:
        self.conn.close()

    def heartbeat(self) -> None:
        self.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def hello(self, timeout_s: float = 3.0):
        """Announce ourselves until the fake's HEARTBEAT arrives; returns it."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.heartbeat()
            hb = self.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.3)
            if hb is not None:
                return hb
        raise AssertionError("no HEARTBEAT from the fake autopilot")

    def recv(self, msg_type: str | list[str], *, timeout_s: float = 2.0,
             where: Callable[[object], bool] | None = None):
        """The next message of `msg_type` satisfying `where`, or None after timeout_s."""
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            msg = self.conn.recv_match(type=msg_type, blocking=True, timeout=left)
            if msg is not None and (where is None or where(msg)):
                return msg

    def drain(self) -> None:
        while self.conn.recv_match(blocking=False) is not None:
            pass

    def command(self, command: int, *params: float, timeout_s: float = 2.0) -> int | None:
        """COMMAND_LONG; returns the ACK's MAV_RESULT (None: no ACK)."""
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(1, 1, command, 0, *p)
        ack = self.recv("COMMAND_ACK", timeout_s=timeout_s, where=lambda m: m.command == command)
        return None if ack is None else ack.result

    def set_mode(self, flavor: str, mode: str) -> int | None:
        from sitl_fixtures import modes

        if flavor == "px4":
            main, sub = modes.PX4_MODES[mode]
        else:
            main, sub = modes.ARDUPILOT_MODES[mode], 0
        return self.command(mavlink.MAV_CMD_DO_SET_MODE,
                            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)

    def send_setpoint(self, n: float, e: float, d: float, *, vel=(0.0, 0.0, 0.0),
                      acc=(0.0, 0.0, 0.0), yaw: float = 0.0, type_mask: int = 0b100000000000) -> None:
        # Default mask: use position, velocity, acceleration and yaw; ignore yaw rate.
        self.mav.set_position_target_local_ned_send(
            0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, type_mask, n, e, d, *vel, *acc, yaw, 0.0)

    def stream_setpoints(self, position: tuple[float, float, float], duration_s: float,
                         rate_hz: float = 50.0) -> None:
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            self.send_setpoint(*position, type_mask=0b110111111000)
            time.sleep(1.0 / rate_hz)

    def guided_takeoff(self, fake: FakeAutopilot, *, alt_m: float = 3.0) -> bool:
        """ArduPilot: GUIDED, arm, NAV_TAKEOFF; True once the fake is within 0.3 m of ``alt_m``."""
        self.hello()
        self.set_mode("ardupilot", "GUIDED")
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m)
        return fake.wait_for(lambda s: -s.position_ned_m[2] > alt_m - 0.3, 4.0)

    def enter_offboard(self, position: tuple[float, float, float], *, tries: int = 5) -> int | None:
        """Stream setpoints, then ask for OFFBOARD, streaming again before each retry.

        What a ground station does: at high time scales the fake's 1 s (simulated)
        stream timeout is tens of wall milliseconds, which a loaded CI machine can
        miss between the last setpoint and the mode command.
        """
        result = None
        for _ in range(tries):
            self.stream_setpoints(position, 0.25)
            result = self.set_mode("px4", "OFFBOARD")
            if result != mavlink.MAV_RESULT_TEMPORARILY_REJECTED:
                return result
        return result




@pytest.fixture
def fake_options() -> Callable[[str, dict[str, Any]], dict[str, Any]]:
    """make_fake's options for the fake's own tests: time scale 5, armable at once."""

    def complete(flavor: str, options: dict[str, Any]) -> dict[str, Any]:
        options.setdefault("time_scale", 5.0)
        # Protocol tests arm at once; the boot delay itself has its own tests.
        options.setdefault("ready_after_s", 0.0)
        return options

    return complete


@pytest.fixture
def make_gcs() -> Iterator[Callable[..., Gcs]]:
    """Factory of test GCS connections, closed at teardown."""
    made: list[Gcs] = []

    def make(fake: FakeAutopilot, **kwargs: object) -> Gcs:
        gcs = Gcs(fake, **kwargs)
        made.append(gcs)
        return gcs

    yield make
    for gcs in made:
        gcs.close()
