"""Flying a plan on a vehicle, built on the MAVLink client :mod:`gcs.link` (docs/architecture.md#the-link-to-a-vehicle).

- ``flight``    ``Flight`` / ``fly_plan``: the whole flight and its failure policy;
- ``options``   ``FlightOptions``, the phases and the progress a flight reports;
- ``recorder``  what a flight saw, sample by sample, and its tracking error;
- ``report``    events, tracking error statistics, failure policy, the JSON summary.

This module is the face other packages import; its names load on first use.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from gcs.faces import lazy_face

if TYPE_CHECKING:
    from gcs.flight.flight import Flight, fly_plan
    from gcs.flight.options import FlightOptions, FlightProgress, Phase, ProgressCallback
    from gcs.flight.recorder import FlightRecorder
    from gcs.flight.report import FailurePolicy, FlightEvent, FlightReport, Outcome, TrackingStats

_MODULE_OF = {
    "Flight": "gcs.flight.flight",
    "fly_plan": "gcs.flight.flight",
    "FlightOptions": "gcs.flight.options",
    "FlightProgress": "gcs.flight.options",
    "Phase": "gcs.flight.options",
    "ProgressCallback": "gcs.flight.options",
    "FlightRecorder": "gcs.flight.recorder",
    "FailurePolicy": "gcs.flight.report",
    "FlightEvent": "gcs.flight.report",
    "FlightReport": "gcs.flight.report",
    "Outcome": "gcs.flight.report",
    "TrackingStats": "gcs.flight.report",
}

__all__ = [
    "FailurePolicy",
    "Flight",
    "FlightEvent",
    "FlightOptions",
    "FlightProgress",
    "FlightRecorder",
    "FlightReport",
    "Outcome",
    "Phase",
    "ProgressCallback",
    "TrackingStats",
    "fly_plan",
]


__getattr__ = lazy_face(__name__, _MODULE_OF)
