"""`gcs mission import`: real GeoJSON and KML files to a mission, planned and certified against the polygon.

tests/data/areas holds a concave search area with a hole and a start point (as GeoJSON and as
KML), a convex no-fly zone (GeoJSON) and a concave one (KML), and a template mission.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import shapely
from click.testing import CliRunner
from shapely.geometry import Polygon

from gcs.api.geo import local_to_wgs84
from gcs.cli import main
from planner import load_plan, parse_mission

DATA = Path(__file__).resolve().parents[1] / "data" / "areas"
SCENARIOS = Path(__file__).resolve().parents[2] / "gcs" / "scenarios"
PLAN = Path(__file__).resolve().parents[1] / "data" / "detection-2-beta.plan.json"
SAMPLES = 10_000


def gcs(*args: str) -> subprocess.CompletedProcess:
    exe = shutil.which("gcs", path=str(Path(sys.executable).parent))
    cmd = [exe] if exe else [sys.executable, "-m", "gcs.cli"]
    return subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=180)


def imported(tmp_path: Path, area: str = "area.geojson", *extra: str) -> tuple[subprocess.CompletedProcess, Path]:
    out = tmp_path / "mission.json"
    proc = gcs("mission", "import", str(DATA / area), "--no-fly", str(DATA / "nofly-tower.geojson"),
               "--no-fly", str(DATA / "nofly-quarry.kml"), "--template", str(DATA / "template.json"),
               "-o", str(out), *extra)
    return proc, out


def test_geojson_and_kml_give_the_same_mission_in_the_frame_of_the_area_centroid(tmp_path):
    proc, out = imported(tmp_path)
    assert proc.returncode == 0, proc.stderr
    from_geojson = json.loads(out.read_text())
    proc, out = imported(tmp_path, "area.kml")
    assert proc.returncode == 0, proc.stderr
    from_kml = json.loads(out.read_text())
    assert from_geojson == from_kml
    m = parse_mission(from_geojson)
    assert m.version == 2 and m.area.kind == "polygon" and len(m.area.holes_m) == 1
    assert [len(o.vertices_m) for o in m.obstacles] == [4, 6] and not m.obstacles[1].convex
    assert m.start.heading_deg == 45 and m.vehicle.endurance_s == 600  # the template's blocks
    # the origin is the area's centroid, and the frame is the plan export's projection: back to the file
    area = json.loads((DATA / "area.geojson").read_text())["features"][0]["geometry"]["coordinates"]
    shell = np.array(m.area.vertices_m)
    lon, lat = local_to_wgs84(from_geojson["frame"]["origin"]).transform(shell[:, 0], shell[:, 1])
    np.testing.assert_allclose(np.column_stack([lon, lat]), np.array(area[0][:-1]), atol=1e-7)
    centroid = Polygon(shell, m.area.holes_m).centroid
    assert abs(centroid.x) < 0.05 and abs(centroid.y) < 0.05


def test_the_imported_mission_plans_a_certified_curve_inside_the_polygon(tmp_path):
    proc, out = imported(tmp_path, "area.geojson", "--duration", "30")
    assert proc.returncode == 0, proc.stderr
    body = json.loads(out.read_text())
    # the solve converges in about 5 s alone; the budget only bounds a busy machine (ci41: at 15 s it stopped
    # with a plan 7 mm/s over v_max, not certified)
    body["planner"]["time_budget_s"] = 60.0
    out.write_text(json.dumps(body))
    plan_path = tmp_path / "plan.json"
    planned = gcs("plan", str(out), "-o", str(plan_path), "--quiet")
    assert planned.returncode == 0, planned.stderr
    plan = load_plan(plan_path)
    assert plan.feasible and plan.certificate.in_area is True
    m = parse_mission(body)
    traj = plan.trajectory()
    xy = traj.position(np.linspace(0.0, traj.duration_s, SAMPLES))
    area = Polygon(m.area.vertices_m, m.area.holes_m)
    assert shapely.intersects_xy(area, xy[:, 0], xy[:, 1]).all()
    points = shapely.points(xy)
    for zone in m.obstacles:
        sampled = shapely.distance(Polygon(zone.vertices_m), points).min()
        assert sampled >= m.safety_distance_m - 1e-6
        assert plan.certificate.clearance_min_m <= sampled + 1e-9


def _geojson(geometry: dict, name: str = "zone") -> str:
    return json.dumps({"type": "FeatureCollection",
                       "features": [{"type": "Feature", "properties": {"name": name}, "geometry": geometry}]})


BOWTIE = {"type": "Polygon", "coordinates": [[[7.0, 45.0], [7.001, 45.001], [7.001, 45.0], [7.0, 45.001], [7.0, 45.0]]]}


@pytest.mark.parametrize(
    ("files", "extra", "words"),
    [
        ({"area.geojson": ""}, (), "area: area.geojson: the file is empty"),
        ({"area.kml": "<kml><Document>"}, (), "area: area.kml: not a readable KML file"),
        ({"area.geojson": _geojson(BOWTIE, "bowtie")}, ("--start", "45.0001,7.0005"),
         "area: area.geojson: 'bowtie' is not a valid polygon: self-intersection near lon 7.0005, lat 45.0005"),
        ({"area.geojson": _geojson({"type": "LineString", "coordinates": [[7, 45], [7.01, 45.01]]}, "road")}, (),
         "area: area.geojson: 'road' is a LineString; only polygons"),
        ({"area.geojson": _geojson({"type": "Polygon", "coordinates": [[[7, 45], [7.01, 95], [7.01, 45], [7, 45]]]})},
         (), "has the position lon 7.01, lat 95.0, out of range"),
        ({}, ("--start", "45.0030,7.0010"), "start: (lat 45.0030000, lon 7.0010000) is outside the search area"),
        ({}, ("--start", "45.00054,7.002922"), "no_fly.0: nofly-tower.geojson: no-fly zone 'radio tower' covers "
                                               "the start"),
        ({}, ("--start", "45.0016,7.0034"), "no_fly.1: nofly-quarry.kml: no-fly zone 'quarry' covers the start"),
    ],
)
def test_bad_files_exit_2_naming_the_problem_and_write_nothing(tmp_path, files, extra, words):
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    area = next(iter(files), None)
    out = tmp_path / "mission.json"
    args = ["mission", "import", str(tmp_path / area) if area else str(DATA / "area.geojson")]
    if not files:
        args += ["--no-fly", str(DATA / "nofly-tower.geojson"), "--no-fly", str(DATA / "nofly-quarry.kml")]
    result = CliRunner().invoke(main, [*args, *extra, "-o", str(out)])  # the command in this process
    assert result.exit_code == 2, result.output
    assert words in result.stderr, result.stderr
    assert not out.exists()


def test_gcs_fly_refuses_a_plan_that_outlasts_the_battery_naming_both_numbers(tmp_path):
    mission = json.loads((SCENARIOS / "detection-2-beta.json").read_text())
    mission["version"] = 2
    mission["vehicle"] = {"preset": "dji-matrice-100", "endurance_s": 40, "reserve_s": 5}
    path = tmp_path / "mission.json"
    path.write_text(json.dumps(mission))
    plan = load_plan(PLAN)
    end = plan.trajectory().position(np.array([plan.duration_s]))[0]
    home_s = float(np.hypot(*(end - np.array(mission["start"]["position_m"])))) / 17.0
    assert plan.duration_s + home_s > 35  # the way home makes it too long; the plan alone fits
    proc = gcs("fly", str(PLAN), "--mission", str(path), "--connect", "udpout:127.0.0.1:9", "--log-dir",
               str(tmp_path / "logs"))
    assert proc.returncode == 2, proc.stderr
    assert f"the plan needs {plan.duration_s + home_s:.1f} s ({plan.duration_s:.1f} s of plan + {home_s:.1f} s home" in proc.stderr
    assert "the vehicle has 35.0 s (vehicle.endurance_s 40 s less vehicle.reserve_s 5 s)" in proc.stderr
    assert not (tmp_path / "logs").exists()  # refused before any link was opened
