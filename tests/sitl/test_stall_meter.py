"""The StallMeter that tells a machine stall from a slow ground station (sitl_fixtures/stalls.py).

Most cases replay a synthetic machine through the witness's own loop
(:func:`sitl_fixtures.stall_witness.watch`) on a fake clock: two CPUs whose steal
counters in a synthetic ``/proc/stat`` advance as scripted, and a witness that a theft of
its own CPU holds up. A 60 s window replays in a fraction of a second, exactly."""

from __future__ import annotations

import gc
import math
import os
import signal
import time

import numpy as np
import pytest

from sitl_fixtures.stall_witness import STEAL_SAMPLE_S, TICK_S, StealPieces, parse_steal, watch
from sitl_fixtures.stalls import (
    Gap,
    MachineStalled,
    StallMeter,
    TimingMiss,
    simulator_lag_gap,
    steal_ticks,
    tracking_gap_s,
)

PROC_STAT = """cpu  22190 158 5257 31295 378 0 171 {total} 0 0
cpu0 6117 135 1310 21911 97 0 57 {cpu0} 0 0
cpu1 16073 22 3946 9383 281 0 114 {cpu1} 0 0
intr 577311 0 0 0
ctxt 123456
"""


class FakeClock:
    def __init__(self) -> None:
        self.now_s = 1000.0

    def __call__(self) -> float:
        return self.now_s


class SyntheticMachine:
    """Two CPUs; ``thefts`` are ``(start_s, duration_s, cpu)`` seconds into the window in
    which the hypervisor holds that CPU. The witness runs on ``witness_cpu``: a theft of
    that CPU holds up its wait until the theft ends."""

    def __init__(self, clock: FakeClock, thefts: list[tuple[float, float, int]], *, witness_cpu: int = 1,
                 base_ticks: tuple[int, int] = (30, 33)) -> None:
        self.clock, self.thefts, self.witness_cpu, self.base_ticks = clock, thefts, witness_cpu, base_ticks
        self.t0 = clock.now_s

    def stolen_s(self, cpu: int, at_s: float) -> float:
        return sum(min(max(at_s - start, 0.0), length) for start, length, c in self.thefts if c == cpu)

    def proc_stat(self) -> str:
        at = self.clock.now_s - self.t0
        # the kernel accumulates steal in ns and reports whole 10 ms ticks
        cpu0, cpu1 = (self.base_ticks[c] + math.floor(self.stolen_s(c, at) / TICK_S + 1e-9) for c in (0, 1))
        return PROC_STAT.format(total=cpu0 + cpu1, cpu0=cpu0, cpu1=cpu1)

    def wait(self, timeout_s: float) -> None:
        at = self.clock.now_s - self.t0 + timeout_s
        for start, length, cpu in self.thefts:
            if cpu == self.witness_cpu and start <= at < start + length:
                at = start + length  # the witness's CPU was away: it wakes when the CPU is back
        self.clock.now_s = self.t0 + at


class ReplayWitness:
    """A :class:`~sitl_fixtures.stalls.Witness` that runs the witness loop over a synthetic
    machine for ``window_s`` when the meter stops it."""

    def __init__(self, machine: SyntheticMachine, window_s: float) -> None:
        self.machine, self.window_s = machine, window_s

    def start(self) -> None:
        pass

    def stop(self) -> dict[str, float | int | None]:
        machine, end = self.machine, self.machine.t0 + self.window_s

        def stop_requested(timeout_s: float) -> bool:
            machine.wait(timeout_s)
            return machine.clock.now_s >= end

        return watch(stop_requested, clock=machine.clock, read_stat=machine.proc_stat)


def replay(thefts: list[tuple[float, float, int]], *, window_s: float = 60.0, witness_cpu: int = 1,
           threshold_s: float = 0.03) -> tuple[StallMeter, SyntheticMachine]:
    clock = FakeClock()
    machine = SyntheticMachine(clock, thefts, witness_cpu=witness_cpu)
    meter = StallMeter(threshold_s, clock=clock, witness=lambda: ReplayWitness(machine, window_s))
    with meter:
        pass
    return meter, machine


def test_a_60_s_window_with_ordinary_steal_ticks_is_not_a_stall():
    # a tick (10 ms) every 20 s, on one CPU or the other: what this machine's steal clock does
    ordinary = [(10.0, TICK_S, 0), (30.0, TICK_S, 1), (50.0, TICK_S, 0)]
    meter, machine = replay(ordinary)
    summed_s = machine.stolen_s(0, 60.0) + machine.stolen_s(1, 60.0)
    assert summed_s == pytest.approx(0.03)  # the window's sum reaches 30 ms: a sum would call this a stall
    assert meter.window_s == pytest.approx(60.0, abs=0.01)
    assert meter.steal_gap is not None and meter.steal_gap.duration_s == pytest.approx(TICK_S)
    assert meter.witness_gap is not None and meter.witness_gap.duration_s <= TICK_S + 1e-9  # held up by a tick
    assert not meter.stalled and meter.explaining_gap() is None
    with pytest.raises(TimingMiss, match=r"no gap in one piece explains it \(it needs 30 ms; the longest: the "
                                         r"hypervisor took one CPU away for 10 ms in one piece"):
        meter.check_timing("tracking p95 (m)", 7.0, below=2.0)


