"""The console in a real browser: headless Chromium against ``gcs serve`` (real uvicorn on
127.0.0.1, a real SQLite file) and the fake PX4 autopilot. Through the page's own controls it
loads a scenario, loads a mission file, plans and flies detection scenario 2; the DOM and
screenshots show the vehicle marker moving and the map changing after scans; a bad token and
a bad mission are shown as readable errors. With the vehicle hovering after that flight, the
"take over in the air" switch is set from its live state: cleared by hand, the service's
refusal of an armed vehicle is shown; set, an adaptive flight takes the vehicle over in the air,
replans and succeeds, and the Flight panel counts its replans.

``GCS_CONSOLE_SCREENSHOT=path.png`` also saves the mid-flight screenshot (docs/console.png).
"""

from __future__ import annotations

import json
import os
import re
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from browser import centroid, chromium, color_mask, require_browser, screenshot_rgb
from console_support import (
    TOKEN,
    click,
    element_center,
    error_text,
    small_mission,
    text,
    type_into,
    wait_for,
)

from gcs.api.server import ServiceProcess
from sitl_fixtures import FakeAutopilot

pytestmark = pytest.mark.slow  # a headless Chromium: make test-slow (CI runs it)

TIME_SCALE = 4.0
VEHICLE = (255, 0, 128)  # .vehicle-arrow in console.css
SCAN = (0, 255, 255)  # scans without detections in mapview.js
# A vehicle set up for the DJI Matrice 100 missions (17 m/s); OFFBOARD loss after 1 s of wall time
PX4_PARAMS = {"MPC_XY_VEL_MAX": 17.0, "COM_OF_LOSS_T": 1.0 * TIME_SCALE}


def marker_xy(driver) -> tuple[float, float] | None:
    found = driver.find_elements("css selector", ".vehicle-arrow")
    return element_center(found[0]) if found else None


def post_scans(base_url: str, mission_id: int, *, count: int, start_s: float) -> None:
    """Camera frames tagged with the flying vehicle's telemetry pose, one with a detection."""
    with httpx.Client(base_url=base_url, timeout=10.0, headers={"Authorization": f"Bearer {TOKEN}"}) as client:
        for k in range(count):
            detections = [[150.0, 150.0]] if k == count // 2 else []
            r = client.post(f"/api/v1/missions/{mission_id}/scans",
                            json={"time_s": start_s + 0.5 * k, "use_telemetry": True, "detections": detections})
            if r.status_code != 201:
                flights = client.get("/api/v1/flights").json()["items"]
                raise AssertionError(f"{r.text}; flights: {[(f['status'], f['message']) for f in flights]}")
            time.sleep(0.15)  # frames along the path, as a camera sends them


