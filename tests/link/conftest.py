"""Fixtures: a FakeAutopilot on 127.0.0.1 (ephemeral port) and a VehicleLink to it.

Flights run the fake and the ground station at the same ``TIME_SCALE`` (plan
seconds per wall second) so a 30 s plan flies in a few wall seconds.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from link_support import TIME_SCALE, test_plan

from gcs.link import VehicleLink, open_transport
from planner import Trajectory
from sitl_fixtures import FakeAutopilot


@pytest.fixture
def trajectory() -> Trajectory:
    return test_plan().trajectory()


@pytest.fixture
def fake_options() -> Callable[[str, dict[str, Any]], dict[str, Any]]:
    """make_fake's options for link tests: the link's time scale, seed 0, a plan the vehicle can follow."""

    def complete(flavor: str, options: dict[str, Any]) -> dict[str, Any]:
        options.setdefault("time_scale", TIME_SCALE)
        options.setdefault("seed", 0)
        # The real autopilots settle for 35-44 s before they arm; a short settle keeps the
        # link's pre-arm wait in play without the wait.
        options.setdefault("ready_after_s", 2.0)
        # The test plan peaks at 14.8 m/s: configure the vehicle for it, as an operator (or
        # `--set-vehicle-limits`) would; the defaults, PX4 MPC_XY_VEL_MAX 12 m/s and
        # ArduCopter WPNAV_SPEED 10 m/s, make the vehicle fall behind the plan.
        limits: dict[str, float] = {"MPC_XY_VEL_MAX": 15.0} if flavor.startswith("px4") else {"WPNAV_SPEED": 1500.0}
        params = {**limits, **dict(options.get("params") or {})}
        if flavor.startswith("px4"):
            # COM_OF_LOSS_T is simulated seconds: scale it so OFFBOARD is lost after 1 s of
            # *wall* time, as on a real PX4 at time scale 1. Unscaled, 42 ms of wall time at
            # time scale 12 is shorter than a scheduling hiccup of a loaded 2-core machine.
            params["COM_OF_LOSS_T"] = 1.0 * float(options["time_scale"])
        options["params"] = params
        return options

    return complete


@pytest.fixture
def make_link(tmp_path: Path) -> Iterator[Callable[..., VehicleLink]]:
    links: list[VehicleLink] = []

    def make(fake_or_url: FakeAutopilot | str, **options: object) -> VehicleLink:
        url = fake_or_url if isinstance(fake_or_url, str) else f"udpout:127.0.0.1:{fake_or_url.address[1]}"
        options.setdefault("tlog_path", tmp_path / f"link{len(links)}.tlog")
        link = VehicleLink(open_transport(url), **options)  # type: ignore[arg-type]
        link.start()
        links.append(link)
        return link

    yield make
    for link in links:
        link.close()
