"""Where the service keeps each vehicle's MAVLink signing key and link timestamp.

``DATA_DIR/signing/`` (mode 0700) holds ``vehicle-ID.key`` (64 hex digits, mode 0600) and
``vehicle-ID.stamp`` (the link's last signing timestamp, persisted by the vehicle process).
The database keeps only the key's fingerprint; no key is ever returned by the API or
logged. A key passes to a vehicle process as the path of its file, never in its config.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

from gcs.link import signing as link_signing


class KeyStore:
    """The signing directory of one service."""

    def __init__(self, data_dir: str | Path) -> None:
        self.root = Path(data_dir) / "signing"

    def _ensure_root(self) -> None:
        self.root.mkdir(parents=True, exist_ok=True)
        os.chmod(self.root, 0o700)

    def key_path(self, vehicle_id: int) -> Path:
        return self.root / f"vehicle-{int(vehicle_id)}.key"

    def stamp_path(self, vehicle_id: int) -> Path:
        return self.root / f"vehicle-{int(vehicle_id)}.stamp"

    def save(self, vehicle_id: int, key: bytes) -> Path:
        """Write the vehicle's key (0600); a new key starts a new timestamp file."""
        self._ensure_root()
        with contextlib.suppress(FileNotFoundError):
            self.stamp_path(vehicle_id).unlink()
        return link_signing.write_key_file(self.key_path(vehicle_id), key)

    def load(self, vehicle_id: int) -> bytes:
        return link_signing.read_key_file(self.key_path(vehicle_id))

    def has(self, vehicle_id: int) -> bool:
        return self.key_path(vehicle_id).is_file()

    def delete(self, vehicle_id: int) -> None:
        for path in (self.key_path(vehicle_id), self.stamp_path(vehicle_id)):
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
