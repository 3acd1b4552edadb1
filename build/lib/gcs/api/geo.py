"""GeoJSON export of a plan in WGS-84 (RFC 7946: ``[lon, lat, alt]``).

The mission frame (x east, y north, metres) is tied to WGS-84 by ``frame.origin``
(docs/formats.md#frames-and-units); the conversion is pyproj's azimuthal equidistant
projection about that origin, so distances from the origin are exact.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pyproj import Transformer

from gcs.api.errors import Conflict
from planner import PlanFile

SAMPLES = 201


def _aeqd(origin: dict[str, float]) -> str:
    return (
        f"+proj=aeqd +lat_0={origin['lat_deg']} +lon_0={origin['lon_deg']} "
        "+x_0=0 +y_0=0 +datum=WGS84 +units=m +no_defs"
    )


def local_to_wgs84(origin: dict[str, float]) -> Transformer:
    """A transformer from mission-frame ``(x east, y north)`` metres to ``(lon, lat)`` degrees."""
    return Transformer.from_crs(_aeqd(origin), "EPSG:4326", always_xy=True)


def wgs84_to_local(origin: dict[str, float]) -> Transformer:
    """The inverse of :func:`local_to_wgs84`: ``(lon, lat)`` degrees to mission-frame metres."""
    return Transformer.from_crs("EPSG:4326", _aeqd(origin), always_xy=True)


def plan_geojson(mission: dict[str, Any], plan: dict[str, Any], *, plan_id: int) -> dict[str, Any]:
    """A FeatureCollection: the trajectory (``SAMPLES`` points, LineString), start and end points.

    Altitudes are ``origin.alt_m + flight_altitude_m``. Raises Conflict (409) when the
    mission has no geodetic origin.
    """
    origin = (mission.get("frame") or {}).get("origin")
    if not origin:
        raise Conflict(
            f"plan {plan_id}: its mission has no frame.origin, so it has no WGS-84 position; "
            "add frame.origin {lat_deg, lon_deg, alt_m} to the mission to export GeoJSON"
        )
    traj = PlanFile.model_validate(plan).trajectory()
    t = np.linspace(0.0, traj.duration_s, SAMPLES)
    xy = traj.position(t)
    lon, lat = local_to_wgs84(origin).transform(xy[:, 0], xy[:, 1])
    alt = float(origin.get("alt_m", 0.0)) + float(mission.get("flight_altitude_m", 20.0))
    coords = np.column_stack([lon, lat, np.full_like(lon, alt)]).round(8).tolist()
    props = {"mission": plan.get("mission"), "plan_id": plan_id, "duration_s": plan.get("duration_s"),
             "objective": plan.get("objective"), "feasible": plan.get("feasible")}
    return {
        "type": "FeatureCollection",
        "features": [
            {"type": "Feature", "geometry": {"type": "LineString", "coordinates": coords},
             "properties": {**props, "role": "trajectory"}},
            {"type": "Feature", "geometry": {"type": "Point", "coordinates": coords[0]},
             "properties": {"role": "start", "time_s": 0.0}},
            {"type": "Feature", "geometry": {"type": "Point", "coordinates": coords[-1]},
             "properties": {"role": "end", "time_s": traj.duration_s}},
        ],
    }


def team_plan_geojson(mission: dict[str, Any], plan: dict[str, Any], *, plan_id: int) -> dict[str, Any]:
    """A team plan's FeatureCollection: every vehicle's features (:func:`plan_geojson`), each with
    its ``vehicle`` name in its properties. Raises Conflict (409) without a geodetic origin."""
    features = []
    for member in plan["vehicles"]:
        one = plan_geojson(mission, member["plan"], plan_id=plan_id)
        features += [{**f, "properties": {**f["properties"], "vehicle": member["name"]}} for f in one["features"]]
    return {"type": "FeatureCollection", "features": features}
