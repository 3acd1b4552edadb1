"""Plans paced on the vehicle's clock: a simulator that stalls mid-plan is commanded the plan at its own time.

The fake's scripted ``stall`` pauses its physics and its ``time_boot_ms`` for a few wall seconds
while its HEARTBEAT goes on, as ArduCopter SITL at speed-up 4 falls behind on a loaded machine
(measured: 2.5 vehicle seconds lost within 3 s). On the vehicle's clock (the default
``plan_clock``) the flight waits for it and completes on time against that clock; on the ground
station's wall clock the plan runs ahead of the stalled vehicle and the tracking watch ends it.
"""

from __future__ import annotations

import gc

import numpy as np
import pytest
from link_support import TRACKING_RATE_HZ as RATE_HZ
from link_support import TRACKING_TIME_SCALE as TIME_SCALE
from link_support import plan_speed_max_m_s

from gcs.flight import Flight, FlightOptions, FlightProgress
from planner import PlanFile, Trajectory
from sitl_fixtures.stalls import StallMeter, tracking_gap_s

STALL_S = 2.5
MARGIN_M = 3.0
# the fake's on-time p95 on this plan at time scale 4, without a stall, on the loaded 2-core
# machine: 1.8-2.0 m on either clock (measured); with the stall on the wall clock: 9.5 m
ONTIME_P95_M = 3.0
ALTITUDE_LOW_M = 8.0  # a short climb: the test is about the plan
RERUN_IF_STALLED = pytest.mark.flaky(reruns=2, only_rerun=["MachineStalled"])


@pytest.fixture
def trajectory() -> Trajectory:
    """A 20 s S-bend at up to about 10 m/s that starts where the fake takes off (no way to the start)."""
    return PlanFile.model_validate({
        "mission": "pacing", "degree": 4, "duration_s": 20.0,
        "control_points_m": [[0, 0], [50, 0], [100, 60], [150, 0], [200, 0]], "feasible": True,
        "certificate": {"method": "hand-made test curve", "speed_max_m_s": 14.0, "speed_min_m_s": 0.0},
        "solver": {"status": "hand-made"},
    }).trajectory()


def _fly_with_a_stall(fake, link, trajectory, *, plan_clock: str, telemetry: bool = True):
    """Fly the plan; a third of the way through it, the simulator stalls for STALL_S wall seconds."""
    stalled: list[float] = []

    def progress(p: FlightProgress) -> None:
        if p.phase == "plan" and not stalled and p.plan_time_s >= trajectory.duration_s / 3.0:
            stalled.append(p.plan_time_s)
            fake.stall(STALL_S, telemetry=telemetry)

    options = FlightOptions(altitude_m=ALTITUDE_LOW_M, rate_hz=RATE_HZ, time_scale=TIME_SCALE,
                            tracking_margin_m=MARGIN_M, plan_clock=plan_clock)  # type: ignore[arg-type]
    gc.collect()
    with StallMeter() as meter:
        report = Flight(link, trajectory, options, progress=progress).run()
    assert stalled, "the plan never reached a third of its duration"
    return report, meter


@RERUN_IF_STALLED
@pytest.mark.parametrize(("flavor", "telemetry"), [
    ("ardupilot", True),
    # PX4, its streams silent during the stall (only the HEARTBEAT): the clock holds as well; a
    # heartbeat caught unread moves it by the moment it waited, not by the gap
    # (tests/link/test_vehicle_clock.py::test_a_heartbeat_caught_unread_does_not_run_the_clock_on)
    pytest.param("px4", False, marks=pytest.mark.slow),
])
def test_a_simulator_stall_mid_plan_is_waited_for_and_the_plan_is_flown_on_time(
        flavor, telemetry, make_fake, make_link, trajectory):
    fake = make_fake(flavor, time_scale=TIME_SCALE)
    link = make_link(fake)
    report, meter = _fly_with_a_stall(fake, link, trajectory, plan_clock="vehicle", telemetry=telemetry)
    assert report.outcome == "completed", report.message
    clock = report.options["plan_clock"]
    assert clock["paced_on"] == "vehicle" and clock["at_plan_end"] == "vehicle's clock" and clock["fallbacks_to_wall"] == 0
    # the plan took the stall longer on the wall clock: it waited for the vehicle
    started = next(e.time_s for e in report.events if e.kind == "plan_started")
    finished = next(e.time_s for e in report.events if e.kind == "plan_finished")
    nominal_s = trajectory.duration_s / TIME_SCALE
    assert finished - started > nominal_s + 0.8 * STALL_S
    tr = report.tracking
    assert tr is not None and tr.samples >= 30
    speed = plan_speed_max_m_s(trajectory)
    meter.check_timing("on-time p95 (m)", tr.p95_m, below=ONTIME_P95_M, detail=tr,
                       explain_s=tracking_gap_s(ONTIME_P95_M, speed_m_s=speed, time_scale=TIME_SCALE))
    meter.check_timing("tracking watch max (m)", report.options["tracking_error_max_m"], below=MARGIN_M,
                       explain_s=tracking_gap_s(MARGIN_M, speed_m_s=speed, time_scale=TIME_SCALE))
    # and it ends holding at the last point
    end = trajectory.position(np.array([trajectory.duration_s]))[0]
    truth = fake.state
    assert np.hypot(truth.position_ned_m[0] - end[1], truth.position_ned_m[1] - end[0]) < 1.5


@pytest.mark.slow
@RERUN_IF_STALLED
def test_on_the_wall_clock_the_same_stall_leaves_the_vehicle_behind_its_plan(make_fake, make_link, trajectory):
    fake = make_fake("ardupilot", time_scale=TIME_SCALE)
    link = make_link(fake)
    report, _ = _fly_with_a_stall(fake, link, trajectory, plan_clock="wall")
    # 2.5 s at 4x is 10 plan seconds run ahead of a vehicle that cannot move: far off the margin
    assert report.outcome == "tracking_exceeded", report.message
    assert report.options["plan_clock"] == {"paced_on": "wall"}
    assert report.options["tracking_error_max_m"] > MARGIN_M


def test_plan_clock_is_checked() -> None:
    with pytest.raises(ValueError, match="plan_clock"):
        FlightOptions(altitude_m=10.0, plan_clock="gps")  # type: ignore[arg-type]
