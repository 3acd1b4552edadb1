"""MAVLink 2 signing on the fake vehicle, as ArduPilot and PX4 (after v1.15) do it.

The signing is pymavlink's (one ``MAVLinkSigning`` shared by the fake's sending and
parsing codecs, as the C library shares one per channel); what differs between the two
autopilots is data, a :class:`SigningRules`, read from their sources:

- ArduPilot (libraries/GCS_MAVLink/GCS_Signing.cpp): SETUP_SIGNING sets the key and
  timestamp and stores them (refused while armed: "ERROR: Won't setup signing when
  armed"); a key of zeros with timestamp 0 turns signing off; unsigned packets are
  accepted on channel 0 (USB; SERIAL0 in SITL) and for RADIO_STATUS and RADIO on any
  channel; the timestamp is saved every 30 s, a boot starts one minute past the saved
  one, and it follows GPS time (the fake's: the wall clock at boot plus simulated time).
- PX4 after v1.15 (src/modules/mavlink/mavlink_sign_control.cpp): the key and timestamp
  live in a key file (32 key bytes then the 8-byte timestamp, mode 0600) written on
  SETUP_SIGNING (no armed check) and read at boot as they are; unsigned RADIO_STATUS,
  ADSB_VEHICLE and COLLISION are accepted; MAV_SIGN_CFG is modelled at 1 (signing
  required except on USB). PX4 v1.15 itself has no signing: its profile has no rules.

The store is a file (ArduPilot's storage area, PX4's key file) so a restarted fake keeps
its key and timestamp, as the real ones do.
"""

from __future__ import annotations

import os
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from pymavlink.dialects.v20 import ardupilotmega as mavlink

EPOCH_S = 1420070400.0  # 2015-01-01, the MAVLink signing timestamp origin
TICKS_PER_S = 100_000
KEY_BYTES = 32
_ARDUPILOT_MAGIC = 0x3852FCD1
_ARDUPILOT_RECORD = struct.Struct("<IQ32s")  # magic, timestamp, key (struct SigningKey)
_PX4_RECORD = struct.Struct("<32sQ")  # key, timestamp (MAVLINK_SECRET_FILE)


def wall_ticks() -> int:
    """Now as a signing timestamp: 10 us ticks since 2015-01-01."""
    return int((time.time() - EPOCH_S) * TICKS_PER_S)


@dataclass(frozen=True)
class SigningRules:
    """How one autopilot signs; see the module docstring for where each value comes from."""

    source: str
    allow_unsigned: frozenset[int]
    unsigned_on_usb: bool
    armed_refusal: str | None  # STATUSTEXT when SETUP_SIGNING arrives armed; None: accepted
    boot_margin_ticks: int  # added to the stored timestamp at boot
    save_period_s: float | None  # how often the timestamp is saved (None: only on SETUP_SIGNING)
    gps_time: bool  # the timestamp jumps to GPS (wall) time with a fix
    store_format: Literal["ardupilot", "px4"]


ARDUPILOT_SIGNING = SigningRules(
    source="ArduPilot GCS_Signing.cpp",
    allow_unsigned=frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavlink.MAVLINK_MSG_ID_RADIO}),
    unsigned_on_usb=True,
    armed_refusal="ERROR: Won't setup signing when armed",
    boot_margin_ticks=60 * TICKS_PER_S,
    save_period_s=30.0,
    gps_time=True,
    store_format="ardupilot",
)

PX4_SIGNING = SigningRules(
    source="PX4 mavlink_sign_control.cpp (after v1.15)",
    allow_unsigned=frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavlink.MAVLINK_MSG_ID_ADSB_VEHICLE,
                              mavlink.MAVLINK_MSG_ID_COLLISION}),
    unsigned_on_usb=True,
    armed_refusal=None,
    boot_margin_ticks=0,
    save_period_s=None,
    gps_time=False,
    store_format="px4",
)


