"""Every fault: the ground station notices, reacts as its policy says, and never streams
setpoints to a vehicle that is not in the expected mode."""

from __future__ import annotations

import threading
import time

import pytest
from link_support import ALTITUDE_M, RATE_HZ, TIME_SCALE, plan_speed_max_m_s

from gcs.flight import FailurePolicy, Flight, FlightOptions
from gcs.link import FLAVORS, read_tlog
from sitl_fixtures.stalls import StallMeter, tracking_gap_s

SETPOINT_MSGS = {"SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT"}
SETPOINT_MODE = {"px4": "OFFBOARD", "ardupilot": "GUIDED"}
HOLD = {"px4": "HOLD", "ardupilot": "BRAKE"}  # what the ground station commands
PILOT = {"px4": "HOLD", "ardupilot": "LOITER"}  # where the fake's leave_offboard() puts it
RTL = {"px4": "RTL", "ardupilot": "RTL"}
# The streamer reads the mode just before packing; a heartbeat decoded in between can be
# stamped in the .tlog a little before that last send. 20 ms is far below one 1/RATE_HZ period.
RACE_MARGIN_US = 20_000


def _start(flight: Flight) -> tuple[threading.Thread, list]:
    reports: list = []
    worker = threading.Thread(target=lambda: reports.append(flight.run()), daemon=True)
    worker.start()
    return worker, reports


def _wait_in_plan(flight, fake, flavor, worker, reports):
    """Until the plan has been streamed for about 1/4 of its flight time."""
    deadline = time.monotonic() + 20.0
    while flight.phase != "plan" and time.monotonic() < deadline and worker.is_alive():
        time.sleep(0.01)
    if flight.phase == "plan":
        time.sleep(trajectory_wall_s(flight) / 4)
    if not (flight.phase == "plan" and fake.state.mode == SETPOINT_MODE[flavor]):
        worker.join(5.0)
        pytest.fail(f"flight never reached the plan: {reports[0].message if reports else 'still running'}; "
                    f"events {reports[0].events if reports else ''}")


def trajectory_wall_s(flight):
    return flight.trajectory.duration_s / flight.time_scale


def _tlog(path):
    ours, theirs = [], []
    for stamp, msg in read_tlog(path):
        (ours if msg.get_srcSystem() == 255 else theirs).append((stamp, msg))
    return ours, theirs


def _assert_no_setpoint_after_mode_left(tlog_path, flavor):
    """After the first heartbeat that shows the vehicle out of the setpoint mode, nothing was streamed."""
    fl = FLAVORS[flavor]
    ours, theirs = _tlog(tlog_path)
    wanted = fl.heartbeat_custom_mode(fl.setpoint_mode)
    seen_in_mode = False
    left_at = None
    for stamp, msg in theirs:
        if msg.get_type() != "HEARTBEAT":
            continue
        if msg.custom_mode == wanted:
            seen_in_mode = True
        elif seen_in_mode:
            left_at = stamp
            break
    assert left_at is not None, "the vehicle never left the setpoint mode"
    # The one send the streamer had decided on before the heartbeat reached it may go out late when
    # the machine preempts it between its mode check and the send (ci, 5 workers: one setpoint past
    # the 20 ms margin); a second would be a decision taken after the change was heard.
    late = [s for s, m in ours if m.get_type() in SETPOINT_MSGS and s > left_at + RACE_MARGIN_US]
    assert len(late) <= 1, f"{len(late)} setpoints sent after the mode change was heard"


DRAIN_QUIET_S = 0.25  # the fake has read what was sent before the stream stopped once nothing new comes for this long
DRAIN_MAX_S = 3.0


def _assert_stream_frozen(fake):
    """Nothing more reaches the vehicle once the flight has stopped streaming. A loaded machine's fake
    may read its socket late: setpoints sent before the stop are first let drain (a stream still running
    at its rate keeps arriving, and never drains), then half a second must pass without one. (When our
    own stream stopped is checked from the .tlog: ``_assert_no_setpoint_after_mode_left``.)"""
    deadline = time.monotonic() + DRAIN_MAX_S
    while time.monotonic() < deadline:
        last = fake.state.last_setpoint_time_s
        if not fake.wait_for(lambda s, last=last: s.last_setpoint_time_s != last, timeout_s=DRAIN_QUIET_S):
            break
    last = fake.state.last_setpoint_time_s
    assert not fake.wait_for(lambda s: s.last_setpoint_time_s != last, timeout_s=0.5)


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_vehicle_leaving_the_setpoint_mode_stops_the_stream_and_is_not_fought(flavor, make_fake, make_link, trajectory):
    fake = make_fake(flavor)
    link = make_link(fake)
    flight = Flight(link, trajectory, FlightOptions(altitude_m=ALTITUDE_M, rate_hz=RATE_HZ, time_scale=TIME_SCALE))
    worker, reports = _start(flight)
    _wait_in_plan(flight, fake, flavor, worker, reports)
    fake.leave_offboard()
    worker.join(10.0)
    (report,) = reports
    assert report.outcome == "mode_changed", report.message
    assert PILOT[flavor] in report.message or FLAVORS[flavor].hold_mode in report.message
    assert "commanded" not in [e.kind for e in report.events]  # do not fight the pilot
    _assert_stream_frozen(fake)
    assert fake.state.mode == PILOT[flavor]
    link.close()
    _assert_no_setpoint_after_mode_left(report.tlog_path, flavor)