def test_console_plans_and_flies_scenario_2(tmp_path):
    require_browser()
    good = tmp_path / "detection-2-small.json"
    good.write_text(json.dumps(small_mission()))
    bad_mission = small_mission()
    bad_mission["goal"]["position_m"] = [500, 100]
    bad = tmp_path / "bad-mission.json"
    bad.write_text(json.dumps(bad_mission))

    service = ServiceProcess(db_url=f"sqlite:///{tmp_path / 'gcs.db'}", token=TOKEN, data_dir=tmp_path / "data",
                             log_path=tmp_path / "service.log", plan_executor="thread",
                             env={"GCS_STREAM_INTERVAL_S": "0.2"})
    with service, FakeAutopilot(flavor="px4", listen="udpin:127.0.0.1:0", time_scale=TIME_SCALE,
                                ready_after_s=2.0, seed=0, params=PX4_PARAMS) as fake, chromium() as driver:
        host, port = fake.address
        driver.get(service.url + "/")
        wait_for(driver, lambda: len(driver.find_elements("css selector", "#scenario-select option")) > 5, "scenarios")

        # the operator's credential first: every write needs one; the console shows its scopes
        type_into(driver, "token", TOKEN)
        click(driver, "token-save")
        wait_for(driver, lambda: "admin" in text(driver, "token-state"), "the credential's scopes")
        # a shipped scenario, then a bad and a good mission file
        driver.find_element("css selector", "#scenario-select option[value='detection-2-beta']").click()
        click(driver, "scenario-load")
        wait_for(driver, lambda: "detection-2-beta" in text(driver, "mission-select"), "the scenario stored")
        driver.find_element("id", "mission-file").send_keys(str(bad))
        message = wait_for(driver, lambda: error_text(driver), "the bad mission's error")
        assert "HTTP 422" in message and "invalid mission" in message and "goal" in message, message
        driver.find_element("id", "mission-file").send_keys(str(good))
        wait_for(driver, lambda: not error_text(driver) and "detection-2-small" in
                 driver.find_element("css selector", "#mission-select option:checked").text, "the good mission")
        mission_id = int(driver.find_element("id", "mission-select").get_attribute("value"))
        assert len(driver.find_elements("css selector", "path.obstacle")) == 1

        click(driver, "plan")
        wait_for(driver, lambda: "succeeded" in text(driver, "job-status"), "the plan job", timeout_s=40)
        wait_for(driver, lambda: "feasible\ntrue" in text(driver, "certificate").replace(" ", "\n"), "the certificate")
        assert driver.find_elements("css selector", "path.plan-curve")
        assert len(driver.find_elements("css selector", "path.footprint")) == 11

        # a wrong token is refused readably; then the right one registers the fake
        type_into(driver, "token", "not-the-token")
        click(driver, "token-save")
        type_into(driver, "vehicle-url", f"udpout:{host}:{port}")
        click(driver, "vehicle-register")
        message = wait_for(driver, lambda: error_text(driver), "the wrong token's error")
        assert "HTTP 401" in message and "unknown or revoked token" in message, message
        type_into(driver, "token", TOKEN)
        click(driver, "token-save")
        click(driver, "vehicle-register")
        wait_for(driver, lambda: driver.find_element("id", "vehicle-select").get_attribute("value") == "1", "the vehicle")
        wait_for(driver, lambda: marker_xy(driver), "the vehicle marker")

        type_into(driver, "time-scale", str(TIME_SCALE))
        click(driver, "fly")
        wait_for(driver, lambda: " plan " in text(driver, "flight-status"), "the flight streaming its plan", timeout_s=40)
        first_xy, first_shot = marker_xy(driver), screenshot_rgb(driver)
        scans_before = int(driver.find_element("id", "map-status").get_attribute("data-scans"))
        version_before = driver.find_element("css selector", "img.heatmap").get_attribute("data-version")
        # a frame over the prior's mass, with a detection: the heatmap image itself changes
        heat_before = driver.find_element("css selector", "img.heatmap").get_attribute("src")
        r = httpx.post(f"{service.url}/api/v1/missions/{mission_id}/scans", timeout=10.0,
                       headers={"Authorization": f"Bearer {TOKEN}"}, json={
            "time_s": 0.2, "vehicle": {"position_m": [140, 165], "heading_deg": 90},
            "detections": [[155, 165]]})
        assert r.status_code == 201, r.text
        wait_for(driver, lambda: driver.find_element("id", "map-status").get_attribute("data-scans") == "1",
                 "the map after the detection")
        assert driver.find_element("css selector", "img.heatmap").get_attribute("src") != heat_before
        post_scans(service.url, mission_id, count=12, start_s=0.5)
        wait_for(driver, lambda: driver.find_element("id", "map-status").get_attribute("data-scans") == "13",
                 "the map after the camera's frames")
        time.sleep(0.5)
        second_xy, second_shot = marker_xy(driver), screenshot_rgb(driver)
        if os.environ.get("GCS_CONSOLE_SCREENSHOT"):
            Path(os.environ["GCS_CONSOLE_SCREENSHOT"]).write_bytes(driver.get_screenshot_as_png())

        # a second browser shows the same mission, plan, vehicle and map
        with chromium() as other:
            other.get(service.url + "/")
            wait_for(other, lambda: other.find_elements("css selector", f"#mission-select option[value='{mission_id}']"),
                     "the mission list in the second browser")
            other.find_element("css selector", f"#mission-select option[value='{mission_id}']").click()
            wait_for(other, lambda: other.find_elements("css selector", "path.plan-curve") and marker_xy(other)
                     and "scans 13" in text(other, "map-status"), "the second browser's view")

        # the DOM: the marker moved, the heatmap was redrawn, every scan is drawn
        assert np.hypot(second_xy[0] - first_xy[0], second_xy[1] - first_xy[1]) > 5, (first_xy, second_xy)
        assert scans_before == 0
        assert driver.find_element("css selector", "img.heatmap").get_attribute("data-version") != version_before
        assert len(driver.find_elements("css selector", "path.scan")) == 13
        assert len(driver.find_elements("css selector", "path.detection")) == 2
        assert "detections 2" in text(driver, "map-status")
        # the screenshot: the vehicle's colour moved, scan markers appeared, the map's pixels changed
        a, b = centroid(color_mask(first_shot, VEHICLE)), centroid(color_mask(second_shot, VEHICLE))
        assert a is not None and b is not None and np.hypot(b[0] - a[0], b[1] - a[1]) > 5, (a, b)
        assert color_mask(first_shot, SCAN).sum() == 0 < color_mask(second_shot, SCAN).sum()
        panel = driver.find_element("id", "panel").rect["width"]
        assert np.any(first_shot[:, int(panel) + 5:] != second_shot[:, int(panel) + 5:])

        wait_for(driver, lambda: driver.find_element("id", "flight-status").get_attribute("data-status") == "succeeded",
                 "the flight's end", timeout_s=40)
        tracking = text(driver, "tracking")
        assert "p95_m" in tracking and "completed" in tracking, tracking
        # the vehicle hovers where flight 1 ended, armed: the switch is set from its live state
        wait_for(driver, lambda: driver.find_element("id", "airborne").is_selected(), "the airborne switch set")
        assert "in the air" in text(driver, "airborne-state"), text(driver, "airborne-state")
        assert driver.find_element("id", "flight-replans").get_attribute("hidden"), "flight 1 was not adaptive"
        # the operator clears it: the service will not take over an armed vehicle, and says so
        click(driver, "airborne")
        click(driver, "fly")
        wait_for(driver, lambda: driver.find_element("id", "flight-status").get_attribute("data-status") == "failed",
                 "flight 2 refused in its preflight")
        assert "flight 2" in text(driver, "flight-status") and "already armed" in text(driver, "flight-status")
        # set again, adaptive: flight 3 takes the vehicle over in the air and replans as scans come in
        click(driver, "airborne")
        click(driver, "adaptive")
        click(driver, "fly")
        wait_for(driver, lambda: "flight 3 started" in text(driver, "log"), "the adaptive flight")
        assert "taken over in the air" in text(driver, "log")
        wait_for(driver, lambda: " plan " in text(driver, "flight-status"), "flight 3 streaming its plan", timeout_s=40)
        post_scans(service.url, mission_id, count=8, start_s=6.5)  # after the first 13
        wait_for(driver, lambda: driver.find_element("id", "flight-status").get_attribute("data-status")
                 not in (None, "flying", "starting", "running"), "the adaptive flight's end", timeout_s=60)
        flight = httpx.get(f"{service.url}/api/v1/flights/3").json()
        assert flight["status"] == "succeeded", (flight["status"], flight["message"])
        kinds = {e["kind"]: e["detail"] for e in flight["report"]["events"]}
        assert kinds["handover"].startswith("taking over in"), kinds
        assert "armed" not in kinds and "takeoff" not in kinds, kinds
        replans = flight["adaptive"]["replans"]
        accepted = sum(r["accepted"] for r in replans)
        assert replans, "an adaptive flight replans at least every period_s"
        panel = driver.find_element("id", "flight-replans")
        assert panel.get_attribute("data-replans") == str(len(replans)), (panel.text, len(replans))
        assert panel.get_attribute("data-accepted") == str(accepted), (panel.text, accepted)
        assert f"replans {len(replans)}, accepted {accepted}" in panel.text, panel.text
        # a browser opened afterwards shows the same count (the flight list leaves replans out)
        with chromium() as other:
            other.get(service.url + "/")
            wait_for(other, lambda: other.find_elements("css selector", f"#mission-select option[value='{mission_id}']"),
                     "the mission list in a later browser")
            other.find_element("css selector", f"#mission-select option[value='{mission_id}']").click()
            wait_for(other, lambda: other.find_element("id", "flight-replans").get_attribute("data-replans")
                     == str(len(replans)) and "flight 3" in text(other, "flight-status"), "the later browser's replans")
        click(driver, "adaptive")
        # an operator command after the flight: land, answered once the vehicle is down
        wait_for(driver, lambda: not driver.find_elements("css selector", "#flight-status[data-status='flying']"),
                 "no flight running")
        click(driver, "land")
        wait_for(driver, lambda: error_text(driver) or "vehicle 1: " in text(driver, "log"), "the land answer",
                 timeout_s=40)
        assert not error_text(driver), error_text(driver)
        state = httpx.get(f"{service.url}/api/v1/vehicles/1/state").json()
        assert state["altitude_m"] < 1.0, state
        wait_for(driver, lambda: not driver.find_element("id", "airborne").is_selected()
                 and "on the ground" in text(driver, "airborne-state"), "the switch cleared on the ground")
        # no script error in the page: only the refusals the test provoked failed to load
        errors = [e["message"] for e in driver.get_log("browser") if e["level"] == "SEVERE"]
        unexpected = [m for m in errors if not re.search(r"Failed to load resource: .* (401|422)", m)]
        assert not unexpected, unexpected