class VehicleSigning:
    """The fake's signing state: the key, the shared pymavlink signing object, the store.

    ``usb`` says the fake's port is the autopilot's USB channel (unsigned accepted there).
    ``key`` provisions a key as if SETUP_SIGNING had set it before boot.
    """

    def __init__(self, rules: SigningRules, *, store: Path | None, usb: bool, key: bytes | None) -> None:
        self.rules = rules
        self.store = store
        self.usb = usb
        self.rejected_unsigned = 0
        self.setups = 0
        self._signing: Any = mavlink.MAVLink(None).signing
        self._signing.allow_unsigned_callback = self._accept_unsigned
        self._last_save_s = time.monotonic()
        self._boot_ticks = wall_ticks()  # the GPS clock: the wall clock at boot plus simulated time
        stored = self._load()
        if stored is not None:
            stored_key, stamp = stored
            off = stored_key == bytes(KEY_BYTES) and stamp == 0
            self._set(stored_key, 0 if off else stamp + rules.boot_margin_ticks)
        if key is not None:
            self._set(key, max(wall_ticks(), self.timestamp))
            self._save()

    # state ----------------------------------------------------------------------
    @property
    def enabled(self) -> bool:
        return self._signing.secret_key is not None

    @property
    def timestamp(self) -> int:
        return int(self._signing.timestamp)

    def attach(self, mav: Any) -> None:
        """Make ``mav`` (a pymavlink codec of the fake) sign and check with this state."""
        mav.signing = self._signing

    def _set(self, key: bytes, stamp: int) -> None:
        if key == bytes(KEY_BYTES) and stamp == 0:  # both autopilots: zeros switch signing off
            self._signing.secret_key = None
            self._signing.sign_outgoing = False
            self._signing.timestamp = 0
            return
        self._signing.secret_key = bytes(key)
        self._signing.sign_outgoing = True
        self._signing.timestamp = int(stamp)

    def _accept_unsigned(self, _mav: Any, msg_id: int) -> bool:
        if (self.usb and self.rules.unsigned_on_usb) or msg_id in self.rules.allow_unsigned:
            return True
        self.rejected_unsigned += 1
        return False

    # SETUP_SIGNING and the store ------------------------------------------------
    def setup(self, msg: Any, *, armed: bool) -> str | None:
        """Handle SETUP_SIGNING; returns the STATUSTEXT of a refusal (None: taken)."""
        if armed and self.rules.armed_refusal is not None:
            return self.rules.armed_refusal
        self._set(bytes(msg.secret_key), int(msg.initial_timestamp))
        self.setups += 1
        self._save()
        return None

    def tick(self, *, sim_time_s: float) -> None:
        """Follow GPS time (ArduPilot) and save the timestamp when its period has passed (every 30 s).

        The fake's GPS clock is the wall clock at boot plus the simulated time, so at a time
        scale above 1 it runs ahead of the wall clock, as SITL's does at a speed-up."""
        if self.rules.gps_time and self.enabled:
            gps = self._boot_ticks + int(sim_time_s * TICKS_PER_S)
            self._signing.timestamp = max(int(self._signing.timestamp), gps)
        period = self.rules.save_period_s
        if period is not None and time.monotonic() - self._last_save_s >= period:
            self._save()

    def close(self) -> None:
        if self.rules.save_period_s is not None:
            self._save()

    def _save(self) -> None:
        self._last_save_s = time.monotonic()
        if self.store is None:
            return
        key = self._signing.secret_key or bytes(KEY_BYTES)
        stamp = self.timestamp
        if self.rules.store_format == "ardupilot":
            data = _ARDUPILOT_RECORD.pack(_ARDUPILOT_MAGIC, stamp, key)
        else:
            data = _PX4_RECORD.pack(key, stamp)
        self.store.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.store, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            os.write(fd, data)
        finally:
            os.close(fd)

    def _load(self) -> tuple[bytes, int] | None:
        if self.store is None:
            return None
        try:
            data = self.store.read_bytes()
        except OSError:
            return None
        if self.rules.store_format == "ardupilot":
            if len(data) != _ARDUPILOT_RECORD.size:
                return None
            magic, stamp, key = _ARDUPILOT_RECORD.unpack(data)
            return None if magic != _ARDUPILOT_MAGIC else (bytes(key), int(stamp))
        if len(data) != _PX4_RECORD.size:  # PX4 ignores a short key file: not set yet
            return None
        key, stamp = _PX4_RECORD.unpack(data)
        return bytes(key), int(stamp)
