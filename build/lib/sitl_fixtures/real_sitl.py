"""Start and stop the real autopilots' SITL builds: PX4 SIH and ArduCopter SITL.

The fake autopilot in this package stands in for a vehicle in fast tests; the
standard for "it flies" is the real flight code. This module starts the
upstream PX4 (with its built-in SIH simulator) or ArduCopter SITL binaries
from a directory laid out as::

    SITL_DIR/px4/bin/px4          SITL_DIR/px4/etc/...
    SITL_DIR/ardupilot/arducopter SITL_DIR/ardupilot/copter.parm

in a fresh writable working directory each, on free loopback ports, and stops
them by process id. The ground station talks to the returned ``gcs_url``
(``udpin:127.0.0.1:PORT``: the autopilot sends to that port, and answers the
address a ground station's packets come from).

- PX4: instance ``-i N`` shifts its own ports (UDP 18570+N, 14580+N, 14280+N,
  13030+N, 19450+N) and names its daemon socket ``/tmp/px4-sock-N``; N is the
  first instance whose ports and socket are free. The GCS link's remote port
  is set with ``-o PORT`` in a copy of ``etc/`` (PX4 sends to 14550 otherwise,
  whatever N is). The ``px4-NAME`` command links that PX4's start-up script
  calls are made anew in the run directory (a read-only or copied tree may
  have lost them as links).
- ArduCopter: ``-I N`` shifts its ports by 10 N (SERIAL0 TCP 5760+10N, which
  it opens on every interface: keep it on a loopback-only machine); SERIAL1
  is ``udpclient:127.0.0.1:PORT``. ``speedup`` runs it K times faster than
  real time.

Boot is done when the first HEARTBEAT reaches the GCS port; the vehicle is
then still settling (PX4 refuses to arm for 20-30 s, ArduCopter's EKF needs
about 40 s of simulated time): waiting for that is the ground station's job.
Built only on the standard library and pymavlink, like the rest of the package.
"""

from __future__ import annotations

import contextlib
import fcntl
import math
import os
import shutil
import signal
import socket
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_fixtures.errors import SitlError

SitlFlavor = Literal["px4", "ardupilot"]
PX4_BASE_PORTS = (18570, 14580, 14280, 13030, 19450)
ARDUPILOT_BASE_TCP = 5760
DEFAULT_HOME = (45.0, 7.0, 0.0, 0.0)  # lat, lon, alt AMSL, heading (deg)


class SitlUnavailable(SitlError):
    """The SITL binaries are not where they were looked for."""


class SitlBootError(SitlError):
    """A SITL process exited or sent no heartbeat in time; the message has its log's tail."""


@dataclass
class SitlProcess:
    """One running SITL autopilot. ``gcs_url`` is what a ground station connects to."""

    flavor: SitlFlavor
    process: subprocess.Popen[bytes]
    workdir: Path
    log_path: Path
    gcs_port: int
    instance: int
    speedup: float = 1.0
    boot_wall_s: float = 0.0
    started_at: float = field(default_factory=time.monotonic)

    @property
    def gcs_url(self) -> str:
        return f"udpin:127.0.0.1:{self.gcs_port}"

    @property
    def pid(self) -> int:
        return self.process.pid

    def alive(self) -> bool:
        return self.process.poll() is None

    def log_tail(self, lines: int = 30) -> str:
        try:
            text = self.log_path.read_text(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-lines:])

    def stop(self, *, timeout_s: float = 10.0) -> None:
        """SIGTERM the process group (PX4 stops cleanly on it), SIGKILL after ``timeout_s``."""
        if self.process.poll() is not None:
            return
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.process.pid, signal.SIGTERM)
        try:
            self.process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.process.pid, signal.SIGKILL)
            self.process.wait(timeout=5.0)

    def kill(self) -> None:
        """SIGKILL at once (a crash, as far as the ground station can tell)."""
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.process.pid, signal.SIGKILL)
        self.process.wait(timeout=5.0)

    def __enter__(self) -> SitlProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def binaries_present(sitl_dir: str | Path, flavor: SitlFlavor) -> bool:
    """True when ``sitl_dir`` holds the flavour's executable."""
    root = Path(sitl_dir)
    exe = root / "px4" / "bin" / "px4" if flavor == "px4" else root / "ardupilot" / "arducopter"
    return exe.is_file() and os.access(exe, os.X_OK)


