"""Shared steps of the console's browser tests: waiting on the page, reading and driving its
controls by element id, and the missions they plan (kept small so a plan takes seconds)."""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from typing import Any

from gcs.cli.demo_cmd import scenario_mission

TOKEN = "console-token-0123456789"
# what wait_for shows of the page when it times out
PAGE_IDS = ("error", "job-status", "flight-status", "team-status", "team-members", "vehicles", "map-status", "log")


def wait_for(driver: Any, predicate: Callable[[], Any], what: str, *, timeout_s: float = 20.0,
             interval_s: float = 0.1) -> Any:
    """Poll ``predicate()``; the page re-renders its lists every few seconds, so an element
    gone stale between finding and reading it is read again on the next poll."""
    from selenium.common.exceptions import StaleElementReferenceException

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            value = predicate()
        except StaleElementReferenceException:
            value = None
        if value:
            return value
        if time.monotonic() > deadline:
            page: dict[str, Any] = {i: text(driver, i) for i in PAGE_IDS if driver.find_elements("id", i)}
            page["console"] = driver.get_log("browser")
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}; page: {page}")
        time.sleep(interval_s)


def text(driver: Any, element_id: str) -> str:
    return str(driver.find_element("id", element_id).text)


def error_text(driver: Any) -> str:
    box = driver.find_element("id", "error")
    return str(box.text) if box.is_displayed() else ""


def click(driver: Any, element_id: str) -> None:
    driver.find_element("id", element_id).click()


def type_into(driver: Any, element_id: str, value: str) -> None:
    field = driver.find_element("id", element_id)
    field.clear()
    field.send_keys(value)


def use_token(driver: Any, token: str = TOKEN) -> None:
    """The operator's credential, entered under Vehicle; waits for its scopes to show."""
    type_into(driver, "token", token)
    click(driver, "token-save")
    wait_for(driver, lambda: "admin" in text(driver, "token-state"), "the credential's scopes")


def element_center(element: Any) -> tuple[float, float]:
    rect = element.rect
    return rect["x"] + rect["width"] / 2, rect["y"] + rect["height"] / 2


def small_mission() -> dict[str, Any]:
    """Scenario 2 on a 21 x 21 grid with 21 time samples: plans in about a second."""
    mission = copy.deepcopy(scenario_mission())
    mission["name"] = "detection-2-small"
    mission["planner"].update({"grid_points": 21, "time_samples": 21, "elevation_degree": 20})
    # the flight watches its tracking error against the safety distance; the fake at 4x beside the
    # slow suite's other workers lagged a 17 m/s plan by more than 1 m, then 2.5 m (9 m for over a
    # second once): the console's flight is not a tracking test, so a 10 m/s airframe and a 5 m margin
    mission["safety_distance_m"] = 5.0
    mission["vehicle"] = {"v_min_m_s": 0.0, "v_max_m_s": 10.0, "turn_rate_max_deg_s": 60.0}
    return mission


def team_mission(size: int, *, duration_s: float = 15.0) -> dict[str, Any]:
    """The shipped team on scenario 2's area (gcs/scenarios/team/team-3-detection-2), its first
    ``size`` vehicles, on a coarse grid with one degree-4 curve each: a plan in a few seconds of CPU.
    The budget is the service's cap, which the plan does not reach (each curve ends on convergence),
    so a loaded machine plans the same team. A short search keeps its flight short."""
    mission = scenario_mission("team/team-3-detection-2")
    mission["name"] = f"team-{size}-console"
    mission["team"]["vehicles"] = mission["team"]["vehicles"][:size]
    mission["duration_s"] = duration_s
    # limits the fakes fly (as tests/service/test_team_flights.py's team): the scenario's airframe (17 m/s,
    # 150 deg/s) can get split-area lawnmowers whose 180 deg turns ask 43 m/s^2, which no quadcopter tracks
    mission["vehicle"] = {"v_min_m_s": 0.0, "v_max_m_s": 10.0, "turn_rate_max_deg_s": 45.0}
    mission["planner"] = {"degree": 4, "elevation_degree": 40, "grid_points": 21, "time_samples": 31,
                          "initial_guess": "straight", "time_budget_s": 60.0}
    return mission
