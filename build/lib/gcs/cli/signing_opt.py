"""``--signing-key FILE``, shared by ``gcs fly`` and ``gcs vehicle``: a signed MAVLink 2 link.

The file holds the 32-byte key as 64 hex digits, base64, or 32 raw bytes (``gcs vehicle
setup-signing --generate`` writes one, mode 0600). The link's last signing timestamp is kept
beside it in ``FILE.stamp`` (at least every 30 s and at exit), so a later run starts past it.
A malformed or unreadable file is a usage error (exit 2) naming the file, never its content.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import click

from gcs.link import signing as link_signing

F = TypeVar("F", bound=Callable[..., Any])


def signing_key_option(func: F) -> F:
    """The ``--signing-key FILE`` option (``signing_key_path``)."""
    return click.option(
        "--signing-key", "signing_key_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
        help="Sign the link with the MAVLink 2 key in FILE (64 hex digits, base64 or 32 raw bytes); "
             "unsigned or badly signed vehicle messages are refused (HEARTBEAT, RADIO_STATUS, "
             "ADSB_VEHICLE, COLLISION excepted). The timestamp persists in FILE.stamp.")(func)


def stamp_path(key_path: Path) -> Path:
    return key_path.with_name(key_path.name + ".stamp")


def signing_config(key_path: Path | None) -> link_signing.SigningConfig | None:
    """The link's signing from ``--signing-key`` (None: unsigned); BadParameter on a bad file."""
    if key_path is None:
        return None
    try:
        key = link_signing.read_key_file(key_path)
    except link_signing.KeyFileError as exc:
        raise click.BadParameter(str(exc), param_hint="--signing-key") from None
    return link_signing.SigningConfig(key=key, timestamp_path=stamp_path(key_path))
