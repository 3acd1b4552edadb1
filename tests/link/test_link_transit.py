"""Every metre flown is certified: the transit round an obstacle, and a flight that leaves its certificate.

The vehicle (the fake autopilot, at home: mission (0, 0), no frame origin, so mission x is
east) starts on the far side of scenario 2's obstacle from the plan's start: the straight
line to the start crosses the circle. The fake's truth, sampled on its own thread, must keep
the safety distance from the circle all the way, less how far the flight measured it strayed
from the planned path.
"""

from __future__ import annotations

import functools
import math
import threading

import numpy as np
import pytest
from link_support import RATE_HZ as FAST_RATE_HZ
from link_support import TIME_SCALE as FAST_TIME_SCALE
from link_support import TRACKING_RATE_HZ as RATE_HZ
from link_support import TRACKING_TIME_SCALE as TIME_SCALE

from gcs.flight import FlightReport, fly_plan
from planner import parse_mission, plan_mission, plan_transit

ALTITUDE_M = 15.0
# scenario 2's 1 m safety distance is below what the fake tracks a 10 m/s plan within at every
# instant (measured: up to 2.2 m for over a second on ArduCopter's): 2.5 m here
CENTER, RADIUS, SAFETY = (-50.0, 0.0), 30.0, 2.5
PATH_SAMPLING_SLACK_M = 0.02  # the truth (every 5 ms) between two position reports
# scenario 2 (detection-2-beta) moved by (-150, -110): the vehicle's home is where (150, 110) was
MISSION = {
    "name": "detection-2-far-side",
    "area": {"x_min_m": -150, "x_max_m": 50, "y_min_m": -110, "y_max_m": 90},
    "flight_altitude_m": ALTITUDE_M,
    "safety_distance_m": SAFETY,
    "obstacles": [{"kind": "circle", "center_m": list(CENTER), "radius_m": RADIUS}],
    "vehicle": {"preset": "dji-matrice-100"},
    "sensor": {"fov_deg": 120, "range_min_m": 0, "range_max_m": 20, "shape_alpha": 3, "false_alarm_ratio": 0.1},
    "target": {"kind": "beta", "center_m": [15, 55], "extent_m": [70, 70], "alpha": 3},
    "start": {"position_m": [-145, -10], "heading_deg": 90},
    "goal": {"position_m": [45, -10]},
    "duration_s": 30,
}


@pytest.fixture(scope="module")
def far_side():
    mission = parse_mission(MISSION)
    result = plan_mission(mission)
    assert result.success, result.message
    return mission, result.plan.trajectory()


class _Truth:
    """The fake's true horizontal positions (mission frame), sampled every 5 ms of wall time."""

    def __init__(self, fake) -> None:
        self.fake, self.xy, self._stop = fake, [], threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.wait(0.005):
            s = self.fake.state
            if -s.position_ned_m[2] > 1.0:  # airborne
                self.xy.append((s.position_ned_m[1], s.position_ned_m[0]))

    def __enter__(self) -> _Truth:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()

    def obstacle_distance_m(self, center: tuple[float, float] = CENTER, radius: float = RADIUS) -> float:
        """The closest the vehicle came to the edge of the circle ``center``, ``radius`` (the mission's)."""
        xy = np.array(self.xy)
        return float((np.hypot(xy[:, 0] - center[0], xy[:, 1] - center[1]) - radius).min())


def test_the_straight_way_would_cross_the_obstacle(far_side) -> None:
    mission, trajectory = far_side
    start = trajectory.position(np.array([0.0]))[0]
    s = np.linspace(0.0, 1.0, 200)[:, None]
    line = s * start[None]  # from home (0, 0)
    assert (np.hypot(line[:, 0] - CENTER[0], line[:, 1] - CENTER[1]) < RADIUS).any()


def _fly_watched(fake, make_link, mission, trajectory) -> tuple[FlightReport, _Truth]:
    """``trajectory`` flown on ``fake`` with the mission's certified transit first, and the truth of the flight."""
    link = make_link(fake)
    with _Truth(fake) as truth:
        report = fly_plan(link, trajectory, altitude_m=ALTITUDE_M, rate_hz=RATE_HZ, time_scale=TIME_SCALE,
                          mission=mission, transit_planner=functools.partial(plan_transit, mission))
    return report, truth


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_the_transit_goes_round_the_obstacle_keeping_the_safety_distance(flavor, far_side, make_fake, make_link):
    mission, trajectory = far_side
    report, truth = _fly_watched(make_fake(flavor, time_scale=TIME_SCALE), make_link, mission, trajectory)
    assert report.outcome == "completed", report.message
    transit = report.options["transit"]
    assert transit is not None and transit["clearance_min_m"] >= SAFETY
    assert len(transit["waypoints_m"]) >= 3  # a way round, not the straight line
    # the whole flight, the transit and the plan, as the vehicle truly flew it
    assert len(truth.xy) > 500
    # The plan's closest approach is the safety distance itself (its clearance row is active there),
    # so the vehicle keeps it less how far it strays from the planned path, which the flight measures
    # (``path_max_m``: 1-12 cm here); the truth is sampled more often than the position reports.
    flown_m, strayed_m = truth.obstacle_distance_m(), report.tracking.path_max_m
    assert strayed_m <= 0.25, report.tracking
    assert flown_m >= SAFETY - strayed_m - PATH_SAMPLING_SLACK_M, (flown_m, strayed_m)


