"""Import a search area and no-fly zones drawn in WGS-84 (GeoJSON, KML) as a mission file v2.

The area file holds one polygon (holes allowed) and at most one point, the start; each no-fly
file holds one or more polygons. ``frame.origin`` is the area's centroid, and every vertex is
converted to the mission frame with the azimuthal equidistant projection about it
(:func:`gcs.api.geo.wgs84_to_local`, the inverse of the plan's GeoJSON export). The other
blocks (vehicle, sensor, duration, planner...) come from a template mission file; its
positions are in its own frame, so its ``frame``, ``area``, ``obstacles``, ``start``, ``goal``
and a positioned ``target`` are replaced (the target by a uniform prior over the area).

Bad input raises :class:`ImportRefused` with ``(field, reason)`` pairs: an empty or unreadable
file, a feature that is not a polygon or a point, coordinates out of range, a self-intersecting
ring, a start outside the area or inside a no-fly zone. Nothing is written or stored then.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import PurePath
from typing import Any, Literal

import numpy as np
import shapely
from shapely.geometry import Point, Polygon

from gcs.api.geo import wgs84_to_local
from planner import MISSION_VERSION, MissionError, parse_mission

POLYGON_VERSION = 2  # the mission file version that brought polygon areas and no-fly zones

GeoFormat = Literal["geojson", "kml"]
DEFAULT_DURATION_S = 600.0
_FRAME_KEYS = ("version", "frame", "area", "obstacles", "start", "goal", "target")


class ImportRefused(ValueError):
    """Geometry or files that cannot become a mission; ``errors`` lists ``(field, reason)`` pairs."""

    def __init__(self, errors: list[tuple[str, str]]) -> None:
        self.errors = errors
        super().__init__("; ".join(f"{field}: {reason}" for field, reason in errors))


@dataclass(frozen=True)
class GeoSource:
    """One file's content; ``label`` names it in messages (a file name), ``field`` is where it came from."""

    content: str | bytes
    format: GeoFormat
    label: str
    field: str


@dataclass(frozen=True)
class _Shape:
    kind: Literal["polygon", "point"]
    name: str
    rings: tuple[np.ndarray, ...]  # (lon, lat) rows: the shell then the holes; one row for a point


def format_of(path: str, *, field: str = "file") -> GeoFormat:
    """``geojson`` or ``kml`` from a file name (``.geojson``/``.json``, ``.kml``); ``field`` names it in errors."""
    suffix = PurePath(path).suffix.lower()
    if suffix in (".geojson", ".json"):
        return "geojson"
    if suffix == ".kml":
        return "kml"
    raise ImportRefused([(field, f"{path}: cannot tell the format from the suffix {suffix or '(none)'!r}; "
                          "expected .geojson, .json or .kml")])