@pytest.mark.parametrize(("flavor", "policy"), [("px4", "hold"), ("ardupilot", "rtl")])
def test_heartbeat_loss_is_detected_in_time_and_the_policy_mode_commanded_on_return(
    flavor, policy, make_fake, make_link, trajectory
):
    fake = make_fake(flavor)
    link = make_link(fake)
    pol = FailurePolicy(on_heartbeat_loss=policy, heartbeat_timeout_s=1.5, link_return_timeout_s=10.0)
    flight = Flight(link, trajectory, FlightOptions(altitude_m=ALTITUDE_M, rate_hz=RATE_HZ, time_scale=TIME_SCALE, policy=pol))
    worker, reports = _start(flight)
    _wait_in_plan(flight, fake, flavor, worker, reports)
    dropped_at = time.monotonic()
    fake.drop_link(2.2)  # longer than the timeout after the last heartbeat (<= 1 s before the drop)
    worker.join(20.0)
    (report,) = reports
    assert report.outcome == "heartbeat_lost", report.message
    lost = next(e for e in report.events if e.kind == "heartbeat_lost")
    delay = flight.start_time_s + lost.time_s - dropped_at
    # the last heartbeat came at most 1 s (its period) before the drop
    assert pol.heartbeat_timeout_s - 1.05 <= delay <= pol.heartbeat_timeout_s + 0.3
    kinds = [e.kind for e in report.events]
    assert kinds.index("heartbeat_lost") < kinds.index("link_regained") < kinds.index("commanded")
    target = RTL[flavor] if policy == "rtl" else HOLD[flavor]
    assert fake.wait_for(lambda s: s.mode == target, timeout_s=3.0), fake.state.mode
    _assert_stream_frozen(fake)
    link.close()
    ours, theirs = _tlog(report.tlog_path)
    hb = [s for s, m in theirs if m.get_type() == "HEARTBEAT"]
    gap_start = next(a for a, b in zip(hb, hb[1:], strict=False) if b - a > 1_900_000)
    deadline = gap_start + int(pol.heartbeat_timeout_s * 1e6) + RACE_MARGIN_US
    late = [s for s, m in ours if m.get_type() in SETPOINT_MSGS and s > deadline]
    assert late == []


def test_the_flight_watches_the_links_heartbeat_timeout_unless_its_policy_sets_one(make_fake, make_link, trajectory):
    """One setting governs the heartbeat watch: a policy without a timeout takes the link's (a
    policy's default of 3 s once cut short a flight whose link was given 6 s)."""
    link = make_link(make_fake("px4"), heartbeat_timeout_s=6.0)
    own = Flight(link, trajectory, FlightOptions(altitude_m=ALTITUDE_M, rate_hz=RATE_HZ, time_scale=TIME_SCALE))
    assert own.heartbeat_timeout_s == own.streamer.heartbeat_timeout_s == 6.0
    set_ = Flight(link, trajectory, FlightOptions(altitude_m=ALTITUDE_M, rate_hz=RATE_HZ, time_scale=TIME_SCALE,
                                                  policy=FailurePolicy(heartbeat_timeout_s=1.5)))
    assert set_.heartbeat_timeout_s == set_.streamer.heartbeat_timeout_s == 1.5
    with pytest.raises(ValueError, match="heartbeat_timeout_s"):
        FailurePolicy(heartbeat_timeout_s=0.0)


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_rejected_arm_aborts_with_a_typed_error_and_commands_hold(flavor, make_fake, make_link, trajectory):
    fake = make_fake(flavor)
    fake.faults.reject_arm = "test: arming switch off"
    link = make_link(fake)
    # a refused arm is asked again for arm_retry_s (10 s by default: a real vehicle settling);
    # this one never gives in, and 1 s shows the same outcome
    report = Flight(link, trajectory, FlightOptions(altitude_m=ALTITUDE_M, rate_hz=RATE_HZ, time_scale=TIME_SCALE,
                                                    arm_retry_s=1.0)).run()
    assert report.outcome == "command_failed"
    assert "CommandDenied" in report.message and "MAV_CMD_COMPONENT_ARM_DISARM" in report.message
    assert not fake.state.armed
    assert fake.wait_for(lambda s: s.mode == HOLD[flavor], timeout_s=3.0), fake.state.mode
    _assert_stream_frozen(fake)


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_rejected_mode_aborts_before_arming(flavor, make_fake, make_link, trajectory):
    fake = make_fake(flavor)
    fake.faults.reject_mode = {SETPOINT_MODE[flavor]}
    link = make_link(fake)
    report = Flight(link, trajectory, FlightOptions(altitude_m=ALTITUDE_M, rate_hz=RATE_HZ, time_scale=TIME_SCALE)).run()
    assert report.outcome == "command_failed"
    assert "ModeChangeRejected" in report.message and FLAVORS[flavor].setpoint_mode in report.message
    assert not fake.state.armed and fake.state.landed
    _assert_stream_frozen(fake)


