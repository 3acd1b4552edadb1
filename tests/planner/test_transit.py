"""The transit to a plan's start: around the obstacles, certified, C2 on the start state."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from planner import TransitError, load_mission, plan_mission, plan_transit
from planner.planning import WAY_OUT_TOL_M

SCENARIOS = Path(__file__).resolve().parents[2] / "gcs" / "scenarios"


@pytest.fixture(scope="module")
def scenario2():
    mission = load_mission(SCENARIOS / "detection-2-beta.json")
    result = plan_mission(mission)
    assert result.success, result.message
    traj = result.plan.trajectory()
    t = np.array([0.0])
    return mission, (traj.position(t)[0], traj.velocity(t)[0], traj.acceleration(t)[0])


def _sampled_clearance(mission, traj) -> float:
    p = traj.position(np.linspace(0.0, traj.duration_s, 5000))
    c = mission.circles()[0]
    return float((np.hypot(p[:, 0] - c[0], p[:, 1] - c[1]) - c[2]).min())


def test_a_transit_from_behind_the_obstacle_goes_round_it_and_ends_c2_on_the_start(scenario2) -> None:
    mission, start = scenario2
    here = np.array([150.0, 110.0])  # the straight line to the start (5, 100) crosses the circle
    transit = plan_transit(mission, here, start)
    b = transit.bounds
    assert b.clearance_min_m >= mission.safety_distance_m
    assert b.in_area is None  # the search area is not a fence for the way to it (a launch may be outside)
    assert b.speed_max_m_s <= mission.limits.v_max_m_s + 1e-9
    assert _sampled_clearance(mission, transit.trajectory) >= b.clearance_min_m - 1e-6
    end = np.array([transit.duration_s])
    traj = transit.trajectory
    np.testing.assert_allclose(traj.position(np.array([0.0]))[0], here, atol=1e-9)
    np.testing.assert_allclose(traj.velocity(np.array([0.0]))[0], 0.0, atol=1e-9)
    for got, want in zip((traj.position(end), traj.velocity(end), traj.acceleration(end)), start, strict=True):
        np.testing.assert_allclose(got[0], want, atol=1e-6)


def test_an_airborne_vehicle_brakes_before_the_way_round(scenario2) -> None:
    mission, start = scenario2
    transit = plan_transit(mission, np.array([150.0, 110.0]), start, velocity_m_s=np.array([0.0, 4.0]))
    np.testing.assert_allclose(transit.trajectory.velocity(np.array([0.0]))[0], [0.0, 4.0], atol=1e-9)
    assert transit.bounds.clearance_min_m >= mission.safety_distance_m


@pytest.mark.parametrize(("gap", "velocity", "where"), [
    (-0.5, None, "the vehicle's position"),  # inside the circle
    (0.5, (0.0, 1.0), "where the vehicle's braking ends"),  # braking on 0.5 m, to the circle's edge
])
def test_a_vehicle_inside_an_obstacle_gets_no_transit_naming_it(scenario2, gap, velocity, where) -> None:
    mission, start = scenario2
    cx, cy, r = mission.circles()[0]
    v = None if velocity is None else np.array(velocity)
    with pytest.raises(TransitError, match=f"{where} .* is inside an obstacle .*safety_distance_m 1"):
        plan_transit(mission, np.array([cx, cy - r - gap]), start, velocity_m_s=v)


@pytest.mark.parametrize(("gap", "velocity"), [(0.98, None), (0.3, None), (0.05, None), (0.5, (0.0, -1.0)),
                                               (0.8, (0.0, 0.4))])
def test_a_vehicle_held_inside_the_safety_distance_leaves_it_never_closer_than_it_is(
        scenario2, gap, velocity) -> None:
    """A hold braked the vehicle into the safety distance (1 m) of the circle: its way to the start leaves
    straight away from it. By dense sampling it is never closer than where it is (or, still drifting
    towards the circle, where its braking ends) and keeps the safety distance once out; the certified
    clearance is within WAY_OUT_TOL_M of that nearest point."""
    mission, start = scenario2
    cx, cy, r = mission.circles()[0]
    here = np.array([cx, cy - r - gap])
    v = None if velocity is None else np.array(velocity)
    transit = plan_transit(mission, here, start, velocity_m_s=v)
    b = transit.bounds
    traj = transit.trajectory
    p = traj.position(np.linspace(0.0, transit.duration_s, 20000))
    gaps = np.hypot(p[:, 0] - cx, p[:, 1] - cy) - r
    nearest = int(np.argmin(gaps))
    out = int(np.argmax(gaps >= mission.safety_distance_m))
    assert gaps[nearest] - WAY_OUT_TOL_M <= b.clearance_min_m <= gaps[nearest] + 1e-6
    if v is None or v[1] < 0:  # at rest or moving away: never closer than it is
        assert gaps[nearest] >= gap - 1e-9
    assert nearest < out and np.all(np.diff(gaps[nearest:out + 1]) >= -1e-9)  # from the nearest point, only away
    assert gaps[out:].min() >= mission.safety_distance_m - 1e-6
    assert b.speed_max_m_s <= mission.limits.v_max_m_s + 1e-9
    np.testing.assert_allclose(traj.position(np.array([0.0]))[0], here, atol=1e-9)
    np.testing.assert_allclose(traj.position(np.array([transit.duration_s]))[0], start[0], atol=1e-6)


@pytest.mark.parametrize("velocity", [None, (0.0, 1.0)])
def test_a_vehicle_hovering_inside_the_routing_margin_steps_out_and_gets_a_certified_transit(
        scenario2, velocity) -> None:
    """Clear of the safety distance (1 m) but not of the graph's margin on top (1 m more): a vehicle a
    killed flight left hovering near the obstacle. It leaves straight for the margin's edge, and the
    whole way keeps the safety distance by the certificate and by dense sampling."""
    mission, start = scenario2
    cx, cy, r = mission.circles()[0]
    here = np.array([cx, cy - r - 1.5])  # 1.5 m from the circle, below it
    v = None if velocity is None else np.array(velocity)  # drifting towards the obstacle
    transit = plan_transit(mission, here, start, velocity_m_s=v)
    assert transit.bounds.clearance_min_m >= mission.safety_distance_m
    assert _sampled_clearance(mission, transit.trajectory) >= transit.bounds.clearance_min_m - 1e-6
    np.testing.assert_allclose(transit.trajectory.position(np.array([0.0]))[0], here, atol=1e-9)
    np.testing.assert_allclose(transit.trajectory.position(np.array([transit.duration_s]))[0], start[0], atol=1e-6)


@pytest.mark.parametrize("offset", [0.0, 150.0, 1500.0])
def test_a_short_transit_far_from_the_origin_is_straight_by_its_certificate(offset: float) -> None:
    """A vehicle drifting out of a hold, a metre from its start: every piece is straight, so its
    certified turn rate is nil wherever the mission frame puts it (computed in absolute
    coordinates, rounding in the hodograph's cross product reads as 10^3-10^4 deg/s at rest)."""
    mission = load_mission(SCENARIOS / "detection-2-beta.json")
    base = np.array([offset, -0.5 * offset])
    start = (base + np.array([0.0, 0.3]), np.zeros(2), np.zeros(2))
    transit = plan_transit(mission.model_copy(update={"obstacles": []}), base + np.array([0.3, 0.2]), start,
                           velocity_m_s=np.array([0.6, -0.4]))
    assert transit.bounds.turn_rate_max_rad_s < 1e-6
    assert transit.bounds.turn_rate_max_rad_s <= np.radians(mission.limits.turn_rate_max_deg_s)


def test_a_transit_keeps_its_distance_from_the_points_it_is_told_to_keep_clear(scenario2) -> None:
    """A team member departing while another hovers at its start: the point is routed round like an
    obstacle and kept ``distance`` away at every instant, by the certificate and by dense sampling."""
    mission, start = scenario2
    here = np.array([5.0, 20.0])  # the straight line up to the start (5, 100) passes the hovering teammate
    mate, distance = np.array([5.0, 60.0]), 10.0
    straight = plan_transit(mission, here, start)
    p = straight.trajectory.position(np.linspace(0.0, straight.duration_s, 5000))
    assert np.hypot(*(p - mate).T).min() < distance  # without it, the way passes within reach of the teammate
    transit = plan_transit(mission, here, start, keep_clear=[(*mate, distance)])
    p = transit.trajectory.position(np.linspace(0.0, transit.duration_s, 10_000))
    sampled = float(np.hypot(*(p - mate).T).min())
    assert sampled >= distance - 1e-6, sampled
    assert transit.bounds.clearance_min_m >= mission.safety_distance_m  # the circle is in the certificate
    np.testing.assert_allclose(p[-1], start[0], atol=1e-6)
    with pytest.raises(ValueError, match="keep_clear"):
        plan_transit(mission, here, start, keep_clear=[(5.0, 60.0, -1.0)])
