"""MAVLink 2 message signing on a link: keys, key files, timestamps, counters, provisioning.

The signing itself is pymavlink's (``MAVLink.signing``: a 32-byte secret, a link id,
a 48-bit timestamp in 10 us ticks since 2015-01-01, per-stream replay checks). This
module adds what a ground station needs around it (docs/operator.md#signed-links):

- :func:`generate_key`, :func:`parse_key`, :func:`read_key_file`, :func:`write_key_file`:
  a key file holds 64 hex digits, the base64 of 32 bytes, or the 32 raw bytes; it is
  written owner-only (0600) and never printed.
- :class:`TimestampStore`: the last timestamp the link signed with, persisted at least
  every :data:`PERSIST_PERIOD_S` and at close; a new link starts
  :data:`RESTART_MARGIN_TICKS` past it (or at the wall clock, whichever is later), as
  ArduPilot does with its own, so timestamps never go backwards across restarts.
- :class:`SignedMAVLink`: pymavlink's codec that also says *why* a packet was refused
  (:class:`SigningCounters`: unsigned, bad signature, replay, stale timestamp) and checks
  the signature before it touches the replay table, so a forged packet cannot advance a
  stream's timestamp. Unsigned packets are accepted only for the message ids of
  :data:`ALLOW_UNSIGNED` (HEARTBEAT, RADIO_STATUS, ADSB_VEHICLE, COLLISION).

Giving a vehicle its key (SETUP_SIGNING) is :mod:`gcs.link.provisioning`.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import os
import secrets
import struct
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs.link.errors import LinkError

KEY_BYTES = 32
EPOCH_S = 1420070400  # 2015-01-01T00:00:00Z
TICKS_PER_S = 100_000  # 10 us
RESTART_MARGIN_TICKS = 60 * TICKS_PER_S  # ArduPilot starts one minute past its stored timestamp
PERSIST_PERIOD_S = 30.0  # ArduPilot saves every 30 s; the margin covers what a crash loses
NEW_STREAM_WINDOW_TICKS = 60 * TICKS_PER_S  # pymavlink's (and the C library's) one minute
MAX_KEY_FILE_BYTES = 4096
ALLOW_UNSIGNED: frozenset[int] = frozenset({
    mavlink2.MAVLINK_MSG_ID_HEARTBEAT,
    mavlink2.MAVLINK_MSG_ID_RADIO_STATUS,
    mavlink2.MAVLINK_MSG_ID_ADSB_VEHICLE,
    mavlink2.MAVLINK_MSG_ID_COLLISION,
})


class SigningError(LinkError):
    """Signing could not be set up: a bad key file, an armed vehicle, no proof it signs."""


class SigningUnsupported(SigningError):
    """The autopilot has no MAVLink 2 signing (PX4 v1.15 and earlier)."""


class KeyFileError(SigningError, ValueError):
    """A key file is unreadable or does not hold a 32-byte key; the message names the file."""


# keys -------------------------------------------------------------------------------------
def generate_key() -> bytes:
    """A new random 32-byte signing key (``secrets``)."""
    return secrets.token_bytes(KEY_BYTES)


def parse_key(data: bytes | str, *, source: str = "key") -> bytes:
    """The 32-byte key from 64 hex digits, the base64 of 32 bytes, or 32 raw bytes.

    Surrounding whitespace is ignored. Raises :class:`KeyFileError` naming ``source`` and
    what is wrong, never the key material.
    """
    raw = data.encode("utf-8") if isinstance(data, str) else bytes(data)
    if len(raw) == KEY_BYTES and not isinstance(data, str):
        return raw  # raw binary (PX4's key file keeps the key this way)
    try:
        text = raw.decode("ascii").strip()
    except UnicodeDecodeError:
        raise KeyFileError(
            f"{source}: expected 64 hex digits, base64 of 32 bytes or 32 raw bytes; "
            f"got {len(raw)} bytes that are not text"
        ) from None
    if not text:
        raise KeyFileError(f"{source}: empty; expected 64 hex digits (a 32-byte key)")
    if all(c in "0123456789abcdefABCDEF" for c in text):
        if len(text) != 2 * KEY_BYTES:
            raise KeyFileError(f"{source}: a hex key must be 64 digits (32 bytes), got {len(text)} digits")
        return bytes.fromhex(text)
    try:
        decoded = base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError):
        raise KeyFileError(
            f"{source}: neither hex (0-9a-f) nor base64; expected 64 hex digits or the base64 of 32 bytes"
        ) from None
    if len(decoded) != KEY_BYTES:
        raise KeyFileError(f"{source}: base64 decodes to {len(decoded)} bytes, a key is {KEY_BYTES}")
    return decoded


def read_key_file(path: str | Path) -> bytes:
    """The key in ``path`` (see :func:`parse_key`); :class:`KeyFileError` naming the file."""
    file = Path(path)
    try:
        with file.open("rb") as fh:
            data = fh.read(MAX_KEY_FILE_BYTES + 1)
    except OSError as exc:
        raise KeyFileError(f"key file {file}: cannot read it: {exc.strerror or exc}") from None
    if len(data) > MAX_KEY_FILE_BYTES:
        raise KeyFileError(f"key file {file}: over {MAX_KEY_FILE_BYTES} bytes, not a key file")
    return parse_key(data, source=f"key file {file}")


def write_key_file(path: str | Path, key: bytes) -> Path:
    """Write ``key`` as 64 hex digits to ``path``, owner-only (0600), atomically; returns the path."""
    check_key(key)
    return _write_private(Path(path), key.hex().encode("ascii") + b"\n")


def check_key(key: object) -> bytes:
    """``key`` if it is 32 bytes; ``ValueError`` with its length otherwise."""
    if not isinstance(key, bytes | bytearray) or len(key) != KEY_BYTES:
        got = f"{len(key)} bytes" if isinstance(key, bytes | bytearray) else type(key).__name__
        raise ValueError(f"a signing key must be {KEY_BYTES} bytes, got {got}")
    return bytes(key)


def is_signed_packet(packet: bytes) -> bool:
    """A MAVLink 2 packet with the signed flag (not whether the signature is good)."""
    return len(packet) > 2 and packet[0] == 0xFD and bool(packet[2] & 0x01)


def key_fingerprint(key: bytes) -> str:
    """8 hex digits that tell two keys apart in a log without revealing either."""
    return hashlib.sha256(b"gcs-signing-fingerprint" + key).hexdigest()[:8]


def _write_private(path: Path, data: bytes) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, data)
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)
    return path


# timestamps -------------------------------------------------------------------------------
def now_ticks(time_s: float | None = None) -> int:
    """The signing timestamp of ``time_s`` (default now): 10 us ticks since 2015-01-01."""
    t = time.time() if time_s is None else time_s
    return max(int((t - EPOCH_S) * TICKS_PER_S), 0)


class TimestampStore:
    """The last signing timestamp of one link, in a small owner-only file (decimal ticks)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def load(self) -> int | None:
        """The stored timestamp, or None when there is none (or it is unreadable)."""
        try:
            text = self.path.read_text(encoding="ascii").strip()
        except (OSError, UnicodeDecodeError):
            return None
        return int(text) if text.isascii() and text.isdigit() else None

    def save(self, ticks: int) -> None:
        """Store ``ticks`` unless a later one is stored already (never backwards)."""
        stored = self.load()
        if stored is not None and stored >= ticks:
            return
        _write_private(self.path, f"{int(ticks)}\n".encode("ascii"))

    def start_ticks(self, *, time_s: float | None = None) -> int:
        """Where a new link starts: past the stored timestamp by a minute, or now if later."""
        stored = self.load()
        start = now_ticks(time_s)
        return start if stored is None else max(start, stored + RESTART_MARGIN_TICKS)


