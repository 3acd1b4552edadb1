"""Fly the plan on the fake autopilot, both flavours, and check from telemetry that it followed the BP."""

from __future__ import annotations

import gc
import math

import numpy as np
import pytest
from link_support import ALTITUDE_M, hop_plan, plan_speed_max_m_s, read_json
from link_support import TRACKING_RATE_HZ as RATE_HZ
from link_support import TRACKING_TIME_SCALE as TIME_SCALE

from gcs.flight import Flight, FlightOptions, fly_plan
from gcs.link import LocalTangentPlane, read_tlog
from sitl_fixtures.stalls import StallMeter, tracking_gap_s

# Stated bound (report): horizontal tracking error p95 under 2 m, max under 4 m on the fake
# (measured: p95 about 0.5 m, max under 1 m). At time scale 12 a stall of the machine of
# 150 ms leaves the fake 1.8 s of plan time without a setpoint and p95 at 7-13 m (measured
# with SIGSTOP): a miss of a tracking bound that a gap the StallMeter measured explains is
# flown again; the outcome and the end state are checked outside the meter.
P95_BOUND_M = 2.0
MAX_BOUND_M = 4.0
HOLD = {"px4": "HOLD", "ardupilot": "BRAKE"}
# The fake ArduCopter flies scenario 2's 14.8 m/s plan on its path (path p95 0.2 m) but a few tens of ms of
# wall time behind it; at the tracking time scale 4 that is 1.79-2.00 m on time (p95, idle machine, against
# the 2 m bound; ci29 failed at 2.007). At 3: 1.50-1.59 m (25 s a flight; at 2, 1.27-1.37 m in 37 s).
SCALE = {"px4": TIME_SCALE, "ardupilot": 3.0}
RERUN_IF_STALLED = pytest.mark.flaky(reruns=2, only_rerun=["MachineStalled"])


def _fly(link, trajectory, *, time_scale=TIME_SCALE, **options):
    """``fly_plan`` at the link tests' time scale, with the StallMeter that watched it."""
    gc.collect()  # a full collection now, on the heap of every test before, rather than mid-flight
    with StallMeter() as meter:
        report = fly_plan(link, trajectory, altitude_m=options.pop("altitude_m", ALTITUDE_M), rate_hz=RATE_HZ,
                          time_scale=time_scale, **options)
    return report, meter


def _assert_followed(report, fake, trajectory, meter, *, time_scale=TIME_SCALE):
    assert report.outcome == "completed", report.message
    tr = report.tracking
    assert tr is not None and tr.samples >= 30
    assert tr.altitude_error_max_m < 1.0  # the plan holds its altitude: a stall does not move it
    _check_tracking(meter, tr, trajectory, max_bound_m=MAX_BOUND_M, time_scale=time_scale)
    _assert_holding_at_the_end(fake, trajectory)


def _check_tracking(meter, tr, trajectory, *, max_bound_m=None, time_scale=TIME_SCALE):
    """The timing-bound part of a flight: its tracking error, blamed on a stall only when a
    gap measured in one piece could leave the plan that far ahead."""
    speed = plan_speed_max_m_s(trajectory)
    meter.check_timing("tracking p95 (m)", tr.p95_m, below=P95_BOUND_M, detail=tr,
                       explain_s=tracking_gap_s(P95_BOUND_M, speed_m_s=speed, time_scale=time_scale))
    if max_bound_m is not None:
        meter.check_timing("tracking max (m)", tr.max_m, below=max_bound_m, detail=tr,
                           explain_s=tracking_gap_s(max_bound_m, speed_m_s=speed, time_scale=time_scale))


def _assert_holding_at_the_end(fake, trajectory):
    end = trajectory.position(np.array([trajectory.duration_s]))[0]
    truth = fake.state
    assert truth.mode == HOLD[fake.flavor]
    assert truth.armed and not truth.landed
    # ends holding at the last point (fake truth: NED, x north = mission y)
    assert math.hypot(truth.position_ned_m[0] - end[1], truth.position_ned_m[1] - end[0]) < 1.5
    assert abs(-truth.position_ned_m[2] - ALTITUDE_M) < 0.5


@RERUN_IF_STALLED
@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_flies_the_plan_in_local_ned(flavor, make_fake, make_link, trajectory, tmp_path):
    fake = make_fake(flavor, time_scale=SCALE[flavor])
    link = make_link(fake)
    summary = tmp_path / "summary.json"
    progress = []
    report, meter = _fly(link, trajectory, summary_path=summary, progress=progress.append, time_scale=SCALE[flavor])
    _assert_followed(report, fake, trajectory, meter, time_scale=SCALE[flavor])
    phases = list(dict.fromkeys(p.phase for p in progress))
    assert phases == ["connect", "preflight", "takeoff", "goto_start", "plan", "hold", "done"]
    times = [p.plan_time_s for p in progress]
    assert times == sorted(times) and times[-1] == pytest.approx(trajectory.duration_s)
    assert report.flavor == flavor
    kinds = [e.kind for e in report.events]
    for kind in ("vehicle", "armed", "altitude_reached", "at_start", "plan_started", "plan_finished", "holding"):
        assert kind in kinds
    # the JSON summary and the .tlog are on disk and say the same
    data = read_json(summary)
    assert data["outcome"] == "completed" and data["tracking"]["p95_m"] == report.tracking.p95_m
    link.close()
    msgs = [m.get_type() for _, m in read_tlog(report.tlog_path)]
    assert msgs.count("SET_POSITION_TARGET_LOCAL_NED") == report.setpoints_sent
    assert {"HEARTBEAT", "COMMAND_LONG", "COMMAND_ACK", "LOCAL_POSITION_NED"} <= set(msgs)


