"""The transit to the plan's start round an obstacle, on the fake and on real PX4 and ArduCopter SITL.

The vehicle starts at home, mission (0, 0) (no frame origin: the local frame, x east); the
plan starts on the far side of a circle, so the straight way crosses it. The track the
vehicle reports (its own estimate, the only truth a real SITL gives) must keep the safety
distance from the circle. Marked ``slow`` (a real flight of about a minute per autopilot).
"""

from __future__ import annotations

import functools

import numpy as np

from gcs.flight import FailurePolicy, Flight, FlightOptions
from planner import parse_mission, plan_mission, plan_transit

ALTITUDE_M = 10.0
CENTER, RADIUS, SAFETY = (-25.0, 0.0), 10.0, 2.5
MISSION = {
    "name": "flight-transit",
    "area": {"x_min_m": -60, "x_max_m": 10, "y_min_m": -30, "y_max_m": 50},
    "flight_altitude_m": ALTITUDE_M,
    "obstacles": [{"kind": "circle", "center_m": list(CENTER), "radius_m": RADIUS}],
    "safety_distance_m": SAFETY,
    "vehicle": {"v_min_m_s": 0, "v_max_m_s": 5.0, "turn_rate_max_deg_s": 40},
    "start": {"position_m": [-50, -5]},
    "goal": {"position_m": [-10, 40]},
    "duration_s": 16,
    "planner": {"objective": "length", "degree": 6, "initial_guess": "graph"},
}


def test_the_transit_keeps_the_safety_distance_from_the_obstacle(vehicle, tmp_path) -> None:
    mission = parse_mission(MISSION)
    result = plan_mission(mission)
    assert result.success, result.message
    trajectory = result.plan.trajectory()
    link = vehicle.link(tmp_path)
    track: list[tuple[float, float]] = []

    def record(state) -> None:
        if state.position_ned_m is not None and (state.altitude_m or 0.0) > 1.0:
            track.append((float(state.position_ned_m[1]), float(state.position_ned_m[0])))

    unsubscribe = link.telemetry.subscribe(record)
    try:
        report = Flight(link, trajectory, FlightOptions(
            altitude_m=ALTITUDE_M, time_scale=vehicle.time_scale, rate_hz=20.0 if vehicle.is_sitl else 40.0,
            drag_per_s=1.0 if vehicle.name == "sitl-px4" else 0.0, ready_timeout_s=150.0, phase_timeout_s=150.0,
            policy=FailurePolicy(heartbeat_timeout_s=3.0), mission=mission,
            transit_planner=functools.partial(plan_transit, mission),
        )).run()
    finally:
        unsubscribe()
    assert report.options["transit"] is not None, report.message
    assert report.options["transit"]["clearance_min_m"] >= SAFETY
    xy = np.array(track)
    assert len(xy) > 100
    distance = float((np.hypot(xy[:, 0] - CENTER[0], xy[:, 1] - CENTER[1]) - RADIUS).min())
    print(f"{vehicle.name}: outcome {report.outcome}, minimum distance to the obstacle {distance:.2f} m, "
          f"max tracking error {report.options['tracking_error_max_m']:.2f} m, transit "
          f"{report.options['transit']['duration_s']:.1f} s over {len(report.options['transit']['waypoints_m'])} points")
    assert distance >= SAFETY, distance
    assert report.outcome == "completed", report.message
