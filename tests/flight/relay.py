"""A UDP relay between the ground station and a vehicle that can cut either direction.

It stands where a radio link would: the vehicle (a real SITL autopilot, which
sends to ``vehicle_port``, or the fake, which listens at ``vehicle_addr``) talks
to one socket, the ground station (``udpout:127.0.0.1:<gcs_port>``) to the other.
``drop_up`` loses what the ground station sends (its heartbeat and setpoints),
``drop_down`` what the vehicle sends; both together are a link loss.
"""

from __future__ import annotations

import contextlib
import select
import socket
import threading


class UdpRelay:
    def __init__(self, *, vehicle_addr: tuple[str, int] | None = None, vehicle_port: int = 0) -> None:
        self.vehicle_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicle_sock.bind(("127.0.0.1", vehicle_port))
        self.gcs_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.gcs_sock.bind(("127.0.0.1", 0))
        self.vehicle_addr = vehicle_addr
        self.gcs_addr: tuple[str, int] | None = None
        self.drop_up = False
        self.drop_down = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="udp-relay", daemon=True)
        self._thread.start()

    @property
    def gcs_url(self) -> str:
        return f"udpout:127.0.0.1:{self.gcs_sock.getsockname()[1]}"

    def cut(self, up: bool = True, down: bool = True) -> None:
        self.drop_up, self.drop_down = up, down

    def restore(self) -> None:
        self.drop_up = self.drop_down = False

    def inject(self, data: bytes) -> None:
        """Send ``data`` to the vehicle as if it came from the ground station's side."""
        if self.vehicle_addr is not None:
            self.vehicle_sock.sendto(data, self.vehicle_addr)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        for sock in (self.vehicle_sock, self.gcs_sock):
            sock.close()

    def _run(self) -> None:
        socks = [self.vehicle_sock, self.gcs_sock]
        while not self._stop.is_set():
            ready, _, _ = select.select(socks, [], [], 0.05)
            for sock in ready:
                try:
                    data, addr = sock.recvfrom(65535)
                except OSError:
                    continue
                with contextlib.suppress(OSError):
                    if sock is self.gcs_sock:
                        self.gcs_addr = addr
                        if not self.drop_up and self.vehicle_addr is not None:
                            self.vehicle_sock.sendto(data, self.vehicle_addr)
                    else:
                        self.vehicle_addr = addr
                        if not self.drop_down and self.gcs_addr is not None:
                            self.gcs_sock.sendto(data, self.gcs_addr)
