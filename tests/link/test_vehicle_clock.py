"""The flight clock on the vehicle's time_boot_ms (``gcs.link.VehicleClock``), on a scripted wall clock."""

from __future__ import annotations

import pytest

from gcs.link import VehicleClock, VehicleState


class Wall:
    """A wall clock the test moves by hand."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _clock(time_scale: float = 4.0, **kw: float) -> tuple[VehicleClock, Wall]:
    wall = Wall()
    return VehicleClock(time_scale=time_scale, wall=wall, **kw), wall


def _feed(clock: VehicleClock, wall: Wall, *, boot_s: float, dt_wall: float) -> None:
    wall.t += dt_wall
    clock.report(int(round(boot_s * 1000)), wall.t)


def test_it_runs_on_wall_time_until_the_vehicle_sends_two_increasing_boot_stamps() -> None:
    clock, wall = _clock()
    t0 = clock.now()
    wall.t += 1.0
    assert clock.now() == pytest.approx(t0 + 1.0) and clock.source == "wall"
    clock.report(5000, wall.t)  # one stamp: not yet usable
    assert clock.source == "wall"
    before = clock.now()
    _feed(clock, wall, boot_s=5.2, dt_wall=0.05)
    assert clock.source == "vehicle"
    # entering the vehicle's clock is continuous: no jump
    assert clock.now() == pytest.approx(before + 0.05, abs=1e-9)


def test_it_follows_a_simulator_that_runs_slower_than_its_speed_up() -> None:
    clock, wall = _clock(time_scale=4.0)
    _feed(clock, wall, boot_s=10.0, dt_wall=0.0)
    _feed(clock, wall, boot_s=10.05, dt_wall=0.0125)
    start = clock.now()
    boot = 10.05
    for _ in range(400):  # 5 wall seconds at 80 Hz, the simulator at 2x instead of 4x
        boot += 0.025
        _feed(clock, wall, boot_s=boot, dt_wall=0.0125)
    # 10 vehicle seconds passed: 2.5 clock seconds (vehicle seconds / time scale), not 5
    assert clock.now() - start == pytest.approx(10.0 / 4.0, abs=0.01)


def test_a_stall_stops_the_clock_within_the_extrapolation_cap_and_it_never_goes_back() -> None:
    clock, wall = _clock(time_scale=4.0, extrapolate_max_s=0.25)
    _feed(clock, wall, boot_s=10.0, dt_wall=0.0)
    _feed(clock, wall, boot_s=10.1, dt_wall=0.025)
    held = clock.now()
    readings = []
    for _ in range(120):  # 3 wall seconds of frozen stamps: the simulator stalled
        _feed(clock, wall, boot_s=10.1, dt_wall=0.025)
        readings.append(clock.now())
    assert readings == sorted(readings)
    # extrapolated for at most 0.25 vehicle seconds (0.0625 clock seconds at 4x), then held
    assert readings[-1] - held == pytest.approx(0.25 / 4.0)
    # the vehicle resumes from where it stopped: the clock waits for it, then follows it
    _feed(clock, wall, boot_s=10.15, dt_wall=0.0125)
    assert clock.now() == pytest.approx(readings[-1])  # behind the cap: held, not back
    for i in range(1, 41):
        _feed(clock, wall, boot_s=10.15 + 0.05 * i, dt_wall=0.0125)
    assert clock.now() == pytest.approx(held + (12.15 - 10.1) / 4.0, abs=1e-6)
    assert clock.source == "vehicle" and clock.fallbacks == 0


def test_reports_are_placed_at_the_time_the_vehicle_measured_them() -> None:
    clock, wall = _clock(time_scale=4.0)
    _feed(clock, wall, boot_s=20.0, dt_wall=0.0)
    _feed(clock, wall, boot_s=20.1, dt_wall=0.025)
    at_20_1 = clock.at_report(20100, wall.t)
    # a report received late (0.3 s of downlink delay) is still placed at its own boot time
    assert clock.at_report(20500, wall.t + 0.3) - at_20_1 == pytest.approx(0.4 / 4.0)
    # without a stamp: the clock at its receipt
    assert clock.at_report(None, wall.t) == pytest.approx(clock.now())


def test_it_falls_back_to_wall_time_without_a_jump_when_the_boot_time_is_unusable() -> None:
    clock, wall = _clock(time_scale=1.0, silent_max_s=5.0)
    _feed(clock, wall, boot_s=30.0, dt_wall=0.0)
    _feed(clock, wall, boot_s=30.1, dt_wall=0.1)
    assert clock.source == "vehicle"
    # silent for longer than silent_max_s: held for 5 s, then on at wall rate
    wall.t += 5.0 + 2.0
    assert clock.source == "wall" and "did not advance" in clock.why_wall
    v = clock.now()
    wall.t += 1.0
    assert clock.now() == pytest.approx(v + 1.0)
    # a reboot (stamps going back) restarts the boot time: wall until two increasing stamps
    before = clock.now()
    _feed(clock, wall, boot_s=0.2, dt_wall=0.1)
    _feed(clock, wall, boot_s=0.3, dt_wall=0.1)
    assert clock.source == "vehicle"
    assert clock.now() == pytest.approx(before + 0.2, abs=1e-9)
    # stamps of 0 (a vehicle that does not fill them): wall time
    _feed(clock, wall, boot_s=0.0, dt_wall=0.1)
    assert clock.source == "wall" and clock.fallbacks == 2


def test_the_silent_fallback_holds_then_runs_at_wall_rate() -> None:
    clock, wall = _clock(time_scale=1.0, silent_max_s=5.0, gap_extrapolate_s=0.5)
    _feed(clock, wall, boot_s=1.0, dt_wall=0.0)
    _feed(clock, wall, boot_s=1.1, dt_wall=0.1)
    v0 = clock.now()
    wall.t += 3.0
    assert clock.now() == pytest.approx(v0 + 0.5)  # held at the gap's cap while the vehicle is silent
    wall.t += 4.0  # 7 s silent: wall time since the 5th second
    assert clock.now() == pytest.approx(v0 + 0.5 + 2.0)


def test_reports_read_late_do_not_hold_the_plan() -> None:
    """The ground station reads its socket late (a loaded machine): no report for 200 ms, then
    the backlog at once. The clock runs on at the time scale through the gap, and the late
    reports (which look behind) do not set it back."""
    clock, wall = _clock(time_scale=4.0, extrapolate_max_s=0.25, gap_extrapolate_s=0.5)
    boot = 50.0
    _feed(clock, wall, boot_s=boot, dt_wall=0.0)
    for _ in range(10):
        boot += 0.05
        _feed(clock, wall, boot_s=boot, dt_wall=0.0125)
    v0 = clock.now()
    wall.t += 0.2
    assert clock.now() == pytest.approx(v0 + 0.2)  # not held at 0.25 / 4 s
    for _ in range(16):  # the 0.8 vehicle seconds of the gap, read within a millisecond
        boot += 0.05
        clock.report(int(round(boot * 1000)), wall.t)
    assert clock.now() == pytest.approx(v0 + 0.2)
    for _ in range(8):  # on time again: the clock follows the vehicle
        boot += 0.05
        _feed(clock, wall, boot_s=boot, dt_wall=0.0125)
    assert clock.now() == pytest.approx(v0 + 0.3, abs=1e-6)


def test_it_reads_the_newest_stamp_of_a_telemetry_state() -> None:
    clock, wall = _clock(time_scale=2.0)
    clock.on_state(VehicleState(position_boot_ms=1000, position_time_s=wall.t))
    wall.t += 0.05
    clock.on_state(VehicleState(position_boot_ms=1000, position_time_s=wall.t - 0.05,
                                global_boot_ms=1100, global_time_s=wall.t))
    assert clock.source == "vehicle"
    with pytest.raises(ValueError, match="time_scale"):
        VehicleClock(time_scale=0.0)


def _clock_on_vehicle_time_with_pending() -> tuple[VehicleClock, Wall, list[bool], float]:
    """A 4x clock on the vehicle's time after two reports, its transport's unread-bytes flag
    (``waiting[0]``, False) and its value then."""
    waiting = [False]
    clock, wall = _clock(time_scale=4.0, extrapolate_max_s=0.25, late_reader_max_s=1.0,
                         pending=lambda: waiting[0])
    _feed(clock, wall, boot_s=10.0, dt_wall=0.0)
    _feed(clock, wall, boot_s=10.05, dt_wall=0.0125)
    return clock, wall, waiting, clock.now()


def test_unread_bytes_tell_a_late_reader_from_a_silent_vehicle() -> None:
    clock, wall, waiting, v0 = _clock_on_vehicle_time_with_pending()
    # nothing arrived: the vehicle is silent, the clock holds within 0.25 vehicle seconds
    wall.t += 0.4
    assert clock.now() == pytest.approx(v0 + 0.25 / 4.0)
    # bytes wait unread: the reader is late, the vehicle flies on from when they were first seen
    # waiting, for as long as they wait (up to late_reader_max_s)
    waiting[0] = True
    assert clock.now() == pytest.approx(v0 + 0.25 / 4.0)
    wall.t += 0.3
    assert clock.now() == pytest.approx(v0 + 0.25 / 4.0 + 0.3)
    wall.t += 2.0
    assert clock.now() == pytest.approx(v0 + 1.0)


def test_a_heartbeat_caught_unread_does_not_run_the_clock_on() -> None:
    """Position streams silent (a stalled simulator), heartbeats still coming: a heartbeat is
    unread for a moment once a second. Each moment moves the clock by the moment, never by the
    whole gap (up to late_reader_max_s of a stalled plan): past the stall's hold the clock is
    ahead by the longest moment, 1 ms."""
    clock, wall, waiting, v0 = _clock_on_vehicle_time_with_pending()
    for _ in range(3):  # three seconds of a stall, a heartbeat each second
        for _ in range(49):  # the stream asks 50 times a second
            wall.t += 0.02
            clock.now()
        waiting[0] = True
        clock.now()
        wall.t += 0.001  # read a millisecond later
        clock.now()
        waiting[0] = False
        wall.t += 0.019
        clock.now()
    assert clock.now() == pytest.approx(v0 + 0.25 / 4.0 + 0.001)