def import_mission(
    area: GeoSource, no_fly: list[GeoSource], *, template: dict[str, Any] | None = None,
    name: str | None = None, start_lat_lon: tuple[float, float] | None = None,
    duration_s: float | None = None,
) -> dict[str, Any]:
    """A validated mission file v2 (a dict) from an area file and no-fly files; raises ImportRefused."""
    errors: list[tuple[str, str]] = []
    area_shapes = _read(area)
    polygons = [s for s in area_shapes if s.kind == "polygon"]
    points = [s for s in area_shapes if s.kind == "point"]
    if len(polygons) != 1:
        raise ImportRefused([(area.field, f"{area.label}: the search area file needs exactly one polygon, "
                              f"found {len(polygons)}")])
    area_poly = _polygon(polygons[0], area, errors)
    zones: list[tuple[GeoSource, _Shape, Polygon | None]] = []
    for src in no_fly:
        shapes = _read(src)
        if not shapes:
            errors.append((src.field, f"{src.label}: no polygon in the file"))
        for shape in shapes:
            if shape.kind != "polygon":
                errors.append((src.field, f"{src.label}: {_named(shape)} is a point; a no-fly file holds polygons"))
                continue
            zones.append((src, shape, _polygon(shape, src, errors)))
    for src, shape, _poly in zones:
        if len(shape.rings) > 1:
            errors.append((src.field, f"{src.label}: no-fly zone {_named(shape)} has holes; draw it without"))
    if errors or area_poly is None:  # _polygon reported why it gave no polygon
        raise ImportRefused(errors)

    if start_lat_lon is not None:
        lat, lon = start_lat_lon
        _check_lon_lat(np.array([[lon, lat]]), "start", "--start", errors)
        start = np.array([lon, lat], dtype=float)
    elif len(points) == 1:
        start = points[0].rings[0][0]
    else:
        raise ImportRefused([("start", f"{area.label}: {len(points)} points in the area file; give the start "
                              "as its one point or as a start latitude, longitude")])
    if errors:
        raise ImportRefused(errors)
    start_pt = Point(start)
    where = f"(lat {start[1]:.7f}, lon {start[0]:.7f})"
    if not area_poly.covers(start_pt):
        errors.append(("start", f"{where} is outside the search area of {area.label}"))
    for src, shape, poly in zones:
        if poly is not None and poly.covers(start_pt):
            errors.append((src.field, f"{src.label}: no-fly zone {_named(shape)} covers the start {where}"))
    if errors:
        raise ImportRefused(errors)

    template = dict(template or {})
    alt_m = _dict(_dict(template.get("frame")).get("origin")).get("alt_m", 0.0)
    origin = {"lat_deg": round(area_poly.centroid.y, 7), "lon_deg": round(area_poly.centroid.x, 7),
              "alt_m": alt_m if isinstance(alt_m, int | float) and not isinstance(alt_m, bool) else 0.0}
    to_local = wgs84_to_local(origin)

    def local(ring: np.ndarray) -> list[list[float]]:
        x, y = to_local.transform(ring[:, 0], ring[:, 1])
        return np.column_stack([x, y]).round(3).tolist()

    shell, *holes = polygons[0].rings
    area_block: dict[str, Any] = {"kind": "polygon", "vertices_m": local(shell)}
    if holes:
        area_block["holes_m"] = [local(h) for h in holes]
    obstacles = [{"kind": "polygon", "vertices_m": local(shape.rings[0])} for _src, shape, _poly in zones]
    start_block: dict[str, Any] = {"position_m": local(start[None])[0]}
    heading = _dict(template.get("start")).get("heading_deg")
    if heading is not None:
        start_block["heading_deg"] = heading

    body = {key: value for key, value in template.items() if key not in _FRAME_KEYS}
    body["name"] = name or template.get("name") or PurePath(area.label).stem or "imported"
    # the lowest version that holds a polygon area (2); a template's team needs version 3
    body["version"] = MISSION_VERSION if body.get("team") is not None else POLYGON_VERSION
    body["frame"] = {"origin": origin}
    body["area"] = area_block
    body["obstacles"] = obstacles
    body["start"] = start_block
    body["duration_s"] = duration_s if duration_s is not None else template.get("duration_s", DEFAULT_DURATION_S)
    target = template.get("target")
    if isinstance(target, dict) and target.get("kind") == "unknown":
        body["target"] = target
    elif target is not None or _dict(template.get("planner")).get("objective", "detection") == "detection":
        xs = [v[0] for v in area_block["vertices_m"]]
        ys = [v[1] for v in area_block["vertices_m"]]
        body["target"] = {"kind": "beta", "center_m": [(min(xs) + max(xs)) / 2, (min(ys) + max(ys)) / 2],
                          "extent_m": [max(xs) - min(xs), max(ys) - min(ys)], "alpha": 1}
    try:
        parse_mission(body)
    except MissionError as exc:
        raise ImportRefused([(f"mission.{field}", reason) for field, reason in exc.errors]) from None
    return {key: body[key] for key in ("version", "name", *[k for k in body if k not in ("version", "name")])}


def _dict(value: Any) -> dict[str, Any]:
    return value if isinstance(value, dict) else {}


def _read(src: GeoSource) -> list[_Shape]:
    text = src.content.decode("utf-8", "replace") if isinstance(src.content, bytes) else src.content
    if not text.strip():
        raise ImportRefused([(src.field, f"{src.label}: the file is empty")])
    features = _geojson_features(text, src) if src.format == "geojson" else _kml_features(src)
    shapes: list[_Shape] = []
    errors: list[tuple[str, str]] = []
    for i, (feature_name, geometry) in enumerate(features, start=1):
        shapes.extend(_shapes(geometry, feature_name or f"feature {i}", src, errors))
    if errors:
        raise ImportRefused(errors)
    return shapes


def _geojson_features(text: str, src: GeoSource) -> list[tuple[str, Any]]:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ImportRefused([(src.field, f"{src.label}: not valid JSON: {exc.msg} at line {exc.lineno} "
                              f"column {exc.colno}")]) from None
    kind = data.get("type") if isinstance(data, dict) else None
    if kind == "FeatureCollection":
        raw = data.get("features")
        if not isinstance(raw, list):
            raise ImportRefused([(src.field, f"{src.label}: a FeatureCollection needs a features list")])
    elif kind == "Feature":
        raw = [data]
    elif isinstance(kind, str):
        raw = [{"type": "Feature", "geometry": data, "properties": {}}]
    else:
        raise ImportRefused([(src.field, f"{src.label}: not GeoJSON (no \"type\" member)")])
    out: list[tuple[str, Any]] = []
    for feature in raw:
        props = feature.get("properties") if isinstance(feature, dict) else None
        name = props.get("name") if isinstance(props, dict) else None
        out.append((name if isinstance(name, str) else "", feature.get("geometry") if isinstance(feature, dict) else None))
    return out


