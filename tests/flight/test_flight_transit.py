"""The transit to the plan's start round an obstacle, on the fake and on real PX4 and ArduCopter SITL.

The vehicle starts at home, mission (0, 0) (no frame origin: the local frame, x east); the
plan starts on the far side of a circle, so the straight way crosses it. The track the
vehicle reports (its own estimate, the only truth a real SITL gives) while it flies the
transit must keep the safety distance from the circle: the transit is routed 1 m wider than
the safety distance, room for the vehicle's tracking error. The plan itself (the shortest
way round) runs along the safety distance, which is the certificate's margin for tracking:
there the vehicle must stay within ``TRACKING_M`` of it, the flight tests' tracking bound.
Marked ``slow`` (a real flight of about a minute per autopilot).
"""

from __future__ import annotations

import functools
import time

import numpy as np

from gcs.flight import FailurePolicy, Flight, FlightOptions, Phase
from planner import parse_mission, plan_mission, plan_transit

ALTITUDE_M = 10.0
CENTER, RADIUS, SAFETY = (-25.0, 0.0), 10.0, 2.5
TRACKING_M = 1.5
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
    flight = Flight(link, trajectory, FlightOptions(
        altitude_m=ALTITUDE_M, time_scale=vehicle.time_scale, rate_hz=20.0 if vehicle.is_sitl else 40.0,
        drag_per_s=1.0 if vehicle.name == "sitl-px4" else 0.0, ready_timeout_s=150.0, phase_timeout_s=150.0,
        policy=FailurePolicy(heartbeat_timeout_s=3.0), mission=mission,
        transit_planner=functools.partial(plan_transit, mission),
    ))
    track: dict[Phase, list[tuple[float, float, float]]] = {}

    def record(state) -> None:
        if state.position_ned_m is not None and (state.altitude_m or 0.0) > 1.0:
            track.setdefault(flight.phase, []).append(
                (time.monotonic(), float(state.position_ned_m[1]), float(state.position_ned_m[0])))

    unsubscribe = link.telemetry.subscribe(record)
    try:
        report = flight.run()
    finally:
        unsubscribe()
    assert report.options["transit"] is not None and flight.transit is not None, report.message
    assert report.options["transit"]["clearance_min_m"] >= SAFETY
    assert len(track.get(Phase.GOTO_START, [])) > 100 and len(track.get(Phase.PLAN, [])) > 50, \
        {k: len(v) for k, v in track.items()}
    tracks = {phase: np.array(v) for phase, v in track.items()}
    distance = {phase: np.hypot(a[:, 1] - CENTER[0], a[:, 2] - CENTER[1]) - RADIUS for phase, a in tracks.items()}
    closest = {phase: float(d.min()) for phase, d in distance.items()}
    # where the transit's track came closest, and how far it strayed from the transit's path
    transit = tracks[Phase.GOTO_START]
    path = flight.transit.trajectory.position(np.linspace(0.0, flight.transit.duration_s, 4000))
    stray = np.hypot(transit[:, None, 1] - path[None, :, 0], transit[:, None, 2] - path[None, :, 1]).min(axis=1)
    i = int(distance[Phase.GOTO_START].argmin())
    where = (f"closest in the transit at ({transit[i, 1]:.2f}, {transit[i, 2]:.2f}), "
             f"{transit[i, 0] - transit[0, 0]:.2f} s into the phase; the transit's track strayed up to "
             f"{stray.max():.2f} m from its path (at {transit[int(stray.argmax()), 0] - transit[0, 0]:.2f} s), "
             f"samples {len(transit)}, longest gap {np.diff(transit[:, 0]).max():.3f} s")
    print(f"{vehicle.name}: outcome {report.outcome}, minimum distance to the obstacle by phase "
          + ", ".join(f"{p} {d:.2f} m" for p, d in closest.items())
          + f"; max tracking error {report.options['tracking_error_max_m']:.2f} m, plan clearance "
          f"{result.plan.certificate.clearance_min_m:.2f} m, transit clearance "
          f"{report.options['transit']['clearance_min_m']:.2f} m, {report.options['transit']['duration_s']:.1f} s "
          f"over {len(report.options['transit']['waypoints_m'])} points; {where}")
    assert closest[Phase.GOTO_START] >= SAFETY, (closest, where)
    assert min(closest.values()) >= SAFETY - TRACKING_M, (closest, where)
    assert report.outcome == "completed", report.message
