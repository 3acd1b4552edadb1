"""A scan body, the one format of a camera frame's scan (docs/api.md, docs/cli.md#adaptive-flight-gcs-fly---adaptive---scans).

``{"time_s": t, "vehicle": {"position_m": [x, y], "heading_deg": h}, "detections": [[x, y], ...]}``:
the body of ``POST /missions/{id}/scans`` and each line of the file ``gcs fly --adaptive --scans``
reads. Positions in the mission frame (m), the heading in compass degrees (clockwise from north),
``time_s`` mission seconds (optional in a scan file: stamped on receipt). This module turns one
into the estimator's :class:`~estimator.map.Scan` (psi radians CCW from +x), for the service
and the flight alike.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from estimator.map import Scan
from planner import psi_from_compass


class ScanFormatError(ValueError):
    """A scan body that cannot be read; the message names the field."""


def to_scan(*, time_s: float, position_m: Sequence[float], heading_deg: float, detections_m: Any) -> Scan:
    """A :class:`Scan` from a scan's pose and detections ``(k, 2)`` (any sequence of pairs)."""
    return Scan(time_s=float(time_s), vehicle_xy_m=np.asarray(position_m, dtype=float),
                psi_rad=psi_from_compass(float(heading_deg)),
                detections_xy_m=np.asarray(detections_m, dtype=float).reshape(-1, 2))


def scan_from_body(obj: Mapping[str, Any], *, time_s: float) -> Scan:
    """A :class:`Scan` from a scan body; ``time_s`` when the body has none. ScanFormatError on a bad one."""
    try:
        vehicle = obj["vehicle"]
        return to_scan(time_s=obj.get("time_s", time_s), position_m=vehicle["position_m"],
                       heading_deg=vehicle["heading_deg"], detections_m=obj.get("detections", []))
    except (KeyError, TypeError, ValueError) as exc:
        raise ScanFormatError(f"scan needs vehicle.position_m, vehicle.heading_deg and detections: {exc}") from None