def test_no_certified_transit_refuses_to_take_off_naming_the_clearance(far_side, make_fake, make_link) -> None:
    mission, trajectory = far_side
    # the vehicle's home 0.5 m inside the circle (a home inside the safety distance but outside the
    # obstacle gets a way out, tests/planner/test_transit.py)
    near = parse_mission({**MISSION, "obstacles": [{"kind": "circle", "center_m": [-29.5, 0.0], "radius_m": 30}],
                          "safety_distance_m": 1.0})
    fake = make_fake("px4", time_scale=TIME_SCALE)
    link = make_link(fake)
    report = fly_plan(link, trajectory, altitude_m=ALTITUDE_M, rate_hz=RATE_HZ, time_scale=TIME_SCALE, mission=near,
                      transit_planner=functools.partial(plan_transit, near))
    assert report.outcome == "preflight_failed"
    assert "refusing to take off" in report.message and "obstacle clearance" in report.message
    assert not fake.state.armed


@pytest.mark.slow  # a whole flight, for a path the planner's tests check curve by curve: make test-slow
def test_a_vehicle_inside_the_safety_distance_leaves_straight_away_and_flies_the_plan(
        far_side, make_fake, make_link) -> None:
    """The vehicle's home 0.5 m from the circle's edge (as a hold braking into the safety distance leaves a
    vehicle): the flight is not refused; its transit's certified clearance is that 0.5 m (less 2 cm), the way
    out leads away, and the vehicle as truly flown never comes closer than it stood, less what it strayed."""
    mission, trajectory = far_side
    gap, safety = 0.5, 1.0
    near = parse_mission({**MISSION, "obstacles": [{"kind": "circle", "center_m": [-30.0 - gap, 0.0], "radius_m": 30}],
                          "safety_distance_m": safety})
    report, truth = _fly_watched(make_fake("px4", time_scale=TIME_SCALE), make_link, near, trajectory)
    assert report.outcome == "completed", report.message
    transit = report.options["transit"]
    assert gap - 0.02 <= transit["clearance_min_m"] <= gap + 1e-6
    planned = next(e.detail for e in report.events if e.kind == "transit_planned")
    assert "inside safety_distance_m 1" in planned and "leaves straight away" in planned
    flown_m = truth.obstacle_distance_m(center=(-30.0 - gap, 0.0), radius=30.0)
    assert flown_m >= gap - report.tracking.path_max_m - PATH_SAMPLING_SLACK_M, (flown_m, report.tracking)


@pytest.mark.parametrize("on_tracking", ["hold", "slow"])
def test_a_plan_the_airframe_cannot_follow_ends_tracking_exceeded_naming_the_error(
        on_tracking, far_side, make_fake, make_link) -> None:
    mission, trajectory = far_side
    speed = float(np.max(np.hypot(*trajectory.velocity(np.linspace(0, trajectory.duration_s, 400)).T)))
    # slowed to half the speed the plan fits the limit: the rest is flown, the outcome still says so.
    # The outcome is checked, not a tracking bound: the fast time scale
    fake = make_fake("px4", time_scale=FAST_TIME_SCALE, params={"MPC_XY_VEL_MAX": 0.6 * speed})
    link = make_link(fake)
    report = fly_plan(link, trajectory, altitude_m=ALTITUDE_M, rate_hz=FAST_RATE_HZ, time_scale=FAST_TIME_SCALE,
                      mission=mission, on_tracking=on_tracking,
                      transit_planner=functools.partial(plan_transit, mission, speed_m_s=0.3 * speed))
    assert report.outcome == "tracking_exceeded", report.message
    assert not report.ok
    assert "tracking error" in report.message and f"margin {SAFETY:g} m" in report.message
    kinds = [e.kind for e in report.events]
    assert "tracking_exceeded" in kinds
    assert report.options["tracking_error_max_m"] > SAFETY
    assert fake.state.mode == "HOLD" and fake.state.armed
    if on_tracking == "slow":
        assert "half the speed" in report.message
    assert math.isfinite(report.options["tracking_error_max_m"])
