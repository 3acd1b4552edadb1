"""``gcs mission import AREA.geojson|AREA.kml [--no-fly FILE]... -o MISSION.json``.

Reads a search area (one polygon, holes allowed, and optionally one point: the start) and
no-fly zones drawn in WGS-84, and writes a mission file v2 in the azimuthal equidistant frame
about the area's centroid (:mod:`gcs.mission_import`). Exit codes: 0 written; 2 bad input
(every problem listed, naming the file and what is wrong; nothing is written).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from gcs.mission_import import GeoSource, ImportRefused, format_of, import_mission

EXIT_REJECTED = 2


def _lat_lon(value: str | None) -> tuple[float, float] | None:
    if value is None:
        return None
    try:
        lat, lon = (float(part) for part in value.split(","))
    except ValueError:
        raise click.BadParameter(f"expected LAT,LON in degrees, got {value!r}", param_hint="--start") from None
    return lat, lon


@click.command("mission")
@click.argument("action", type=click.Choice(["import"]))
@click.argument("area_path", metavar="AREA.geojson|AREA.kml", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--no-fly", "no_fly", multiple=True, type=click.Path(dir_okay=False, path_type=Path),
              help="A GeoJSON or KML file of no-fly polygons (repeat for several files).")
@click.option("--template", "template_path", type=click.Path(dir_okay=False, path_type=Path),
              help="Mission file whose vehicle, sensor, duration, planner... blocks the mission takes "
                   "(its positions are replaced by the imported ones).")
@click.option("--start", "start", metavar="LAT,LON", help="The start (take-off) position, degrees; "
              "default: the one point in the area file.")
@click.option("--duration", "duration_s", type=click.FloatRange(min=0, min_open=True),
              help="Mission duration_s, seconds (default: the template's, else 600).")
@click.option("--name", "name", help="Mission name (default: the template's, else the area file's stem).")
@click.option("-o", "--output", "output", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Mission file to write.")
def mission(action: str, area_path: Path, no_fly: tuple[Path, ...], template_path: Path | None, start: str | None,
                duration_s: float | None, name: str | None, output: Path) -> None:
    """import: make a mission file v2 from a search area and no-fly zones in WGS-84 (GeoJSON or KML).

    The area file holds one polygon (holes allowed) and at most one point, the start. The
    mission frame's origin is the area's centroid. Exit status: 0 written, 2 refused (every
    problem listed, naming the file; nothing written).
    """
    start_lat_lon = _lat_lon(start)
    try:
        template = None
        if template_path is not None:
            template = _read_template(template_path)
        sources = [_source(area_path, "area")] + [_source(p, f"no_fly.{i}") for i, p in enumerate(no_fly)]
        body = import_mission(sources[0], sources[1:], template=template, name=name,
                              start_lat_lon=start_lat_lon, duration_s=duration_s)
    except ImportRefused as exc:
        click.echo(f"gcs mission import: refused {area_path}:", err=True)
        for field, reason in exc.errors:
            click.echo(f"  {field}: {reason}", err=True)
        sys.exit(EXIT_REJECTED)
    output.write_text(json.dumps(body, indent=2) + "\n")
    area = body["area"]
    click.echo(f"{output}: mission {body['name']!r}, origin lat {body['frame']['origin']['lat_deg']}, "
               f"lon {body['frame']['origin']['lon_deg']}; area of {len(area['vertices_m'])} vertices and "
               f"{len(area.get('holes_m', []))} holes; {len(body['obstacles'])} no-fly zones", err=True)


def _source(path: Path, field: str) -> GeoSource:
    try:
        content = path.read_bytes()
    except OSError as exc:
        raise ImportRefused([(field, f"cannot read {path}: {exc.strerror}")]) from None
    return GeoSource(content, format_of(str(path), field=field), path.name, field)


def _read_template(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise ImportRefused([("template", f"cannot read {path}: {exc.strerror}")]) from None
    except json.JSONDecodeError as exc:
        raise ImportRefused([("template", f"{path}: not valid JSON: {exc.msg} at line {exc.lineno}")]) from None
    if not isinstance(data, dict):
        raise ImportRefused([("template", f"{path}: a mission file is a JSON object")])
    return data