@pytest.mark.parametrize("witness_cpu", [0, 1], ids=["witness-on-the-stolen-cpu", "witness-on-the-other-cpu"])
def test_a_single_150_ms_steal_interval_is_a_stall(witness_cpu):
    # the ordinary ticks as above, and once the hypervisor holds CPU 0 for 150 ms at 20.013 s
    meter, _ = replay([(10.0, TICK_S, 0), (20.013, 0.15, 0), (30.0, TICK_S, 1)], witness_cpu=witness_cpu)
    steal = meter.steal_gap
    assert steal is not None and steal.duration_s == pytest.approx(0.15, abs=TICK_S)  # whole, not cut per sample
    assert 20.013 - STEAL_SAMPLE_S <= steal.at_s <= 20.013
    if witness_cpu == 0:  # held up itself: one oversleep of the whole theft
        assert meter.witness_gap.duration_s == pytest.approx(0.15, abs=0.002)
    else:  # on the other CPU it only sees the ordinary tick of its own
        assert meter.witness_gap.duration_s <= TICK_S + 1e-9
    assert meter.stalled and meter.longest_gap.duration_s >= 0.14
    with pytest.raises(MachineStalled, match=r"tracking p95 \(m\) 7, bound below 2: the machine stalled: ") as exc:
        meter.check_timing("tracking p95 (m)", 7.0, below=2.0)
    assert exc.value.gap == meter.longest_gap