def _kml_features(src: GeoSource) -> list[tuple[str, Any]]:
    from fastkml import kml  # imported here: only a KML import pays for lxml

    content = src.content.encode() if isinstance(src.content, str) else src.content
    try:
        # bytes: lxml refuses a str that carries an encoding declaration; fastkml annotates str
        doc = kml.KML.from_string(content)  # type: ignore[arg-type]
    except Exception as exc:  # noqa: BLE001 - lxml and fastkml raise many kinds; all mean "unreadable"
        raise ImportRefused([(src.field, f"{src.label}: not a readable KML file: {exc}")]) from None
    out: list[tuple[str, Any]] = []

    def walk(features: Any) -> None:
        for f in features or []:
            if hasattr(f, "features"):
                walk(f.features)
            elif getattr(f, "geometry", None) is not None:
                out.append((f.name or "", f.geometry.__geo_interface__))
            else:
                out.append((getattr(f, "name", "") or "", None))

    try:
        walk(doc.features)
    except Exception as exc:  # noqa: BLE001 - a placemark fastkml cannot turn into a geometry
        raise ImportRefused([(src.field, f"{src.label}: a placemark cannot be read: {exc}")]) from None
    return out


def _shapes(geometry: Any, name: str, src: GeoSource, errors: list[tuple[str, str]]) -> list[_Shape]:
    kind = geometry.get("type") if isinstance(geometry, dict) else None
    shown = f"{name!r}" if not name.startswith("feature ") else name
    if kind == "GeometryCollection":
        return [s for g in geometry.get("geometries") or [] for s in _shapes(g, name, src, errors)]
    coords = geometry.get("coordinates") if isinstance(geometry, dict) else None
    if kind == "Point":
        pts = _positions([coords], src, shown, errors)
        return [] if pts is None else [_Shape("point", name, (pts,))]
    polys: list[Any] | tuple[Any, ...]
    if kind == "Polygon":
        polys = [coords]
    elif kind == "MultiPolygon":
        polys = coords if isinstance(coords, list | tuple) else [None]
    else:
        errors.append((src.field, f"{src.label}: {shown} is a {kind or 'feature without geometry'}; only polygons "
                       "(and one start point in the area file) are read"))
        return []
    out = []
    for rings in polys:
        if not isinstance(rings, list | tuple) or not rings:
            errors.append((src.field, f"{src.label}: {shown} has no rings"))
            continue
        maybe = [_positions(ring, src, shown, errors) for ring in rings]
        parsed = [p for p in maybe if p is not None]
        if len(parsed) < len(maybe):
            continue
        closed = []
        for ring in parsed:
            if len(ring) > 1 and np.array_equal(ring[0], ring[-1]):
                ring = ring[:-1]
            if len(ring) < 3:
                errors.append((src.field, f"{src.label}: {shown} has a ring of {len(ring)} distinct positions; "
                               "a polygon needs at least 3"))
                break
            closed.append(ring)
        else:
            out.append(_Shape("polygon", name, tuple(closed)))
    return out


def _positions(raw: Any, src: GeoSource, shown: str, errors: list[tuple[str, str]]) -> np.ndarray | None:
    """``(k, 2)`` (lon, lat) rows from a list of positions, each ``[lon, lat]`` or ``[lon, lat, alt]``."""
    if not isinstance(raw, list | tuple) or not all(
        isinstance(p, list | tuple) and len(p) in (2, 3)
        and all(isinstance(c, int | float) and not isinstance(c, bool) for c in p) for p in raw
    ):
        errors.append((src.field, f"{src.label}: {shown} has a position that is not [lon, lat] or [lon, lat, alt] "
                       "numbers"))
        return None
    pts = np.array([[float(p[0]), float(p[1])] for p in raw]).reshape(-1, 2)
    before = len(errors)
    _check_lon_lat(pts, src.field, f"{src.label}: {shown}", errors)
    return pts if len(errors) == before else None


def _check_lon_lat(pts: np.ndarray, field: str, what: str, errors: list[tuple[str, str]]) -> None:
    bad = ~np.isfinite(pts).all(axis=1) | (np.abs(pts[:, 0]) > 180) | (np.abs(pts[:, 1]) > 90)
    if bad.any():
        lon, lat = pts[int(np.argmax(bad))]
        errors.append((field, f"{what} has the position lon {lon}, lat {lat}, out of range "
                       "(longitude -180..180, latitude -90..90, in that order)"))


def _polygon(shape: _Shape, src: GeoSource, errors: list[tuple[str, str]]) -> Polygon | None:
    shell, *holes = shape.rings
    poly = Polygon(shell, holes)
    if not shapely.is_valid(poly):
        reason = shapely.is_valid_reason(poly)
        what, _, at = reason.partition("[")
        lon_lat = at.rstrip("]").split()
        where = f" near lon {lon_lat[0]}, lat {lon_lat[1]}" if len(lon_lat) == 2 else ""
        errors.append((src.field, f"{src.label}: {_named(shape)} is not a valid polygon: {what.lower()}{where}"))
        return None
    if not poly.area > 0 or not math.isfinite(poly.area):
        errors.append((src.field, f"{src.label}: {_named(shape)} has zero area"))
        return None
    return poly


def _named(shape: _Shape) -> str:
    return shape.name if shape.name.startswith("feature ") else repr(shape.name)