def start(
    flavor: SitlFlavor,
    sitl_dir: str | Path,
    workdir: str | Path,
    *,
    speedup: float = 1.0,
    home: tuple[float, float, float, float] = DEFAULT_HOME,
    boot_timeout_s: float = 60.0,
) -> SitlProcess:
    """Start one SITL autopilot in ``workdir`` (created; must be writable) and wait for its boot.

    Raises :class:`SitlUnavailable` when the binaries are missing and
    :class:`SitlBootError` when it dies or sends no heartbeat within ``boot_timeout_s``.
    ``speedup`` runs the simulator K times faster than real time (ArduCopter's ``--speedup``;
    PX4 SIH's lockstep ``PX4_SIM_SPEED_FACTOR``, which its start-up script also uses to
    lengthen the link-loss timeouts by the factor).
    """
    root = Path(sitl_dir).resolve()
    if not binaries_present(root, flavor):
        raise SitlUnavailable(f"no {flavor} SITL executable under {root}")
    run = Path(workdir).resolve()
    run.mkdir(parents=True, exist_ok=True)
    gcs_port = free_udp_port()
    if not (speedup > 0 and math.isfinite(speedup)):
        raise ValueError(f"speedup must be a finite number > 0, got {speedup}")
    if flavor == "px4":
        sitl = _start_px4(root, run, gcs_port=gcs_port, home=home, speedup=speedup)
    elif flavor == "ardupilot":
        sitl = _start_ardupilot(root, run, gcs_port=gcs_port, speedup=speedup, home=home)
    else:
        raise ValueError(f"flavor must be 'px4' or 'ardupilot', got {flavor!r}")
    try:
        _wait_first_heartbeat(sitl, timeout_s=boot_timeout_s)
    except BaseException:
        sitl.stop()
        raise
    sitl.boot_wall_s = time.monotonic() - sitl.started_at
    return sitl


# PX4 ------------------------------------------------------------------------------------
def _start_px4(root: Path, run: Path, *, gcs_port: int, home: tuple[float, float, float, float],
               speedup: float = 1.0) -> SitlProcess:
    instance = _free_px4_instance()
    bin_dir = run / "bin"
    bin_dir.mkdir(exist_ok=True)
    src_bin = root / "px4" / "bin"
    _symlink(src_bin / "px4", bin_dir / "px4")
    for entry in src_bin.iterdir():
        name = entry.name
        if not name.startswith("px4-"):
            continue
        if name.endswith(".sh"):
            shutil.copyfile(entry, bin_dir / name)
        else:
            _symlink(Path("px4"), bin_dir / name)
    etc = run / "etc"
    if etc.exists():
        shutil.rmtree(etc)
    shutil.copytree(root / "px4" / "etc", etc)
    for path in etc.rglob("*"):
        if path.is_file():
            path.chmod(0o644 | (0o111 if os.access(path, os.X_OK) else 0))
        elif path.is_dir():
            path.chmod(0o755)
    rc = etc / "init.d-posix" / "px4-rc.mavlink"
    text = rc.read_text()
    gcs_line = "mavlink start -x -u $udp_gcs_port_local -r 4000000 -f"
    if gcs_line not in text:
        raise SitlUnavailable(f"{rc}: the GCS 'mavlink start' line was not found; cannot set the GCS port")
    rc.write_text(text.replace(gcs_line, f"{gcs_line} -o {gcs_port}", 1))
    rootfs = run / "rootfs"
    rootfs.mkdir(exist_ok=True)
    lat, lon, alt, _ = home
    # The start-up script hands PX4_HOME_LAT/LON to `param set SIH_LOC_LAT0/LON0`, which in
    # v1.15 are INT32 in 1e-7 degrees (read back over MAVLink): "45.0" would become 45, a
    # home 5 m from (0, 0). It never sets the altitude: SIH_LOC_H0 is set in the copy.
    sim_rc = etc / "init.d-posix" / "px4-rc.simulator"
    sim_text = sim_rc.read_text()
    lon_line = "\t\tparam set SIH_LOC_LON0 ${PX4_HOME_LON}\n"
    if lon_line not in sim_text:
        raise SitlUnavailable(f"{sim_rc}: the 'param set SIH_LOC_LON0' line was not found; cannot set the home altitude")
    sim_rc.write_text(sim_text.replace(lon_line, lon_line + "\t\tparam set SIH_LOC_H0 ${PX4_HOME_ALT}\n", 1))
    env = dict(os.environ)
    env.update({
        "PX4_SYS_AUTOSTART": "10040", "PX4_SIMULATOR": "sihsim", "PX4_SIM_MODEL": "sihsim_quadx",
        "PX4_HOME_LAT": f"{round(lat * 1e7)}", "PX4_HOME_LON": f"{round(lon * 1e7)}", "PX4_HOME_ALT": f"{alt:g}",
    })
    env.pop("PX4_SIM_SPEED_FACTOR", None)
    if speedup != 1.0:
        env["PX4_SIM_SPEED_FACTOR"] = f"{speedup:g}"
    log_path = run / "px4.log"
    cmd = [str(bin_dir / "px4"), "-d", str(etc), "-w", str(rootfs), "-i", str(instance)]
    process = _popen(cmd, cwd=run, env=env, log_path=log_path)
    return SitlProcess("px4", process, run, log_path, gcs_port, instance, speedup=speedup)


_INSTANCE_LOCKS: list[int] = []  # lock files held for this process's life: one instance per PX4 boot


