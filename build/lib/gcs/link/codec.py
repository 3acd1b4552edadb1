"""pymavlink's generated MAVLink 2 codec wired to a :class:`Transport`, and the .tlog format.

The codec is ``pymavlink.dialects.v20.ardupilotmega.MAVLink(file, srcSystem,
srcComponent)``: ``send()`` packs and writes to ``file``, ``parse_buffer()``
decodes bytes we hand it. ``file`` here is a small writer that forwards to the
transport and to the .tlog, so no socket lives in the codec.

.tlog: every raw packet, in and out, preceded by its receive/send time as an
8-byte big-endian count of microseconds since the Unix epoch; this is what
MAVProxy writes and what MAVProxy, QGroundControl and Mission Planner replay.
"""

from __future__ import annotations

import struct
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs.link.signing import KEY_BYTES, SignedMAVLink, SigningConfig, now_ticks
from gcs.link.transport import Transport

MAVLink = mavlink2.MAVLink
SIGNING_KEY_BYTES = KEY_BYTES
_TLOG_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Appends timestamped raw packets to a .tlog file; thread-safe."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: BinaryIO | None = self.path.open("wb")
        self._lock = threading.Lock()

    def write(self, packet: bytes, *, time_s: float | None = None) -> None:
        stamp_us = int((time.time() if time_s is None else time_s) * 1e6)
        with self._lock:
            if self._file is not None:
                self._file.write(_TLOG_STAMP.pack(stamp_us) + packet)

    def flush(self) -> None:
        """Push what was written so far to the file (a reader may open it while the link runs)."""
        with self._lock:
            if self._file is not None:
                self._file.flush()

    def close(self) -> None:
        with self._lock:
            if self._file is not None:
                self._file.close()
                self._file = None


def read_tlog(path: str | Path) -> Iterator[tuple[int, Any]]:
    """Yield ``(timestamp_us, message)`` from a .tlog written by :class:`TlogWriter`."""
    data = Path(path).read_bytes()
    parser = MAVLink(None)
    parser.robust_parsing = True
    pos = 0
    while pos + _TLOG_STAMP.size < len(data):
        (stamp_us,) = _TLOG_STAMP.unpack_from(data, pos)
        pos += _TLOG_STAMP.size
        length = _packet_length(data, pos)
        if length is None:
            raise ValueError(f"{path}: no MAVLink packet at byte {pos}")
        msgs = parser.parse_buffer(data[pos : pos + length]) or []
        pos += length
        for msg in msgs:
            yield stamp_us, msg


def _packet_length(data: bytes, pos: int) -> int | None:
    if pos >= len(data):
        return None
    if data[pos] == 0xFD:  # MAVLink 2: 10-byte header, payload, 2-byte CRC, optional 13-byte signature
        payload_len, incompat = data[pos + 1], data[pos + 2]
        return 12 + payload_len + (13 if incompat & 0x01 else 0)
    if data[pos] == 0xFE:  # MAVLink 1
        return 8 + data[pos + 1]
    return None


class _Writer:
    """The ``file`` pymavlink writes packed packets to."""

    def __init__(self, transport: Transport, tlog: TlogWriter | None) -> None:
        self._transport = transport
        self._tlog = tlog
        self.log = True  # False while a secret (SETUP_SIGNING) goes out: never into the .tlog

    def write(self, packet: bytes) -> None:
        if self._tlog is not None and self.log:
            self._tlog.write(bytes(packet))
        self._transport.send_bytes(bytes(packet))


def make_codec(
    transport: Transport,
    *,
    system_id: int,
    component_id: int,
    tlog: TlogWriter | None = None,
    signing_key: bytes | None = None,
    signing_link_id: int = 0,
    accept_unsigned: bool = False,
    signing: SigningConfig | None = None,
    start_ticks: int | None = None,
) -> SignedMAVLink:
    """A MAVLink 2 codec writing to ``transport`` (and ``tlog``).

    With ``signing`` (or the shorthand ``signing_key`` and ``signing_link_id``) every
    outgoing packet is signed, starting at timestamp ``start_ticks`` (default: the wall
    clock), and incoming packets with a bad or missing signature are dropped and counted
    (:class:`gcs.link.signing.SigningCounters`), except the unsigned message ids the
    config allows (``accept_unsigned``: every id).
    """
    for name, value in (("system_id", system_id), ("component_id", component_id)):
        if not 1 <= value <= 255:
            raise ValueError(f"{name} must be in 1..255, got {value}")
    mav = SignedMAVLink(_Writer(transport, tlog), srcSystem=system_id, srcComponent=component_id)
    mav.robust_parsing = True
    if signing is None and signing_key is not None:
        if not isinstance(signing_key, bytes | bytearray) or len(signing_key) != SIGNING_KEY_BYTES:
            got = len(signing_key) if isinstance(signing_key, bytes | bytearray) else type(signing_key).__name__
            raise ValueError(f"signing_key must be {SIGNING_KEY_BYTES} bytes, got {got}")
        signing = SigningConfig(key=bytes(signing_key), link_id=signing_link_id,
                                allow_all_unsigned=accept_unsigned)
    if signing is not None:
        mav.configure(signing, start_ticks=now_ticks() if start_ticks is None else start_ticks)
    return mav
