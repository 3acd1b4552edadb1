"""Hostile or odd input on the wire never kills the fake; the process entry point works."""

from __future__ import annotations

import math
import signal
import socket
import subprocess
import sys
import time

import numpy as np
from sitl_support import POSITION_ONLY, mavlink

from sitl_fixtures import FakeAutopilot


def test_garbage_bytes_and_non_finite_params_are_survived(make_fake, make_gcs):
    fake = make_fake(flavor="px4", seed=1)
    gcs = make_gcs(fake)
    gcs.hello()
    rng = np.random.default_rng(0)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for _ in range(50):
            raw.sendto(rng.integers(0, 256, size=int(rng.integers(1, 300)), dtype=np.uint8).tobytes(),
                       fake.address)
    finally:
        raw.close()
    # Stray datagrams do not steer telemetry away from the GCS.
    gcs.drain()
    assert gcs.recv("HEARTBEAT", timeout_s=1.2) is not None
    nan, inf = math.nan, math.inf
    # NaN or inf where the command needs a number (the arm flag, the mode, the message id).
    for command in (mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_CMD_REQUEST_MESSAGE):
        assert gcs.command(command, nan, inf, -inf, nan, nan, nan, nan) == mavlink.MAV_RESULT_DENIED
    assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE,
                       nan) == mavlink.MAV_RESULT_DENIED
    # Non-finite setpoint fields are "not set"; absurd latitudes are ignored.
    gcs.send_setpoint(inf, nan, -inf, type_mask=POSITION_ONLY)
    gcs.mav.set_position_target_global_int_send(
        0, 1, 1, mavlink.MAV_FRAME_GLOBAL_INT, POSITION_ONLY, 2_000_000_000, 0, 10.0,
        0, 0, 0, 0, 0, 0, 0, 0)
    # PX4 stores a NaN parameter and echoes it (measured); the fake's physics then use the
    # parameter's default instead of NaN.
    gcs.mav.param_set_send(1, 1, b"MPC_XY_VEL_MAX", nan, mavlink.MAV_PARAM_TYPE_REAL32)
    assert math.isnan(gcs.recv("PARAM_VALUE").param_value)
    assert fake.wait_for(lambda s: s.time_s > 1.0, 2.0)
    # Still alive and answering.
    assert gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 242) == mavlink.MAV_RESULT_ACCEPTED
    assert np.all(np.isfinite(fake.state.position_ned_m))


def test_ardupilot_stops_when_velocity_targets_stop(make_fake, make_gcs):
    fake = make_fake(flavor="ardupilot", time_scale=10.0)
    gcs = make_gcs(fake)
    assert gcs.guided_takeoff(fake, alt_m=3.0)
    velocity_only = 0b110111000111
    gcs.send_setpoint(0, 0, 0, vel=(3.0, 0.0, 0.0), type_mask=velocity_only)
    assert fake.wait_for(lambda s: s.velocity_ned_m_s[0] > 2.9, 2.0)
    # GUID_TIMEOUT is 3 s of simulated time: then the vehicle brakes and holds.
    assert fake.wait_for(lambda s: abs(s.velocity_ned_m_s[0]) < 0.05
                         and s.time_s - s.last_setpoint_time_s > 3.0, 3.0)
    assert fake.state.mode == "GUIDED"


def test_fixed_peer_gets_heartbeats_before_it_speaks(make_fake):
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind(("127.0.0.1", 0))
    listener.settimeout(2.0)
    try:
        make_fake(flavor="ardupilot", peer=listener.getsockname())
        data, _ = listener.recvfrom(65535)
        parser = mavlink.MAVLink(None)
        msgs = parser.parse_buffer(data)
        assert msgs and msgs[0].get_type() in ("HEARTBEAT", "HOME_POSITION", "LOCAL_POSITION_NED",
                                               "GLOBAL_POSITION_INT", "ATTITUDE", "SYS_STATUS",
                                               "EXTENDED_SYS_STATE", "MISSION_CURRENT")
    finally:
        listener.close()


def test_process_entry_prints_ready_and_stops_on_sigterm():
    probe = FakeAutopilot(listen="udpin:127.0.0.1:0").start()
    port = probe.address[1]  # a free port (released below)
    probe.stop()
    with subprocess.Popen(  # leaving the block closes the pipes and reaps the process
        [sys.executable, "-m", "sitl_fixtures", "--flavor", "ardupilot",
         "--listen", f"tcpin:127.0.0.1:{port}", "--time-scale", "5", "--seed", "2"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    ) as proc:
        try:
            line = proc.stdout.readline()
            assert line.startswith("fake ardupilot autopilot listening on tcpin:127.0.0.1:")
            assert line.split()[-3].endswith(f":{port}")
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=5) == 0
        finally:
            if proc.poll() is None:
                proc.kill()


def test_process_entry_rejects_bad_arguments():
    result = subprocess.run([sys.executable, "-m", "sitl_fixtures", "--listen", "udpin:8.8.8.8:1"],
                            capture_output=True, text=True, timeout=30)
    assert result.returncode == 2
    assert "loopback" in result.stderr
    assert "Traceback" not in result.stderr
    start = time.monotonic()
    result = subprocess.run([sys.executable, "-m", "sitl_fixtures", "--peer", "127.0.0.1:x"],
                            capture_output=True, text=True, timeout=30)
    assert result.returncode == 2 and "--peer" in result.stderr
    assert time.monotonic() - start < 30


def test_process_entry_sets_parameters_and_rejects_bad_ones():
    from sitl_fixtures.__main__ import apply_params, parse_params

    fake = FakeAutopilot(listen="udpin:127.0.0.1:0")
    apply_params(fake, parse_params(["COM_OF_LOSS_T=2.5"]))
    assert fake.params.get("COM_OF_LOSS_T") == 2.5
    # No range check (the firmware has none on PARAM_SET), but the value must be a number.
    apply_params(fake, parse_params(["COM_OF_LOSS_T=1e9"]))
    assert fake.params.get("COM_OF_LOSS_T") == 1e9
    for bad, needle in (("NOPE=1", "no such parameter"), ("COM_OF_LOSS_T=nan", "finite number"),
                        ("COM_OF_LOSS_T", "NAME=VALUE")):
        result = subprocess.run([sys.executable, "-m", "sitl_fixtures", "--listen", "udpin:127.0.0.1:0",
                                 "--param", bad], capture_output=True, text=True, timeout=30)
        assert result.returncode == 2 and needle in result.stderr, result.stderr
        assert "Traceback" not in result.stderr
