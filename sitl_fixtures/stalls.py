"""Did the machine itself stall during a test? A witness for time-scaled flights.

A flight on the fake at time scale 12 turns every stall of the machine into twelve
times as much simulated time without a fresh setpoint: a 150 ms stall of a 2-core
virtual machine (the hypervisor running another guest, say) leaves the fake 1.8 s of
plan time behind, metres off the plan, through no fault of the ground station. At time
scale 1 the same stall costs a real vehicle a few centimetres.

:class:`StallMeter` measures such stalls from outside the code under test, three ways:

- **steal time**: the time the hypervisor took the machine's CPUs away, summed over
  CPUs, from ``/proc/stat`` (Linux; in 10 ms ticks);
- **a witness process** that sleeps 1 ms at a time at a raised priority (nice -10 when
  allowed, so load of our own does not delay it) and keeps its largest oversleep;
- **the garbage collector of this process**: its longest full collection (generation 2)
  in the window. A test process that has run hundreds of tests holds a large heap, and a
  full collection stops every thread in it, the fake's and the ground station's alike.

A test that fails a timing bound while the meter saw the machine stall raises
:class:`MachineStalled` (an ``AssertionError``), which the test suite reruns
(``@pytest.mark.flaky(reruns=2, only_rerun=["MachineStalled"])``); a failure with no
stall seen is the code's, and fails at once.
"""

from __future__ import annotations

import gc
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

PROC_STAT = Path("/proc/stat")
TICK_S = 0.01  # USER_HZ 100: /proc/stat counts in 10 ms ticks on every Linux we run
STALL_THRESHOLD_S = 0.03

_WITNESS = r"""
import os, select, sys, time
try:
    os.nice(-10)
except OSError:
    pass
worst = 0.0
last = time.monotonic()  # before "ready": a stall from then on is measured
print("ready", flush=True)
while True:
    readable, _, _ = select.select([sys.stdin], [], [], 0.001)
    now = time.monotonic()
    worst = max(worst, now - last - 0.001)
    last = now
    if readable:
        break
print(f"{worst:.6f}", flush=True)
"""


class MachineStalled(AssertionError):
    """A timing bound failed while the machine was seen to stall (see :class:`StallMeter`)."""


def steal_ticks() -> int | None:
    """Steal time of all CPUs in ticks since boot, or None where ``/proc/stat`` has none."""
    try:
        first = PROC_STAT.read_text().splitlines()[0].split()
    except (OSError, IndexError):
        return None
    if first[0] != "cpu" or len(first) < 9:
        return None
    return int(first[8])


class StallMeter:
    """Measure machine stalls over a ``with`` block (or between :meth:`start` and :meth:`stop`).

    ``threshold_s`` is the stall that counts: 30 ms, two setpoint periods at 60 Hz."""

    def __init__(self, threshold_s: float = STALL_THRESHOLD_S) -> None:
        self.threshold_s = float(threshold_s)
        self.stolen_s: float | None = None
        self.witness_gap_s: float | None = None
        self.gc_pause_s = 0.0
        self.window_s = 0.0
        self._gc_t0: float | None = None
        self._proc: subprocess.Popen[str] | None = None
        self._steal0: int | None = None
        self._t0 = 0.0

    def start(self) -> StallMeter:
        self._proc = subprocess.Popen(
            [sys.executable, "-c", _WITNESS], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        )
        assert self._proc.stdout is not None
        self._proc.stdout.readline()  # "ready": the witness is watching
        self._steal0 = steal_ticks()
        gc.callbacks.append(self._on_gc)
        self._t0 = time.monotonic()
        return self

    def _on_gc(self, phase: str, info: dict[str, int]) -> None:
        if info.get("generation") != 2:
            return
        if phase == "start":
            self._gc_t0 = time.monotonic()
        elif self._gc_t0 is not None:
            self.gc_pause_s = max(self.gc_pause_s, time.monotonic() - self._gc_t0)
            self._gc_t0 = None

    def stop(self) -> StallMeter:
        self.window_s = time.monotonic() - self._t0
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)
        steal1 = steal_ticks()
        if self._steal0 is not None and steal1 is not None:
            self.stolen_s = (steal1 - self._steal0) * TICK_S
        proc, self._proc = self._proc, None
        if proc is not None:
            try:
                out, _ = proc.communicate(input="", timeout=5.0)
                self.witness_gap_s = float(out.split()[-1])
            except (subprocess.TimeoutExpired, ValueError, IndexError):
                proc.kill()
                proc.wait()
        return self

    def __enter__(self) -> StallMeter:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def stalled(self) -> bool:
        """True when the machine lost at least ``threshold_s`` in any of the three ways."""
        measures = (self.stolen_s, self.witness_gap_s, self.gc_pause_s)
        return any(v is not None and v >= self.threshold_s for v in measures)

    def describe(self) -> str:
        def ms(value: float | None) -> str:
            return "unknown" if value is None else f"{value * 1000:.0f} ms"

        return (f"over {self.window_s:.1f} s the hypervisor stole {ms(self.stolen_s)} of CPU, a witness "
                f"process overslept by up to {ms(self.witness_gap_s)} and a full garbage collection "
                f"here paused {ms(self.gc_pause_s)}")

    @contextmanager
    def blame(self) -> Iterator[None]:
        """Turn an ``AssertionError`` inside the block into :class:`MachineStalled` when the
        meter (already stopped) saw a stall; other failures pass through unchanged."""
        try:
            yield
        except AssertionError as exc:
            if self.stalled and not isinstance(exc, MachineStalled):
                raise MachineStalled(f"the machine stalled ({self.describe()}): {exc}") from exc
            raise
