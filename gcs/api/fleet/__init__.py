"""The vehicle fleet: a process per vehicle, supervised from the service (see :mod:`.core`)."""

from gcs.api.fleet.core import ActiveFlight, Fleet

__all__ = ["ActiveFlight", "Fleet"]
