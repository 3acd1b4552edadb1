"""The StallMeter that tells a machine stall from a slow ground station (sitl_fixtures/stalls.py)."""

from __future__ import annotations

import os
import signal
import time

import pytest

from sitl_fixtures.stalls import MachineStalled, StallMeter, steal_ticks


def test_a_stopped_witness_is_a_stall_and_the_meter_says_how_long():
    meter = StallMeter().start()
    pid = meter._proc.pid
    os.kill(pid, signal.SIGSTOP)  # as a hypervisor that takes the machine away for 120 ms
    time.sleep(0.12)
    os.kill(pid, signal.SIGCONT)
    meter.stop()
    assert meter.witness_gap_s is not None and meter.witness_gap_s > 0.1
    assert meter.stalled and meter.window_s >= 0.12
    assert f"overslept by up to {meter.witness_gap_s * 1000:.0f} ms" in meter.describe()


def test_steal_time_is_read_where_linux_reports_it():
    ticks = steal_ticks()
    assert ticks is None or ticks >= 0
    meter = StallMeter()
    with meter:
        time.sleep(0.05)
    assert meter.witness_gap_s is not None and meter._proc is None  # the witness is gone


def _meter(stolen_s, witness_gap_s, gc_pause_s=0.0):
    meter = StallMeter(threshold_s=0.03)
    meter.stolen_s, meter.witness_gap_s, meter.gc_pause_s = stolen_s, witness_gap_s, gc_pause_s
    return meter


def test_a_full_garbage_collection_in_the_window_is_timed():
    import gc

    junk = [[{}] for _ in range(300_000)]  # enough objects for a collection that takes a while
    with StallMeter() as meter:
        gc.collect(1)  # a young collection is not a stall
        young = meter.gc_pause_s
        gc.collect()
    del junk
    assert young == 0.0 and meter.gc_pause_s > 0.0
    assert meter._on_gc not in gc.callbacks
    assert _meter(0.0, 0.001, gc_pause_s=0.05).stalled


@pytest.mark.parametrize(("stolen_s", "gap_s", "stalled"), [
    (0.0, 0.002, False), (None, None, False), (0.04, 0.002, True), (0.0, 0.05, True), (None, 0.03, True),
])
def test_either_measure_over_the_threshold_is_a_stall(stolen_s, gap_s, stalled):
    assert _meter(stolen_s, gap_s).stalled is stalled


def test_blame_names_the_stall_only_when_there_was_one():
    with pytest.raises(MachineStalled, match=r"the machine stalled .*stole 40 ms.*: p95 7 m"):
        with _meter(0.04, 0.001).blame():
            raise AssertionError("p95 7 m")
    with pytest.raises(AssertionError) as plain:
        with _meter(0.0, 0.001).blame():
            raise AssertionError("p95 7 m")
    assert type(plain.value) is AssertionError  # the code's fault: no rerun
    with pytest.raises(ValueError):  # other errors pass through untouched
        with _meter(0.04, 0.001).blame():
            raise ValueError("not a timing bound")
