"""The console draws a polygon search area with its hole and concave no-fly zones: headless
Chromium against ``gcs serve``, the mission made by ``gcs mission import`` from tests/data/areas.

``GCS_AREA_SCREENSHOT=path.png`` also saves the screenshot.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from browser import chromium, color_mask, require_browser, screenshot_rgb
from console_support import TOKEN, click, text, type_into, wait_for

from gcs.api.server import ServiceProcess
from gcs.mission_import import GeoSource, import_mission

pytestmark = pytest.mark.slow  # a headless Chromium: make test-slow (CI runs it)

DATA = Path(__file__).resolve().parents[1] / "data" / "areas"
OBSTACLE = (187, 34, 34)  # #b22 in mapview.js


def _source(name: str, field: str) -> GeoSource:
    return GeoSource((DATA / name).read_bytes(), "kml" if name.endswith(".kml") else "geojson", name, field)


def test_console_draws_the_polygon_area_its_hole_and_the_no_fly_zones(tmp_path):
    require_browser()
    mission = import_mission(_source("area.geojson", "area"),
                             [_source("nofly-tower.geojson", "no_fly.0"), _source("nofly-quarry.kml", "no_fly.1")],
                             template=json.loads((DATA / "template.json").read_text()))
    path = tmp_path / "valley.json"
    path.write_text(json.dumps(mission))
    service = ServiceProcess(db_url=f"sqlite:///{tmp_path / 'gcs.db'}", token=TOKEN, data_dir=tmp_path / "data",
                             log_path=tmp_path / "service.log", plan_executor="thread")
    with service, chromium() as driver:
        driver.get(service.url + "/")
        wait_for(driver, lambda: driver.find_elements("id", "mission-file"), "the page")
        # the operator's credential first: writing a mission needs the plan scope
        type_into(driver, "token", TOKEN)
        click(driver, "token-save")
        wait_for(driver, lambda: "admin" in text(driver, "token-state"), "the credential's scopes")
        driver.find_element("id", "mission-file").send_keys(str(path))
        wait_for(driver, lambda: "valley" in driver.find_element("css selector", "#mission-select option:checked").text,
                 "the imported mission")
        areas = driver.find_elements("css selector", "path.search-area")
        holes = driver.find_elements("css selector", "path.search-area-hole")
        assert len(areas) == 1 and len(holes) == 1
        # the outer ring and the hole are two sub-paths of the area's one SVG path
        assert areas[0].get_attribute("d").count("M") == 2
        assert len(driver.find_elements("css selector", "path.obstacle")) == 2
        shot = screenshot_rgb(driver)
        assert color_mask(shot, OBSTACLE, tolerance=60).sum() > 200
        if os.environ.get("GCS_AREA_SCREENSHOT"):
            Path(os.environ["GCS_AREA_SCREENSHOT"]).write_bytes(driver.get_screenshot_as_png())
