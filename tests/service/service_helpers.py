"""Helpers of the service tests (imported by the test modules; fixtures live in conftest)."""

from __future__ import annotations

import copy
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from gcs.cli.demo_cmd import scenario_mission
from gcs.link.signing import is_signed_packet
from tests.real_sitl import SITL_DIR as SITL_DIR  # re-exported to the service tests
from tests.real_sitl import require_sitl as _require_sitl

TOKEN = "test-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


BACKENDS = ("sqlite", "postgres")  # every service test that takes `settings` or `client` runs on both


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` and its threads (/proc/<pid>/stat)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def alive(pid: int) -> bool:
    """Process ``pid`` exists and is not a zombie (one reaped between the open and the read is gone: ESRCH)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False


def until(predicate: Any, timeout_s: float, what: str) -> float:
    """Poll ``predicate`` until true; returns the seconds it took, fails naming ``what`` after ``timeout_s``."""
    t0 = time.monotonic()
    while not predicate():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"{what}: not within {timeout_s} s")
        time.sleep(0.02)
    return time.monotonic() - t0


def small_mission(**planner: Any) -> dict[str, Any]:
    """Scenario 2 on a 21 x 21 grid with 21 time samples: plans in well under a second."""
    mission = copy.deepcopy(scenario_mission())
    mission["planner"].update({"grid_points": 21, "time_samples": 21, "elevation_degree": 20, **planner})
    return mission


def hop_mission(**planner: Any) -> dict[str, Any]:
    """:func:`small_mission` next to the fakes' home, for the tests of what happens during a
    flight (a hold, a kill, a restart), not of the scenario's plan: 80 m east from (5, 10) in
    scenario 2's 30 s (so a test acting on the flight while it flies its plan has the time it
    had). The mission has no origin, so its frame is the vehicle's local one, home at (0, 0):
    the flight's transit is 11 m, where scenario 2's start (5, 100) is 100 m away (20 s of
    simulated time)."""
    mission = small_mission(**planner)
    mission.update(start={"position_m": [5, 10], "heading_deg": 90}, goal={"position_m": [85, 10]})
    return mission


def sitl_mission(**planner: Any) -> dict[str, Any]:
    """:func:`small_mission` at speeds the SITL airframes hold: a vehicle flight now passes the
    vehicle's limits to the drag check, and PX4 SIH's drag tops it out at 10.4 m/s (the
    M100 preset plans 14-17 m/s); 60 deg/s at 9 m/s turns within a 45 deg tilt."""
    mission = small_mission(**planner)
    mission["vehicle"] = {"v_min_m_s": 0.0, "v_max_m_s": 9.0, "turn_rate_max_deg_s": 60.0}
    return mission


def wait_job(client: Any, job_id: int, *, timeout_s: float = 60.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while True:
        job = client.get(f"/api/v1/jobs/{job_id}").json()
        if job["status"] not in ("queued", "running"):
            return job
        if time.monotonic() > deadline:
            raise AssertionError(f"job {job_id} still {job['status']} after {timeout_s} s")
        time.sleep(0.05)


def planned_mission(client: Any, mission: dict[str, Any]) -> int:
    mid = client.post("/api/v1/missions", json=mission).json()["id"]
    job = wait_job(client, client.post(f"/api/v1/missions/{mid}/plan").json()["id"])
    assert job["status"] == "succeeded", job
    return mid


def register_vehicle(client: Any, url: str, *, name: str | None = None, timeout_s: float = 10.0) -> int:
    """Register the vehicle at ``url`` and wait for its first heartbeat; its id."""
    body = {"url": url} if name is None else {"url": url, "name": name}
    vehicle = client.post("/api/v1/vehicles", json=body, headers=AUTH)
    assert vehicle.status_code == 201, vehicle.text
    vid = int(vehicle.json()["id"])
    until(lambda: client.get(f"/api/v1/vehicles/{vid}").json()["connected"], timeout_s,
          f"a heartbeat from vehicle {vid} ({url})")
    return vid


def ok(response: Any, code: int = 200) -> Any:
    """The JSON of ``response``, which must have status ``code`` (its text is the failure message)."""
    assert response.status_code == code, response.text
    return response.json()


@contextmanager
def served(tmp_path: Path, **env: str) -> Iterator[Any]:
    """A real ``gcs serve`` on 127.0.0.1 (a SQLite file under ``tmp_path``, the environment ``env``)
    and an httpx client with the token, for the ``with`` block."""
    import httpx

    from gcs.api.server import ServiceProcess

    with ServiceProcess(db_url=f"sqlite:///{tmp_path / 'gcs.db'}", token=TOKEN, data_dir=tmp_path / "data",
                        log_path=tmp_path / "service.log", env=env or None) as service:
        with httpx.Client(base_url=service.url, headers=AUTH, timeout=120) as client:
            yield client


# The DJI Matrice 100 missions plan up to 17 m/s: a vehicle set up to fly them at that speed
M100_SPEED = {"px4": {"MPC_XY_VEL_MAX": 17.0}, "ardupilot": {"WPNAV_SPEED": 1700.0}}


class FakeProcess:
    """``python -m sitl_fixtures`` as a child process (its physics off this process's GIL)."""

    def __init__(self, *, flavor: str, time_scale: float, seed: int = 0,
                 params: dict[str, float] | None = None, ready_after_s: float = 2.0) -> None:
        # A short settle (the real autopilots take 35-44 s before they arm).
        self.args = [sys.executable, "-m", "sitl_fixtures", "--flavor", flavor, "--listen",
                     "udpin:127.0.0.1:0", "--time-scale", str(time_scale), "--seed", str(seed),
                     "--ready-after", f"{ready_after_s:g}"]
        for name, value in (params or {}).items():
            self.args += ["--param", f"{name}={value:g}"]
        if flavor == "px4":
            # PX4 leaves OFFBOARD after COM_OF_LOSS_T seconds of simulated time without a
            # setpoint; keep that at 1 s of wall time, as on a real vehicle at scale 1, so a
            # loaded CI machine's scheduling pause is not mistaken for a lost stream.
            self.args += ["--param", f"COM_OF_LOSS_T={1.0 * time_scale:g}"]
        self.proc: subprocess.Popen[str] | None = None
        self.port = 0

    def __enter__(self) -> FakeProcess:
        self.proc = subprocess.Popen(self.args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        line = self.proc.stdout.readline() if self.proc.stdout else ""
        match = re.search(r"127\.0\.0\.1:(\d+)", line)
        if match is None:
            self.proc.kill()
            self.proc.communicate(timeout=10)  # reaps it and closes the pipe
            raise RuntimeError(f"fake autopilot did not start: {line!r}")
        self.port = int(match.group(1))
        return self

    @property
    def url(self) -> str:
        return f"udpout:127.0.0.1:{self.port}"

    def __exit__(self, *exc: object) -> None:
        if self.proc is not None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
            if self.proc.stdout is not None:
                self.proc.stdout.close()


# The real autopilots beside the checkout (../shared/sitl, or GCS_SITL_DIR): PX4 SIH in real
# time, ArduCopter at --speedup 4
SITL_SPEEDUP = {"px4": 1.0, "ardupilot": 4.0}


def require_sitl(*flavors: str) -> None:
    """Skip, saying why, without the SITL builds of ``flavors`` (default: both) (a user's clone);
    a failure under GCS_REQUIRE_SITL=1."""
    _require_sitl(*(flavors or SITL_SPEEDUP))


GCS_SYSTEM_ID = 255  # the service's vehicle links (gcs.link.VehicleLink's default)


class Relay:
    """The radio between a vehicle and the service: binds ``vehicle_port`` (the port the vehicle
    sends to: ArduCopter SITL's SERIAL1 target, a fake's ``peer``; 0 picks one) and passes the
    vehicle's packets to the service and the service's back. The service connects with
    :attr:`service_url`: ``udpin:`` (``service_speaks_first=False``: the relay sends to the port
    the service binds, and the service answers whoever it heard) or ``udpout:`` (the relay binds
    a port the service sends to; nothing reaches the service before it has spoken).

    It keeps what the service sent (``sent``: ``(run, signing timestamp, signed?)`` per packet,
    ``run`` being :attr:`run` when it passed; one MAVLink packet per datagram, as
    gcs.link.transport sends) and the signed packets the vehicle sent (``heard``, the first 100),
    and :meth:`inject` puts a second sender's packets on the channel, towards the service.
    Unlike the service's .tlog it misses nothing when the service is killed."""

    def __init__(self, vehicle_port: int = 0, *, service_speaks_first: bool = False) -> None:
        import socket
        import threading

        from sitl_fixtures import real_sitl

        self.vehicle_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicle_side.bind(("127.0.0.1", vehicle_port))
        self.vehicle_port = int(self.vehicle_side.getsockname()[1])
        self.service_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.service_side.bind(("127.0.0.1", 0))
        self._service: tuple[str, int] | None = None
        if service_speaks_first:
            self.service_port = int(self.service_side.getsockname()[1])
            self.service_url = f"udpout:127.0.0.1:{self.service_port}"
        else:
            self.service_port = real_sitl.free_udp_port()
            self.service_url = f"udpin:127.0.0.1:{self.service_port}"
            self._service = ("127.0.0.1", self.service_port)
        self._learn_service = service_speaks_first
        self.run = 0
        self.sent: list[tuple[int, int, bool]] = []
        self.heard: list[bytes] = []
        self._vehicle: tuple[str, int] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._pass, name="relay", daemon=True)
        self._thread.start()

    def _pass(self) -> None:
        import select

        while not self._stop.is_set():
            ready, _, _ = select.select([self.vehicle_side, self.service_side], [], [], 0.1)
            for sock in ready:
                try:
                    data, sender = sock.recvfrom(65535)
                    if sock is self.vehicle_side:
                        self._vehicle = sender
                        if is_signed_packet(data) and len(self.heard) < 100:
                            self.heard.append(data)
                        if self._service is not None:
                            self.service_side.sendto(data, self._service)
                    else:
                        if self._learn_service:
                            self._service = sender
                        self._keep(data)
                        if self._vehicle is not None:
                            self.vehicle_side.sendto(data, self._vehicle)
                except OSError:  # the service is not running (an ICMP "port unreachable" came back)
                    continue

    def _keep(self, data: bytes) -> None:
        import struct

        # MAVLink 2: 0xFD, length, incompat flags, compat flags, sequence, system id (byte 5), ...
        if len(data) > 12 and data[0] == 0xFD and data[5] == GCS_SYSTEM_ID:
            low, high = struct.unpack("<IH", data[-12:-6]) if is_signed_packet(data) else (0, 0)
            self.sent.append((self.run, low + (high << 32), is_signed_packet(data)))

    def inject(self, packets: list[bytes], *, gap_s: float = 0.01) -> None:
        """Send ``packets`` (raw bytes) to the service from the channel, ``gap_s`` apart."""
        if self._service is None:
            raise RuntimeError("the service has not spoken on the channel yet")
        for packet in packets:
            self.service_side.sendto(packet, self._service)
            time.sleep(gap_s)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.vehicle_side.close()
        self.service_side.close()

