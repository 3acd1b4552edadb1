"""Byte transports under the MAVLink codec, and pymavlink-style connection strings.

A :class:`Transport` moves whole MAVLink packets as bytes; the codec
(:mod:`gcs.link.codec`, pymavlink's generated ``MAVLink``) never touches a
socket, so tests can inject any transport (httpx's seams). Connection strings follow pymavlink's
(docs/architecture.md#the-link-to-a-vehicle):

- ``udpin:HOST:PORT``  bind and answer whoever sends first (``udp:`` is a synonym);
- ``udpout:HOST:PORT`` send to HOST:PORT (the GCS must speak first: it heartbeats at 1 Hz);
- ``tcp:HOST:PORT``    connect to a TCP server;
- an IPv6 HOST is bracketed: ``udpout:[::1]:14550`` (an unbracketed one is ambiguous and refused);
- ``/dev/ttyXXX[,BAUD]`` or ``serial:/dev/ttyXXX[:BAUD]``  a serial port (needs pyserial).
"""

from __future__ import annotations

import select
import socket
import threading
from dataclasses import dataclass
from typing import Literal, Protocol

from gcs.link.errors import ConnectionLost

_RECV_SIZE = 65535


class Transport(Protocol):
    """What the link needs from a byte pipe. ``recv_bytes`` returns ``b""`` on a timeout.

    The transports here also have ``pending() -> bool``: bytes have arrived that nobody has
    read yet (the flight clock tells a late reader from a silent vehicle with it).
    """

    description: str

    def send_bytes(self, data: bytes) -> None: ...

    def recv_bytes(self, timeout_s: float) -> bytes: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection string."""

    kind: Literal["udpin", "udpout", "tcp", "serial"]
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 57600


def parse_connection_string(url: str) -> Endpoint:
    """Parse a pymavlink-style connection string; raises ``ValueError`` naming what is wrong."""
    if not isinstance(url, str) or not url.strip():
        raise ValueError(f"connection string must be a non-empty string, got {url!r}")
    text = url.strip()
    if text.startswith("/dev/") or text.upper().startswith("COM"):
        device, _, baud = text.partition(",")
        return Endpoint(kind="serial", device=device, baud=_parse_int(baud or "57600", "baud", url))
    scheme, sep, rest = text.partition(":")
    if not sep:
        raise ValueError(
            f"connection string {url!r}: expected udpin:HOST:PORT, udpout:HOST:PORT, "
            "tcp:HOST:PORT or a serial device"
        )
    scheme = scheme.lower()
    if scheme == "serial":
        device, _, baud = rest.rpartition(":") if rest.count(":") else (rest, "", "")
        return Endpoint(kind="serial", device=device or rest, baud=_parse_int(baud or "57600", "baud", url))
    kinds: dict[str, Literal["udpin", "udpout", "tcp"]] = {
        "udpin": "udpin", "udp": "udpin", "udpout": "udpout", "tcp": "tcp"}
    if scheme not in kinds:
        raise ValueError(
            f"connection string {url!r}: unknown scheme {scheme!r}, expected one of "
            "udpin, udp, udpout, tcp, serial"
        )
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host:
        raise ValueError(f"connection string {url!r}: expected {scheme}:HOST:PORT")
    if host.startswith("[") and host.endswith("]") and len(host) > 2:
        host = host[1:-1]  # a bracketed IPv6 literal: udpout:[::1]:14550
    elif ":" in host or "[" in host or "]" in host:
        raise ValueError(
            f"connection string {url!r}: an IPv6 address must be bracketed, e.g. {scheme}:[::1]:{port_text}"
        )
    port = _parse_int(port_text, "port", url)
    if not 0 <= port <= 65535 or (port == 0 and kinds[scheme] != "udpin"):
        raise ValueError(f"connection string {url!r}: port must be in 1..65535, got {port}")
    return Endpoint(kind=kinds[scheme], host=host, port=port)


def _host_text(host: str) -> str:
    """A host as written in a connection string: IPv6 literals bracketed."""
    return f"[{host}]" if ":" in host else host


def _parse_int(text: str, what: str, url: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise ValueError(f"connection string {url!r}: {what} must be an integer, got {text!r}") from None


def open_transport(url: str, *, connect_timeout_s: float = 5.0) -> Transport:
    """Open the transport a connection string names (see the module docstring)."""
    ep = parse_connection_string(url)
    if ep.kind == "udpin":
        return UdpInTransport(ep.host, ep.port)
    if ep.kind == "udpout":
        return UdpOutTransport(ep.host, ep.port)
    if ep.kind == "tcp":
        return TcpTransport(ep.host, ep.port, connect_timeout_s=connect_timeout_s)
    return SerialTransport(ep.device, baud=ep.baud)


class UdpOutTransport:
    """UDP to a fixed peer; replies are accepted from any address (pymavlink's ``udpout:``)."""

    def __init__(self, host: str, port: int) -> None:
        self._peer = (host, port)
        if ":" in host:  # IPv6
            self._sock = socket.socket(socket.AF_INET6, socket.SOCK_DGRAM)
            self._sock.bind(("::1" if host == "::1" else "::", 0))
        else:
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._sock.bind(("127.0.0.1" if host.startswith("127.") else "0.0.0.0", 0))
        self.description = f"udpout:{_host_text(host)}:{port}"

    @property
    def local_address(self) -> tuple[str, int]:
        return self._sock.getsockname()

    def send_bytes(self, data: bytes) -> None:
        try:
            self._sock.sendto(data, self._peer)
        except OSError as exc:  # unreachable peer: UDP is fire-and-forget, the heartbeat watchdog decides
            if not isinstance(exc, ConnectionRefusedError):
                raise ConnectionLost(f"{self.description}: send failed: {exc}") from exc

    def recv_bytes(self, timeout_s: float) -> bytes:
        return _udp_recv(self._sock, timeout_s)[0]

    def pending(self) -> bool:
        """Bytes have arrived that are not read yet."""
        return _readable(self._sock)

    def close(self) -> None:
        self._sock.close()


class UdpInTransport:
    """UDP bound to HOST:PORT, answering the last address that sent to it (``udpin:``)."""

    def __init__(self, host: str, port: int) -> None:
        self._sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((host, port))
        self._peer: tuple[str, int] | None = None
        bound = self._sock.getsockname()
        self.description = f"udpin:{_host_text(bound[0])}:{bound[1]}"

    @property
    def local_address(self) -> tuple[str, int]:
        return self._sock.getsockname()

    def send_bytes(self, data: bytes) -> None:
        if self._peer is None:
            return  # nobody has spoken yet: like pymavlink, drop rather than guess
        try:
            self._sock.sendto(data, self._peer)
        except ConnectionRefusedError:
            pass

    def pending(self) -> bool:
        """Bytes have arrived that are not read yet."""
        return _readable(self._sock)

    def recv_bytes(self, timeout_s: float) -> bytes:
        data, addr = _udp_recv(self._sock, timeout_s)
        if data:
            self._peer = addr
        return data

    def close(self) -> None:
        self._sock.close()


def _readable(sock: socket.socket | None) -> bool:
    if sock is None:
        return False
    try:
        return bool(select.select([sock], [], [], 0.0)[0])
    except (OSError, ValueError):  # closed meanwhile: nothing to read
        return False


def _udp_recv(sock: socket.socket, timeout_s: float) -> tuple[bytes, tuple[str, int] | None]:
    try:
        ready, _, _ = select.select([sock], [], [], max(timeout_s, 0.0))
        if not ready:
            return b"", None
        return sock.recvfrom(_RECV_SIZE)
    except ConnectionRefusedError:
        return b"", None
    except (OSError, ValueError) as exc:
        raise ConnectionLost(f"UDP receive failed: {exc}") from exc


class TcpTransport:
    """A TCP client. A closed connection raises :class:`ConnectionLost` on the next call;
    :meth:`reconnect` tries once to open it again."""

    def __init__(self, host: str, port: int, *, connect_timeout_s: float = 5.0) -> None:
        self._addr = (host, port)
        self._timeout = connect_timeout_s
        self._lock = threading.Lock()
        self.description = f"tcp:{_host_text(host)}:{port}"
        self._sock: socket.socket | None = None
        self.reconnect()

    def reconnect(self) -> None:
        try:
            sock = socket.create_connection(self._addr, timeout=self._timeout)
        except OSError as exc:
            raise ConnectionLost(f"{self.description}: connect failed: {exc}") from exc
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.settimeout(None)
        self._drop()
        self._sock = sock

    def _drop(self) -> None:
        """Close the connection (a lost one too: its descriptor is still open)."""
        sock, self._sock = self._sock, None
        if sock is not None:
            sock.close()

    def send_bytes(self, data: bytes) -> None:
        sock = self._sock
        if sock is None:
            raise ConnectionLost(f"{self.description}: not connected")
        try:
            with self._lock:
                sock.sendall(data)
        except OSError as exc:
            self._drop()
            raise ConnectionLost(f"{self.description}: send failed: {exc}") from exc

    def pending(self) -> bool:
        """Bytes have arrived that are not read yet."""
        return _readable(self._sock)

    def recv_bytes(self, timeout_s: float) -> bytes:
        sock = self._sock
        if sock is None:
            raise ConnectionLost(f"{self.description}: not connected")
        try:
            ready, _, _ = select.select([sock], [], [], max(timeout_s, 0.0))
            if not ready:
                return b""
            data = sock.recv(_RECV_SIZE)
        except (OSError, ValueError) as exc:
            self._drop()
            raise ConnectionLost(f"{self.description}: receive failed: {exc}") from exc
        if not data:
            self._drop()
            raise ConnectionLost(f"{self.description}: closed by the peer")
        return data

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._drop()


class SerialTransport:
    """A serial port through pyserial (not a project dependency: install it to fly over a radio)."""

    def __init__(self, device: str, *, baud: int = 57600) -> None:
        try:
            import serial
        except ModuleNotFoundError:
            raise ConnectionLost(
                f"serial:{device}: pyserial is not installed (pip install pyserial)"
            ) from None
        try:
            self._port = serial.Serial(device, baudrate=baud, timeout=0)
        except (OSError, ValueError) as exc:
            raise ConnectionLost(f"serial:{device}: open failed: {exc}") from exc
        self.description = f"serial:{device}:{baud}"

    def send_bytes(self, data: bytes) -> None:
        try:
            self._port.write(data)
        except OSError as exc:
            raise ConnectionLost(f"{self.description}: write failed: {exc}") from exc

    def pending(self) -> bool:
        """Bytes have arrived that are not read yet."""
        try:
            return bool(self._port.in_waiting)
        except OSError:
            return False

    def recv_bytes(self, timeout_s: float) -> bytes:
        try:
            ready, _, _ = select.select([self._port.fileno()], [], [], max(timeout_s, 0.0))
            if not ready:
                return b""
            return bytes(self._port.read(self._port.in_waiting or 1))
        except OSError as exc:
            raise ConnectionLost(f"{self.description}: read failed: {exc}") from exc

    def close(self) -> None:
        self._port.close()
