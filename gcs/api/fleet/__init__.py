"""The vehicle fleet: a process per vehicle, supervised from the service (see :mod:`.core`).

Its names load on first use, so a vehicle process (which imports :mod:`.child` only) does not
pay for the service's web and database stack.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from gcs.api.fleet.core import ActiveFlight, Fleet

__all__ = ["ActiveFlight", "Fleet"]


def __getattr__(name: str) -> Any:
    if name not in __all__:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module("gcs.api.fleet.core"), name)
    globals()[name] = value
    return value