def _free_px4_instance() -> int:
    """The first instance number no other process holds: its lock file, its socket and its ports.

    The lock (flock on /tmp/gcs-px4-instance-N.lock, released when this process exits) closes the
    window between choosing N and PX4 creating its socket, when two test workers boot at once.
    """
    for n in range(1, 64):
        if Path(f"/tmp/px4-sock-{n}").exists() and _socket_in_use(Path(f"/tmp/px4-sock-{n}")):
            continue
        if not all(_udp_port_free(base + n) for base in PX4_BASE_PORTS):
            continue
        if _hold_instance("px4", n):
            return n
    raise SitlBootError("no free PX4 instance number (ports 1857N..., /tmp/px4-sock-N all taken)")


def _socket_in_use(path: Path) -> bool:
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        try:
            sock.connect(str(path))
        except OSError:
            return False
        return True


# ArduCopter --------------------------------------------------------------------------------
def _start_ardupilot(
    root: Path, run: Path, *, gcs_port: int, speedup: float, home: tuple[float, float, float, float]
) -> SitlProcess:
    instance = _free_ardupilot_instance()
    exe = root / "ardupilot" / "arducopter"
    lat, lon, alt, hdg = home
    cmd = [
        str(exe), "--model", "+", "--speedup", f"{speedup:g}",
        "--defaults", str(root / "ardupilot" / "copter.parm"), "-I", str(instance),
        "--home", f"{lat},{lon},{alt},{hdg}", "-w",
        "--serial0", "tcp:0", "--serial1", f"udpclient:127.0.0.1:{gcs_port}",
    ]
    log_path = run / "arducopter.log"
    process = _popen(cmd, cwd=run, env=dict(os.environ), log_path=log_path)
    return SitlProcess("ardupilot", process, run, log_path, gcs_port, instance, speedup=speedup)


def _free_ardupilot_instance() -> int:
    for n in range(1, 64):
        ports_tcp = (ARDUPILOT_BASE_TCP + 10 * n, ARDUPILOT_BASE_TCP + 3 + 10 * n)
        if all(_tcp_port_free(p) for p in ports_tcp) and _udp_port_free(5501 + 10 * n) \
                and _hold_instance("ardupilot", n):
            return n
    raise SitlBootError("no free ArduCopter instance number (TCP 5760+10N taken)")


def _hold_instance(kind: str, n: int) -> bool:
    """Take instance ``n`` of ``kind`` for this process's life (an flock on a lock file); False if taken.

    It closes the window between choosing a free instance and the autopilot binding its ports,
    when two test workers boot at once.
    """
    fd = os.open(f"/tmp/gcs-{kind}-instance-{n}.lock", os.O_CREAT | os.O_RDWR, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return False
    _INSTANCE_LOCKS.append(fd)
    return True


# shared ------------------------------------------------------------------------------------
def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing is bound to right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _port_free(port: int, kind: int) -> bool:
    """Nothing is bound to ``port`` on any interface (``kind``: SOCK_DGRAM or SOCK_STREAM)."""
    with socket.socket(socket.AF_INET, kind) as sock:
        try:
            sock.bind(("0.0.0.0", port))
        except OSError:
            return False
        return True


def _udp_port_free(port: int) -> bool:
    return _port_free(port, socket.SOCK_DGRAM)


def _tcp_port_free(port: int) -> bool:
    return _port_free(port, socket.SOCK_STREAM)


def _symlink(target: Path, link: Path) -> None:
    if link.is_symlink() or link.exists():
        link.unlink()
    link.symlink_to(target)


def _popen(cmd: list[str], *, cwd: Path, env: dict[str, str], log_path: Path) -> subprocess.Popen[bytes]:
    log = open(log_path, "wb")  # noqa: SIM115 - the child keeps it; closed with the process
    try:
        return subprocess.Popen(
            cmd, cwd=cwd, env=env, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
            start_new_session=True,  # its own process group: stop() signals the whole tree
        )
    finally:
        log.close()


def _wait_first_heartbeat(sitl: SitlProcess, *, timeout_s: float) -> None:
    """Listen on the GCS port until the autopilot's first HEARTBEAT arrives, then let go of it."""
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    mav.robust_parsing = True
    deadline = time.monotonic() + timeout_s
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", sitl.gcs_port))
        sock.settimeout(0.2)
        while time.monotonic() < deadline:
            if not sitl.alive():
                raise SitlBootError(
                    f"{sitl.flavor} SITL exited with code {sitl.process.returncode} during boot; "
                    f"log {sitl.log_path}:\n{sitl.log_tail()}"
                )
            try:
                data, _ = sock.recvfrom(65535)
            except TimeoutError:
                continue
            for msg in mav.parse_buffer(data) or []:
                if msg.get_type() == "HEARTBEAT" and msg.autopilot in (
                    mavlink.MAV_AUTOPILOT_PX4, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
                ):
                    return
    raise SitlBootError(
        f"{sitl.flavor} SITL sent no heartbeat to 127.0.0.1:{sitl.gcs_port} within {timeout_s:.0f} s; "
        f"log {sitl.log_path}:\n{sitl.log_tail()}"
    )
