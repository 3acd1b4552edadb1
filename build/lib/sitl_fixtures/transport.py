"""Server-side sockets on 127.0.0.1 behind one small interface.

`open_transport("udpin:127.0.0.1:14550")` binds a UDP socket and answers the
address it last heard from, like an autopilot's telemetry port waiting for a
GCS (an optional fixed peer makes it talk first). `"tcpin:127.0.0.1:5760"`
listens and serves one client at a time, accepting the next one after a
disconnect. Port 0 picks a free port; `address` is the bound one.

Both are non-blocking and driven by the fake's single loop thread through
`poll(timeout_s)` (returns the (bytes, sender) chunks that arrived; sender is
None for TCP), `adopt_peer(sender)` and `send(data)`. The UDP server adopts a
sender as its peer only when the caller says so (after a valid, accepted
MAVLink message), so stray or unsigned datagrams cannot steer telemetry.
Only loopback hosts are accepted (team rule: nothing leaves 127.0.0.1).
"""

from __future__ import annotations

import selectors
import socket
from typing import Protocol

from sitl_fixtures.errors import ConfigError, TransportError

LOOPBACK_HOSTS = frozenset({"127.0.0.1", "localhost"})
_MAX_DATAGRAM = 65535


class Transport(Protocol):
    """What the fake needs from a socket."""

    @property
    def address(self) -> tuple[str, int]: ...

    @property
    def has_peer(self) -> bool: ...

    @property
    def connection_count(self) -> int: ...

    def poll(self, timeout_s: float) -> list[tuple[bytes, tuple[str, int] | None]]: ...

    def adopt_peer(self, sender: tuple[str, int] | None) -> None: ...

    def send(self, data: bytes) -> None: ...

    def close(self) -> None: ...


def parse_listen(listen: str) -> tuple[str, str, int]:
    """Split "udpin:HOST:PORT" / "tcpin:HOST:PORT" into (kind, host, port)."""
    parts = listen.split(":")
    if len(parts) != 3 or parts[0] not in ("udpin", "tcpin"):
        raise ConfigError(
            f"listen must look like 'udpin:127.0.0.1:PORT' or 'tcpin:127.0.0.1:PORT', got {listen!r}"
        )
    kind, host, port_text = parts
    if host not in LOOPBACK_HOSTS:
        raise ConfigError(f"listen host must be 127.0.0.1 (loopback only), got {host!r}")
    try:
        port = int(port_text)
    except ValueError:
        raise ConfigError(f"listen port must be an integer 0..65535, got {port_text!r}") from None
    if not 0 <= port <= 65535:
        raise ConfigError(f"listen port must be in 0..65535, got {port}")
    return kind, "127.0.0.1", port


def open_transport(listen: str, *, peer: tuple[str, int] | None = None) -> Transport:
    """Bind the socket described by `listen` and return its transport."""
    kind, host, port = parse_listen(listen)
    if peer is not None and peer[0] not in LOOPBACK_HOSTS:
        raise ConfigError(f"peer host must be 127.0.0.1 (loopback only), got {peer[0]!r}")
    if peer is not None and not 0 < int(peer[1]) <= 65535:
        raise ConfigError(f"peer port must be in 1..65535, got {peer[1]!r}")
    if kind == "udpin":
        return UdpServer(host, port, peer=peer)
    if peer is not None:
        raise ConfigError("a fixed peer is only meaningful for udpin:, got one with tcpin:")
    return TcpServer(host, port)


class UdpServer:
    """A bound UDP socket that replies to the last sender (or a fixed peer)."""

    def __init__(self, host: str, port: int, *, peer: tuple[str, int] | None = None) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((host, port))
        except OSError as exc:
            self._sock.close()
            raise TransportError(f"cannot bind udp {host}:{port}: {exc}") from exc
        self._sock.setblocking(False)
        self._peer = peer
        self._peers_seen: set[tuple[str, int]] = set()
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._sock, selectors.EVENT_READ)

    @property
    def address(self) -> tuple[str, int]:
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    @property
    def has_peer(self) -> bool:
        return self._peer is not None

    @property
    def connection_count(self) -> int:
        return len(self._peers_seen)

    def poll(self, timeout_s: float) -> list[tuple[bytes, tuple[str, int] | None]]:
        chunks: list[tuple[bytes, tuple[str, int] | None]] = []
        if not self._selector.select(timeout_s):
            return chunks
        while True:
            try:
                data, sender = self._sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return chunks
            except ConnectionRefusedError:
                # ICMP port unreachable from an earlier send: the GCS went away.
                continue
            chunks.append((data, (str(sender[0]), int(sender[1]))))

    def adopt_peer(self, sender: tuple[str, int] | None) -> None:
        """Answer `sender` from now on (the last address a valid message came from)."""
        if sender is not None:
            self._peer = sender
            self._peers_seen.add(sender)

    def send(self, data: bytes) -> None:
        if self._peer is None:
            return
        try:
            self._sock.sendto(data, self._peer)
        except (BlockingIOError, ConnectionRefusedError):
            pass  # a full buffer or an absent listener loses the datagram, as UDP does

    def close(self) -> None:
        self._selector.close()
        self._sock.close()


class TcpServer:
    """A listening TCP socket serving one client at a time."""

    def __init__(self, host: str, port: int) -> None:
        self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._listener.bind((host, port))
            self._listener.listen(4)
        except OSError as exc:
            self._listener.close()
            raise TransportError(f"cannot listen on tcp {host}:{port}: {exc}") from exc
        self._listener.setblocking(False)
        self._client: socket.socket | None = None
        self._accepted = 0
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._listener, selectors.EVENT_READ)

    @property
    def address(self) -> tuple[str, int]:
        host, port = self._listener.getsockname()[:2]
        return str(host), int(port)

    @property
    def has_peer(self) -> bool:
        return self._client is not None

    @property
    def connection_count(self) -> int:
        """How many clients have been accepted so far (a new one means a fresh parser)."""
        return self._accepted

    def poll(self, timeout_s: float) -> list[tuple[bytes, tuple[str, int] | None]]:
        chunks: list[tuple[bytes, tuple[str, int] | None]] = []
        for key, _ in self._selector.select(timeout_s):
            if key.fileobj is self._listener:
                self._accept()
            else:
                chunks.extend((data, None) for data in self._read())
        return chunks

    def adopt_peer(self, sender: tuple[str, int] | None) -> None:
        """Nothing to do: a TCP client is the peer while it is connected."""

    def _accept(self) -> None:
        if self._client is not None:
            return  # one client at a time; the next waits in the backlog
        try:
            client, _ = self._listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        client.setblocking(False)
        client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._client = client
        self._accepted += 1
        self._selector.unregister(self._listener)
        self._selector.register(client, selectors.EVENT_READ)

    def _read(self) -> list[bytes]:
        chunks: list[bytes] = []
        if self._client is None:
            return chunks
        while True:
            try:
                data = self._client.recv(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return chunks
            except OSError:
                data = b""
            if not data:
                self._drop_client()
                return chunks
            chunks.append(data)

    def _drop_client(self) -> None:
        if self._client is None:
            return
        self._selector.unregister(self._client)
        self._client.close()
        self._client = None
        self._selector.register(self._listener, selectors.EVENT_READ)

    def send(self, data: bytes) -> None:
        if self._client is None:
            return
        try:
            self._client.sendall(data)
        except (BlockingIOError, InterruptedError):
            pass  # the client is not reading; drop rather than stall the vehicle loop
        except OSError:
            self._drop_client()

    def close(self) -> None:
        self._drop_client()
        self._selector.close()
        self._listener.close()
