"""The console with a search team, in a real browser: headless Chromium against ``gcs serve``
(real uvicorn on 127.0.0.1, a real SQLite file) and two fake PX4 autopilots (real MAVLink over
UDP on 127.0.0.1). Through the page's own controls a team mission is loaded (each member's start
in its colour, the legend), planned into a team plan (every member's curve drawn in its colour,
the certificate with every member and every pair's separation against the separation distance),
and flown: a vehicle chosen per member, the service's refusals (no plan yet, a member without a
vehicle, a vehicle chosen twice) shown readably, then the team flight's status and start gate,
each member's status, each member's marker and trail in its colour, labelled, moving; hold,
resume, abort and RTL for all. A page reloaded afterwards shows the same team flight.

``GCS_TEAM_SCREENSHOT=path.png`` also saves the mid-flight screenshot (docs/console-team.png).
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path
from typing import Any

import httpx
import pytest
from browser import chromium, color_mask, require_browser, screenshot_rgb
from console_support import (
    TOKEN,
    click,
    element_center,
    error_text,
    team_mission,
    text,
    type_into,
    use_token,
    wait_for,
)

from gcs.api.server import ServiceProcess

pytestmark = pytest.mark.slow  # a headless Chromium and a team flight: make test-slow (CI runs it)

TIME_SCALE = 4.0
HOLD_AT_PERCENT = 45  # of the 30 s plan: the team is held where no member is near the obstacle
PX4_PARAMS = {"MPC_XY_VEL_MAX": 17.0, "COM_OF_LOSS_T": 1.0 * TIME_SCALE}
MEMBERS = {"alpha": "#00a0ff", "bravo": "#ffb000"}  # MEMBER_COLOURS[0:2] in team.js
API = "/api/v1"


def rgb(colour: str) -> tuple[int, int, int]:
    return int(colour[1:3], 16), int(colour[3:5], 16), int(colour[5:7], 16)


def select(driver: Any, element_id: str, value: str) -> None:
    """Choose ``value``; a choice redrawn under the click (a vehicle's link came up) is chosen again."""
    from selenium.webdriver.support.ui import Select

    def choose() -> bool:
        Select(driver.find_element("id", element_id)).select_by_value(value)
        return driver.find_element("id", element_id).get_attribute("value") == value

    wait_for(driver, choose, f"{value!r} chosen in {element_id}")


def plan_drawn(driver: Any) -> dict[str, Any]:
    """What the map draws of the plan: each curve's classes and colour, footprints per member."""
    return {
        "curves": sorted((c.get_attribute("class"), c.get_attribute("stroke"))
                         for c in driver.find_elements("css selector", "path.plan-curve")),
        "footprints": {name: len(driver.find_elements("css selector", f"path.footprint.member-{name}"))
                       for name in MEMBERS},
        "closest_approaches": len(driver.find_elements("css selector", "path.closest-approach")),
    }


def table_rows(driver: Any, element_id: str) -> dict[str, str]:
    """``{key: value}`` of a panel's table (redrawn as the page polls: read again when stale)."""
    rows = driver.find_elements("css selector", f"#{element_id} tr")
    return {r.find_elements("css selector", "td")[0].text: r.find_elements("css selector", "td")[1].text for r in rows}


def member_marker(driver: Any, name: str) -> tuple[float, float] | None:
    found = driver.find_elements("css selector", f".vehicle-arrow.member-{name}")
    return element_center(found[0]) if found else None


def member_progress(driver: Any, name: str) -> int:
    """The percentage of its plan the member's row shows flown (0 before it shows one)."""
    found = re.search(r"(\d+)%", driver.find_element("css selector", f"#team-members .member-{name}").text)
    return int(found.group(1)) if found else 0


def team_status(driver: Any) -> str:
    return str(driver.find_element("id", "team-status").get_attribute("data-status"))


def moved(driver: Any, before: dict[str, tuple[float, float]]) -> bool:
    """Every member's marker at least 5 px from where it was."""
    now = {name: member_marker(driver, name) for name in before}
    return all(xy is not None and math.dist(xy, before[name]) > 5 for name, xy in now.items())


def test_console_draws_a_team_plan_and_flies_the_team(tmp_path, make_fake):
    require_browser()
    path = tmp_path / "team-2.json"
    path.write_text(json.dumps(team_mission(2, duration_s=30)))
    fakes = [make_fake(flavor="px4", time_scale=TIME_SCALE, seed=21 + k, ready_after_s=1.0, params=PX4_PARAMS)
             for k in range(2)]
    service = ServiceProcess(db_url=f"sqlite:///{tmp_path / 'gcs.db'}", token=TOKEN, data_dir=tmp_path / "data",
                             log_path=tmp_path / "service.log", plan_executor="thread",
                             env={"GCS_STREAM_INTERVAL_S": "0.2"})
    with service, chromium() as driver, httpx.Client(base_url=service.url + API, timeout=30.0) as api:
        driver.get(service.url + "/")
        wait_for(driver, lambda: len(driver.find_elements("css selector", "#scenario-select option")) > 5, "scenarios")
        use_token(driver)
        assert not driver.find_element("id", "team").is_displayed(), "no team: no Team panel"

        # the team mission: each member's start in its colour, the legend, the Team panel
        driver.find_element("id", "mission-file").send_keys(str(path))
        wait_for(driver, lambda: "team-2-console" in
                 driver.find_element("css selector", "#mission-select option:checked").text, "the team mission")
        mission_id = int(driver.find_element("id", "mission-select").get_attribute("value"))
        assert driver.find_element("id", "team").is_displayed()
        for name in MEMBERS:
            (start,) = driver.find_elements("css selector", f"path.team-end.member-{name}")
            assert start.get_attribute("stroke") == MEMBERS[name]
        assert text(driver, "flight-status") == "a team mission: flown from the Team panel"
        legend = driver.find_element("css selector", ".map-legend")
        assert legend.is_displayed() and legend.text.split("\n") == list(MEMBERS), legend.text

        # both fakes registered through the console; one choice per member
        for k, fake in enumerate(fakes):
            type_into(driver, "vehicle-url", f"udpout:127.0.0.1:{fake.address[1]}")
            type_into(driver, "vehicle-name", f"quad-{k + 1}")
            click(driver, "vehicle-register")
            wait_for(driver, lambda k=k: f"vehicle {k + 1} (quad-{k + 1}) registered" in text(driver, "log"),
                     f"vehicle {k + 1} registered")
        wait_for(driver, lambda: all(len(driver.find_elements("css selector", f"#team-vehicle-member-{n} option")) == 3
                                     for n in MEMBERS), "a vehicle choice per member")
        select(driver, "team-vehicle-member-alpha", "1")
        select(driver, "team-vehicle-member-bravo", "2")
        click(driver, "team-fly")
        message = wait_for(driver, lambda: error_text(driver), "the refusal of an unplanned team")
        assert "POST /team-flights: HTTP 409" in message and "has no plan yet" in message, message

        # the team plan: every member's curve in its colour, the certificate's pairs
        click(driver, "plan")
        wait_for(driver, lambda: "succeeded" in text(driver, "job-status"), "the team plan job", timeout_s=60)
        wait_for(driver, lambda: driver.find_elements("css selector", "tr.separation-row"), "the team certificate")
        plan = api.get(f"/missions/{mission_id}/plan").json()
        assert plan["kind"] == "team" and plan["feasible"], plan["message"]
        drawn = wait_for(driver, lambda: plan_drawn(driver), "the drawn plan")
        assert drawn == {"curves": [(f"plan-curve member-{n} leaflet-interactive", c) for n, c in MEMBERS.items()],
                         "footprints": {name: 11 for name in MEMBERS}, "closest_approaches": 1}, drawn
        shot = screenshot_rgb(driver)
        for name, colour in MEMBERS.items():
            assert color_mask(shot, rgb(colour)).sum() > 100, f"{name}'s colour on the map"
        rows = wait_for(driver, lambda: table_rows(driver, "certificate"), "the certificate's rows")
        assert rows["feasible"] == "true" and rows["separation m"] == "10", rows
        assert rows["team J"] == f"{plan['objective']:.5g}", rows
        for v in plan["vehicles"]:
            assert rows[v["name"]].startswith(f"J {v['plan']['objective']:.4g}, 30 s, speed "), rows
        (pair,) = plan["certificate"]["pairs"]
        assert rows["alpha-bravo"].startswith(f"min >= {pair['min_separation_lower_bound_m']:.4g} m >= 10 m ("), rows
        assert len(driver.find_elements("css selector", "#certificate tr.member-row")) == len(MEMBERS)

        # the operator's mistakes, refused by the service and shown readably; nothing flies
        select(driver, "team-vehicle-member-bravo", "")
        click(driver, "team-fly")
        message = wait_for(driver, lambda: "no vehicle" in error_text(driver) and error_text(driver), "the unmapped member")
        assert "HTTP 422" in message and "team vehicle 'bravo' has no vehicle to fly it" in message, message
        select(driver, "team-vehicle-member-bravo", "1")
        click(driver, "team-fly")
        message = wait_for(driver, lambda: "twice" in error_text(driver) and error_text(driver), "the vehicle used twice")
        assert "vehicle 1 is listed twice: for 'alpha' and 'bravo'" in message, message
        assert api.get("/team-flights").json()["total"] == 0 and api.get("/flights").json()["total"] == 0

        # the team flies: its status, start gate and members reach the console
        select(driver, "team-vehicle-member-bravo", "2")
        type_into(driver, "time-scale", str(TIME_SCALE))
        click(driver, "set-limits")
        click(driver, "team-fly")
        wait_for(driver, lambda: "team flight 1 started: alpha on vehicle 1, bravo on vehicle 2" in text(driver, "log"),
                 "the team flight started")
        assert not error_text(driver), error_text(driver)
        assert team_status(driver) == "flying" and text(driver, "team-status").startswith("team flight 1: flying")
        wait_for(driver, lambda: (driver.find_element("id", "team-status").get_attribute("data-start-gate") or "")
                 .startswith("opened: alpha, bravo started their plans on one clock at "), "the start gate opened",
                 timeout_s=90)
        assert "start gate: opened: alpha, bravo" in text(driver, "team-status")
        for k, name in enumerate(MEMBERS, 1):
            row = wait_for(driver, lambda name=name: driver.find_element(
                "css selector", f"#team-members .team-member.member-{name}").text, f"{name}'s row")
            assert row.startswith(f"{name} (vehicle {k}, flight "), row
            (label,) = driver.find_elements("css selector", f".vehicle-label.member-{name}")
            assert label.text == f"{name} (vehicle {k})"
            (trail,) = driver.find_elements("css selector", f"path.trail.member-{name}")
            assert trail.get_attribute("stroke") == MEMBERS[name]
            arrow = driver.find_element("css selector", f".vehicle-arrow.member-{name}")
            assert arrow.value_of_css_property("background-color") == "rgba({}, {}, {}, 1)".format(*rgb(MEMBERS[name]))
            assert text(driver, "vehicles").count(f"{name}: vehicle {k}:") == 1
        legend = driver.find_element("css selector", ".map-legend").text
        assert legend.split("\n") == ["alpha (vehicle 1)", "bravo (vehicle 2)"], legend
        before = {name: member_marker(driver, name) for name in MEMBERS}
        wait_for(driver, lambda: moved(driver, before), "every member's marker moving", timeout_s=10)
        wait_for(driver, lambda: all(r.get_attribute("data-status") == "running" for r in
                                     driver.find_elements("css selector", "#team-members .team-member")),
                 "every member running")
        # held past bravo's pass of the obstacle (8-11 s into the 30 s plan, at about 1.1 m more than the
        # safety distance from its edge): a member held there brakes straight on (in ci45 bravo stopped 0.98 m
        # from the edge) and its resume first leaves the safety distance straight away, a path
        # tests/link/test_link_transit.py flies; here the hold and resume of the whole team are the point
        wait_for(driver, lambda: min(member_progress(driver, name) for name in MEMBERS) >= HOLD_AT_PERCENT,
                 f"every member {HOLD_AT_PERCENT}% through the plan")
        if os.environ.get("GCS_TEAM_SCREENSHOT"):
            Path(os.environ["GCS_TEAM_SCREENSHOT"]).write_bytes(driver.get_screenshot_as_png())

        # hold and resume all, then abort all and send every vehicle home
        click(driver, "team-hold")
        wait_for(driver, lambda: team_status(driver) == "held", "the team held")
        assert re.search(r"team flight 1: hold -> \w+; alpha done.*; bravo done", text(driver, "log")), text(driver, "log")
        click(driver, "team-resume")
        wait_for(driver, lambda: "team flight 1: resume -> " in text(driver, "log"), "the team resumed")
        assert re.search(r"team flight 1: resume -> \w+; alpha done.*; bravo done", text(driver, "log")), text(driver, "log")
        team = api.get("/team-flights/1").json()
        assert [len(m["flights"]) for m in team["members"]] == [2, 2], team  # each its flight, then the resume
        for m in team["members"]:
            wait_for(driver, lambda m=m: f"flight {m['flight_id']}): running" in driver.find_element(
                "css selector", f"#team-members .member-{m['name']}").text, f"{m['name']}'s resumed flight running",
                     timeout_s=30)
        click(driver, "team-abort")
        wait_for(driver, lambda: team_status(driver) == "aborted", "the team aborted")
        assert "team flight 1: abort -> " in text(driver, "log")
        assert api.get("/team-flights/1").json()["status"] == "aborted"
        click(driver, "team-rtl")
        wait_for(driver, lambda: "team flight 1: rtl ->" in text(driver, "log") or error_text(driver), "the RTL answer")
        assert not error_text(driver), error_text(driver)
        assert "alpha done" in text(driver, "log").split("rtl ->")[1].split("\n")[0], text(driver, "log")

        # a page opened afterwards shows the same team flight, its vehicles labelled
        driver.refresh()
        wait_for(driver, lambda: driver.find_elements("css selector", f"#mission-select option[value='{mission_id}']"),
                 "the mission list after a reload")
        driver.find_element("css selector", f"#mission-select option[value='{mission_id}']").click()
        wait_for(driver, lambda: team_status(driver) == "aborted" and len(driver.find_elements(
            "css selector", "path.plan-curve")) == 2 and all(member_marker(driver, n) for n in MEMBERS),
            "the reloaded page's team flight")
        assert text(driver, "team-status").startswith("team flight 1: aborted")

        # no script error in the page: only the refusals the test provoked failed to load
        errors = [e["message"] for e in driver.get_log("browser") if e["level"] == "SEVERE"]
        unexpected = [m for m in errors if not re.search(r"Failed to load resource: .* (409|422)", m)]
        assert not unexpected, unexpected