HOME_FROM_ORIGIN_M = np.array([12.0, -9.0])  # x east, y north: the vehicle's home is not the mission's origin


@RERUN_IF_STALLED
def test_flies_the_plan_in_global_int_with_an_origin_over_tcp(make_fake, make_link, trajectory):
    """The autopilot's local frame starts at its home, here 15 m from the mission's origin: the
    take-off, the way to the start and its check, the plan and the tracking are all in the
    mission's frame (from latitude and longitude), never in the autopilot's local one."""
    origin = LocalTangentPlane(lat_deg=45.0, lon_deg=7.0)
    (home_lat,), (home_lon,) = origin.to_geodetic(HOME_FROM_ORIGIN_M[None, :])
    scale = SCALE["ardupilot"]
    fake = make_fake("ardupilot", time_scale=scale, listen="tcpin:127.0.0.1:0", home_lat_deg=float(home_lat),
                     home_lon_deg=float(home_lon))
    link = make_link(f"tcp:127.0.0.1:{fake.address[1]}")
    report, meter = _fly(link, trajectory, origin=origin, time_scale=scale)
    assert report.outcome == "completed", report.message
    tr = report.tracking
    assert tr is not None and tr.samples >= 30 and tr.altitude_error_max_m < 1.0
    _check_tracking(meter, tr, trajectory, max_bound_m=MAX_BOUND_M, time_scale=scale)
    # the fake's truth is NED about its home: in the mission frame it ends holding at the plan's end
    end = trajectory.position(np.array([trajectory.duration_s]))[0]
    truth = fake.state
    at = HOME_FROM_ORIGIN_M + np.array([truth.position_ned_m[1], truth.position_ned_m[0]])
    assert truth.mode == HOLD["ardupilot"] and truth.armed and not truth.landed
    assert math.dist(at, end) < 1.5, (at, end)
    assert report.options["frame"] == "global_int"
    link.close()
    msgs = [m.get_type() for _, m in read_tlog(report.tlog_path)]
    assert "SET_POSITION_TARGET_LOCAL_NED" not in msgs
    assert msgs.count("SET_POSITION_TARGET_GLOBAL_INT") == report.setpoints_sent


def test_operator_hold_from_another_thread_stops_the_stream(make_fake, make_link, trajectory):
    import threading

    fake = make_fake("px4", time_scale=TIME_SCALE)
    link = make_link(fake)
    flight = Flight(link, trajectory, FlightOptions(altitude_m=ALTITUDE_M, rate_hz=RATE_HZ, time_scale=TIME_SCALE))
    reports = []
    worker = threading.Thread(target=lambda: reports.append(flight.run()))
    worker.start()
    assert fake.wait_for(lambda s: s.mode == "OFFBOARD" and s.position_ned_m[1] > 40.0, timeout_s=20.0)
    assert flight.phase == "plan"
    flight.hold()
    worker.join(10.0)
    (report,) = reports
    assert report.outcome == "held"
    assert fake.wait_for(lambda s: s.mode == "HOLD", timeout_s=3.0)
    last = fake.state.last_setpoint_time_s
    assert not fake.wait_for(lambda s: s.last_setpoint_time_s != last, timeout_s=0.5)


@RERUN_IF_STALLED
def test_airborne_handover_flies_a_new_plan_without_landing(make_fake, make_link):
    from planner import Trajectory

    fake = make_fake("px4", time_scale=TIME_SCALE)
    link = make_link(fake)
    # the first flight only takes the vehicle into the air and leaves it holding: the short hop
    hop = hop_plan().trajectory()
    first = fly_plan(link, hop, altitude_m=ALTITUDE_M, rate_hz=RATE_HZ, time_scale=TIME_SCALE)
    assert first.outcome == "completed" and fake.state.mode == "HOLD"
    end = hop.position(np.array([hop.duration_s]))[0]
    back = Trajectory([end, [100.0, 60.0], [5.0, 100.0]], 20.0)  # a replanned leg from where it holds
    refused = fly_plan(link, back, altitude_m=ALTITUDE_M, rate_hz=RATE_HZ, time_scale=TIME_SCALE)
    assert refused.outcome == "preflight_failed" and "already armed" in refused.message
    second, meter = _fly(link, back, altitude_m=ALTITUDE_M + 5.0, airborne_handover=True)
    assert second.outcome == "completed", (second.message, second.events)
    kinds = [e.kind for e in second.events]
    assert "handover" in kinds and "armed" not in kinds and "takeoff" not in kinds
    _check_tracking(meter, second.tracking, back)
    truth = fake.state
    assert truth.mode == "HOLD" and truth.armed and not truth.landed
    assert math.hypot(truth.position_ned_m[0] - 100.0, truth.position_ned_m[1] - 5.0) < 1.5
    assert abs(-truth.position_ned_m[2] - (ALTITUDE_M + 5.0)) < 0.5