# configuration and counters -----------------------------------------------------------------
@dataclass(frozen=True)
class SigningConfig:
    """How a link signs: the 32-byte ``key`` (never shown by ``repr``), the ``link_id``
    put in outgoing signatures, where the timestamp persists (None: nowhere, the link
    starts at the wall clock) and the message ids accepted unsigned."""

    key: bytes = field(repr=False)
    link_id: int = 0
    timestamp_path: Path | None = None
    allow_unsigned: frozenset[int] = ALLOW_UNSIGNED
    allow_all_unsigned: bool = False  # check what is signed, accept what is not (a test's lenient peer)

    def __post_init__(self) -> None:
        check_key(self.key)
        if not 0 <= int(self.link_id) <= 255:
            raise ValueError(f"link_id must be in 0..255, got {self.link_id}")

    @property
    def fingerprint(self) -> str:
        return key_fingerprint(self.key)


@dataclass
class SigningCounters:
    """What the link refused, by reason, and what it let through unsigned (the allowlist)."""

    signed_accepted: int = 0
    unsigned_rejected: int = 0
    unsigned_allowed: int = 0
    bad_signature: int = 0  # a wrong key or a tampered packet
    replay: int = 0  # a timestamp not past the stream's last one
    stale_timestamp: int = 0  # a new stream more than a minute behind our timestamp

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)

    @property
    def rejected(self) -> int:
        return self.unsigned_rejected + self.bad_signature + self.replay + self.stale_timestamp


class SignedMAVLink(mavlink2.MAVLink):
    """pymavlink's codec, counting why packets are refused (see the module docstring)."""

    def __init__(self, file: Any, srcSystem: int, srcComponent: int) -> None:  # noqa: N803 - pymavlink's names
        super().__init__(file, srcSystem=srcSystem, srcComponent=srcComponent)
        self.counters = SigningCounters()
        self._allow: frozenset[int] = frozenset()
        self._allow_all = False
        self._signed_failed = False

    def configure(self, config: SigningConfig, *, start_ticks: int) -> None:
        self.signing.secret_key = config.key
        self.signing.link_id = config.link_id
        self.signing.sign_outgoing = True
        self.signing.timestamp = max(int(start_ticks), int(self.signing.timestamp))
        self._allow = config.allow_unsigned
        self._allow_all = config.allow_all_unsigned
        self.signing.allow_unsigned_callback = self._allow_unsigned

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:  # noqa: N803
        key = self.signing.secret_key
        digest = hashlib.sha256(bytes(key) + bytes(msgbuf[:-6])).digest()[:6]
        self._signed_failed = True
        if digest != bytes(msgbuf[-6:]):
            self.counters.bad_signature += 1
            return False
        tlow, thigh = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
        stamp = tlow + (thigh << 32)
        stream = (msgbuf[-13], srcSystem, srcComponent)
        last = self.signing.stream_timestamps.get(stream)
        if last is not None and stamp <= last:
            self.counters.replay += 1
            return False
        if last is None and stamp + NEW_STREAM_WINDOW_TICKS < self.signing.timestamp:
            self.counters.stale_timestamp += 1
            return False
        ok = bool(super().check_signature(msgbuf, srcSystem, srcComponent))
        if ok:
            self._signed_failed = False
            self.counters.signed_accepted += 1
        return ok

    def _allow_unsigned(self, _mav: Any, msg_id: int) -> bool:
        if self._signed_failed:  # a badly signed packet, already counted by its reason
            self._signed_failed = False
            return False
        if self._allow_all or msg_id in self._allow:
            self.counters.unsigned_allowed += 1
            return True
        self.counters.unsigned_rejected += 1
        return False
