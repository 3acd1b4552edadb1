"""The vehicle fleet: a process per vehicle, supervised from the service (see :mod:`.core`).

Its names load on first use, so a vehicle process (which imports :mod:`.child` only) does not
pay for the service's web and database stack.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from gcs.faces import lazy_face

if TYPE_CHECKING:
    from gcs.api.fleet.core import ActiveFlight, Fleet

__all__ = ["ActiveFlight", "Fleet"]


__getattr__ = lazy_face(__name__, {name: "gcs.api.fleet.core" for name in __all__})