@pytest.mark.flaky(reruns=2, only_rerun=["MachineStalled"])
@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_packet_loss_and_latency_degrade_but_the_flight_completes(flavor, make_fake, make_link, trajectory):
    # half the usual time scale: with loss and latency the test must not also depend on how
    # fast a loaded CI machine can run a 120 Hz stream and the fake side by side
    scale = TIME_SCALE / 2
    fake = make_fake(flavor, time_scale=scale)
    fake.faults.packet_loss = 0.10  # each way
    fake.faults.latency_s = 0.05 / scale  # 50 ms each way in plan time
    # a heartbeat a second, 10 % lost: three in a row (the default 3 s timeout) go about once in a
    # thousand seconds, once in some fifty runs of both flavours; the heartbeat watch has its own tests
    link = make_link(fake, heartbeat_timeout_s=6.0)
    # 10 Hz of plan time: at 5 plan-Hz one lost setpoint leaves 0.4 s of plan time
    # without a fresh target, which a real 20 Hz stream never sees
    with StallMeter() as meter:
        report = Flight(link, trajectory, FlightOptions(altitude_m=ALTITUDE_M, rate_hz=10.0 * scale,
                                                        time_scale=scale)).run()
    assert report.outcome == "completed", report.message
    # stated degradation with 10 % loss and 50 ms latency each way: on the path, p95 under 3 m and
    # max under 6 m (measured 0.4-0.6 m); on time, p95 under 8 m and max under 12 m. On a quiet machine
    # the on-time error is p95 1.4-1.8 m, max 1.5-2.8 m; in two loaded CI runs the ArduPilot fake was on
    # its path (p95 0.4 m) but p95 4.6 and 5.7 m off in time (the vehicle's clock read through lost and
    # late reports on a busy ground station), with no stall in one piece to explain it. A miss that a
    # measured gap explains is flown again (test_link_flight)
    speed = plan_speed_max_m_s(trajectory)
    t = report.tracking
    for what, value, bound_m in (("path p95", t.path_p95_m, 3.0), ("path max", t.path_max_m, 6.0),
                                 ("p95", t.p95_m, 8.0), ("max", t.max_m, 12.0)):
        meter.check_timing(f"tracking {what} (m)", value, below=bound_m, detail=(report.tracking, report.events),
                           explain_s=tracking_gap_s(bound_m, speed_m_s=speed, time_scale=scale))


def test_no_vehicle_is_a_link_failure_not_a_hang(make_link, trajectory):
    import socket

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))  # a port nobody answers on
    try:
        link = make_link(f"udpout:127.0.0.1:{sock.getsockname()[1]}")
        flight = Flight(link, trajectory, FlightOptions(altitude_m=ALTITUDE_M, connect_timeout_s=1.0))
        report = flight.run()
    finally:
        sock.close()
    assert report.outcome == "link_failed"
    assert "no PX4/ArduPilot heartbeat" in report.message


def test_a_stream_held_up_skips_its_late_ticks_counts_them_and_logs_when_and_where(make_fake, make_link, trajectory):
    """A progress consumer that holds the stream's thread for 0.3 s once, in the plan phase (its
    callback runs on that thread): the ticks it held up are skipped, counted in ``stream_overruns``,
    and every overrun is an event naming the phase, so a report says where its stream fell behind."""
    fake = make_fake("px4")
    held = threading.Event()

    def progress(p) -> None:
        if p.phase == "plan" and threading.current_thread().name == "setpoint-streamer" and not held.is_set():
            held.set()
            time.sleep(0.3)

    flight = Flight(make_link(fake), trajectory, FlightOptions(altitude_m=ALTITUDE_M, rate_hz=RATE_HZ,
                                                               time_scale=TIME_SCALE), progress=progress)
    report = flight.run()
    assert report.ok, report.message
    assert held.is_set()
    logged = [e for e in report.events if e.kind == "stream_overrun"]
    skipped = [int(e.detail.split(": ")[1].split(" ")[0]) for e in logged]
    assert sum(skipped) == report.stream_overruns >= int(0.3 * RATE_HZ) - 2  # 18 periods held, less the ticks' slack
    first = logged[skipped.index(max(skipped))]
    assert first.detail.startswith("plan: ") and "ms behind its next tick" in first.detail