def test_steal_pieces_join_the_sampling_intervals_of_one_theft_and_never_separate_ticks():
    pieces = StealPieces()
    # 20 ms samples; CPU 0 stolen for 100 ms straight, then ticks of CPU 1 every other interval
    ticks = [(0, 0), (1, 0), (3, 0), (5, 0), (7, 0), (9, 0), (10, 0), (10, 1), (10, 1), (10, 2), (10, 2), (10, 3)]
    for k, sample in enumerate(ticks):
        pieces.add(0.02 * k, sample)
    assert pieces.longest_s == pytest.approx(0.10) and pieces.longest_at_s == pytest.approx(0.0)
    scattered = StealPieces()
    for k in range(200):  # 30 ms samples for 6 s, each CPU a tick in every other one: 1 s of steal in all
        scattered.add(0.03 * k, (k // 2, k // 2 + k % 2))
    assert scattered.longest_s == pytest.approx(TICK_S)  # each tick is a piece of its own


def test_parse_steal_reads_each_cpu_and_falls_back_to_the_total():
    assert parse_steal(PROC_STAT.format(total=63, cpu0=30, cpu1=33)) == (30, 33)
    assert parse_steal("cpu  1 2 3 4 5 6 7 41 0 0\nintr 5\n") == (41,)
    assert parse_steal("intr 5\n") is None and parse_steal("cpu 1 2 3\n") is None


def test_a_stopped_witness_is_a_stall_and_the_meter_says_how_long():
    meter = StallMeter().start()
    pid = meter.witness.pid
    os.kill(pid, signal.SIGSTOP)  # as a hypervisor that takes the machine away for 120 ms
    time.sleep(0.12)
    os.kill(pid, signal.SIGCONT)
    meter.stop()
    gap = meter.witness_gap
    assert gap is not None and gap.duration_s > 0.1 and gap.source == "witness"
    assert meter.stalled and meter.window_s >= 0.12
    assert f"a witness oversleep of {gap.duration_s * 1000:.0f} ms" in meter.describe()
    assert gap.describe().startswith(f"a witness process overslept {gap.duration_s * 1000:.0f} ms in one piece")


def test_steal_time_is_read_where_linux_reports_it():
    ticks = steal_ticks()
    assert ticks is None or (len(ticks) >= 1 and min(ticks) >= 0)
    meter = StallMeter()
    with meter:
        time.sleep(0.15)
    assert meter.witness_gap is not None and meter.witness.pid is None  # the witness is gone
    assert (meter.steal_gap is None) == (ticks is None)


def _meter(*gaps: Gap, threshold_s: float = 0.03) -> StallMeter:
    """A stopped meter that measured ``gaps`` (one per source)."""
    found = {g.source: g for g in gaps}

    class Fixed:
        def start(self) -> None:
            pass

        def stop(self) -> dict[str, float | int | None]:
            witness, steal = found.get("witness"), found.get("steal")
            return {"oversleep_s": witness.duration_s if witness else 0.0, "oversleep_at_s": None,
                    "steal_s": steal.duration_s if steal else None, "steal_at_s": None}

    meter = StallMeter(threshold_s, witness=Fixed).start().stop()
    meter.gc_gap = found.get("gc")
    return meter


def test_a_full_garbage_collection_in_the_window_is_timed():
    junk = [[{}] for _ in range(300_000)]  # enough objects for a collection that takes a while
    with StallMeter() as meter:
        gc.collect(1)  # a young collection is not a stall
        young = meter.gc_gap
        gc.collect()
    del junk
    assert young is None and meter.gc_gap is not None and meter.gc_gap.duration_s > 0.0
    assert meter._on_gc not in gc.callbacks
    assert _meter(Gap("gc", 0.05)).stalled


@pytest.mark.parametrize(("gaps", "stalled"), [
    ((Gap("steal", 0.0), Gap("witness", 0.002)), False),
    ((), False),
    ((Gap("steal", 0.04), Gap("witness", 0.002)), True),
    ((Gap("steal", 0.0), Gap("witness", 0.05)), True),
    ((Gap("witness", 0.03),), True),
    ((Gap("witness", 0.029), Gap("steal", 0.02), Gap("gc", 0.02)), False),  # three short gaps are not one long one
])
def test_one_gap_over_the_threshold_is_a_stall(gaps, stalled):
    assert _meter(*gaps).stalled is stalled


def test_the_gap_must_be_long_enough_to_explain_the_miss():
    meter = _meter(Gap("witness", 0.08))
    # 2 m behind at 14.8 m/s and time scale 12 needs 11 ms: the 30 ms floor rules
    assert tracking_gap_s(2.0, speed_m_s=14.8, time_scale=12.0) == pytest.approx(2.0 / 177.6)
    with pytest.raises(MachineStalled, match="needs 30 ms"):
        meter.check_timing("tracking p95 (m)", 7.0, below=2.0, explain_s=tracking_gap_s(2.0, speed_m_s=14.8,
                                                                                        time_scale=12.0))
    # at time scale 1 the same 2 m needs 135 ms: an 80 ms gap does not explain it
    with pytest.raises(TimingMiss, match="it needs 135 ms"):
        meter.check_timing("tracking p95 (m)", 7.0, below=2.0, explain_s=tracking_gap_s(2.0, speed_m_s=14.8,
                                                                                        time_scale=1.0))
    meter.check_timing("stream overruns", 0, at_most=0, explain_s=1 / 20)  # within its bound: nothing raised
    meter.check_timing("tracking max (m)", 3.9, below=4.0)


def test_only_a_timing_number_can_be_blamed():
    stalled = _meter(Gap("steal", 0.15))
    outcome = "mode_changed"  # what a flight reports when the pilot took over
    with pytest.raises(AssertionError) as plain:  # checked outside the meter, as the flight tests do
        assert outcome == "completed", outcome
    assert type(plain.value) is AssertionError  # the code's fault: no rerun, stall or not
    with pytest.raises(TypeError, match="checks a measured number, got bool"):
        stalled.check_timing("flight completed", outcome == "completed", at_most=True)
    with pytest.raises(TypeError, match="got str"):
        stalled.check_timing("mode", outcome, below=1)
    with pytest.raises(TypeError, match="one of below= and at_most="):
        stalled.check_timing("jitter (s)", 0.2, below=0.1, at_most=0.1)
    with pytest.raises(RuntimeError, match="needs a stopped meter"):
        StallMeter(witness=lambda: ReplayWitness(SyntheticMachine(FakeClock(), []), 1.0)).start().check_timing(
            "jitter (s)", 0.2, below=0.1)
    with pytest.raises(ValueError, match="explain_s must be"):
        stalled.check_timing("jitter (s)", 0.2, below=0.1, explain_s=-1.0)
    # a miss with no gap at all names what it measured
    with pytest.raises(TimingMiss, match=r"p95 7, bound below 2 \(samples 300\); no gap in one piece explains it"):
        _meter(Gap("witness", 0.001)).check_timing("p95", 7.0, below=2.0, detail="samples 300")


def test_a_simulator_stall_is_measured_on_its_own_clock() -> None:
    recv = np.arange(0.0, 60.0, 0.05)  # 20 Hz of reports, speed-up 4
    boot = 4.0 * recv
    boot[recv > 30.0] -= 2.0  # the simulator lost 2 vehicle seconds (0.5 s of wall time) at 30 s
    gap = simulator_lag_gap(recv, boot, speedup=4.0)
    assert gap is not None and gap.source == "simulator"
    assert gap.duration_s == pytest.approx(0.5, abs=1e-6) and 27.0 <= (gap.at_s or 0.0) <= 30.0
    steady = simulator_lag_gap(recv, 4.0 * recv + 0.01 * np.sin(recv), speedup=4.0)  # link jitter only
    assert steady is not None and steady.duration_s < 0.01
