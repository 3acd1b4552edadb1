"""Did the machine itself stall during a test? A witness for time-scaled flights.

A flight on the fake at time scale 12 turns every stall of the machine into twelve
times as much simulated time without a fresh setpoint: a 150 ms stall of a 2-core
virtual machine (the hypervisor running another guest, say) leaves the fake 1.8 s of
plan time behind, metres off the plan, through no fault of the ground station. At time
scale 1 the same stall costs a real vehicle a few centimetres.

:class:`StallMeter` measures such stalls from outside the code under test as **gaps in
one piece**, three ways, and keeps the longest of each:

- **a witness process** (``stall_witness.py``) that waits 1 ms at a time at a raised
  priority (nice -10 when allowed, so load of our own does not delay it): its largest
  single oversleep;
- **steal time**, the time the hypervisor took a CPU away, which the witness samples
  from ``/proc/stat`` every 50 ms: the longest piece one CPU lost (a run of mostly-stolen
  sampling intervals and its two ends, see ``stall_witness.py``), never a sum over the
  window. Ordinary steal, a tick (10 ms) now and then, adds up past 30 ms over a 60 s
  flight while no piece is longer than a tick or two (measured on the 2-core CI machine
  shared with other sessions: 490 ms summed over 60 s, the longest piece 20 ms);
- **the garbage collector of this process**: its longest full collection (generation 2).
  A test process that has run hundreds of tests holds a large heap, and a full collection
  stops every thread in it, the fake's and the ground station's alike.

**The rule.** A gap explains a timing miss when it is at least ``threshold_s`` (30 ms,
two setpoint periods at 60 Hz) *and* at least the gap the test states the miss needs
(``explain_s``): for a tracking error, :func:`tracking_gap_s` (a gap of ``g`` wall
seconds lets a plan at ``v`` m/s and time scale ``k`` run at most ``v * k * g`` metres
ahead of the last setpoint); for a stream at ``rate_hz``, an overrun (a tick more than a
period late) needs a gap of one period, ``1 / rate_hz``.

**Only timing bounds can be blamed.** :meth:`StallMeter.check_timing` checks one
measured number against its bound once the meter has stopped. A miss raises
:class:`MachineStalled` when a gap explains it, which the test suite reruns
(``@pytest.mark.flaky(reruns=2, only_rerun=["MachineStalled"])``; ``tests/stall_reruns.py``
reports each rerun with its gap and fails the run on a rerun without one), and
:class:`TimingMiss` otherwise, which fails at once. Outcomes, mode changes and every
other check are plain ``assert`` statements outside the meter: no stall excuses them.
"""

from __future__ import annotations

import gc
import json
import math
import numbers
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Protocol

import numpy as np

from sitl_fixtures.stall_witness import TICK_S, parse_steal, read_proc_stat

__all__ = ["STALL_THRESHOLD_S", "TICK_S", "Gap", "MachineStalled", "ProcessWitness", "StallMeter", "TimingMiss",
           "simulator_lag_gap",
           "Witness", "steal_ticks", "tracking_gap_s"]

STALL_THRESHOLD_S = 0.03
WITNESS_SCRIPT = Path(__file__).with_name("stall_witness.py")

GapSource = Literal["witness", "steal", "gc", "simulator"]
_SAYS = {"simulator": "the simulator's own clock fell behind its speed-up (in wall time) by",
         "witness": "a witness process overslept", "steal": "the hypervisor took one CPU away for",
         "gc": "a full garbage collection paused this process for"}


@dataclass(frozen=True)
class Gap:
    """A stall measured in one piece: how (``source``), how long, and when (seconds into
    the meter's window, None when not known)."""

    source: GapSource
    duration_s: float
    at_s: float | None = None

    def describe(self) -> str:
        when = "" if self.at_s is None else f", {self.at_s:.1f} s into the window"
        return f"{_SAYS[self.source]} {self.duration_s * 1000:.0f} ms in one piece{when}"


class MachineStalled(AssertionError):
    """A timing bound failed and a gap the meter measured explains it (see :class:`StallMeter`)."""

    def __init__(self, message: str, gap: Gap | None = None) -> None:
        super().__init__(message)
        self.gap = gap


class TimingMiss(AssertionError):
    """A timing bound failed and no gap the meter measured explains it: the code's fault."""


class Witness(Protocol):
    """What watches the machine for :class:`StallMeter`: started with the window, stopped
    at its end with the result of :func:`sitl_fixtures.stall_witness.watch`, or None when
    it was lost."""

    def start(self) -> None: ...

    def stop(self) -> dict[str, float | int | None] | None: ...


class ProcessWitness:
    """``stall_witness.py`` in a process of its own, outside this process's GIL and GC."""

    def __init__(self) -> None:
        self._proc: subprocess.Popen[str] | None = None

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    def start(self) -> None:
        self._proc = subprocess.Popen([sys.executable, str(WITNESS_SCRIPT)], stdin=subprocess.PIPE,
                                      stdout=subprocess.PIPE, text=True)
        assert self._proc.stdout is not None
        self._proc.stdout.readline()  # "ready": the witness's clock runs

    def stop(self) -> dict[str, float | int | None] | None:
        proc, self._proc = self._proc, None
        if proc is None:
            return None
        try:
            out, _ = proc.communicate(input="", timeout=5.0)  # stdin closes: the witness reports
            result = json.loads(out.splitlines()[-1])
        except (subprocess.TimeoutExpired, ValueError, IndexError):
            proc.kill()
            proc.wait()
            return None
        return result if isinstance(result, dict) else None


def steal_ticks() -> tuple[int, ...] | None:
    """Steal time of each CPU in ticks since boot, or None where ``/proc/stat`` has none."""
    text = read_proc_stat()
    return None if text is None else parse_steal(text)


def simulator_lag_gap(receive_s: Sequence[float], boot_s: Sequence[float], *, speedup: float,
                      window_s: float = 3.0) -> Gap | None:
    """The longest stall of a simulator, measured on its own clock: the most its ``time_boot_ms``
    (``boot_s``, vehicle seconds) fell behind ``speedup`` times our receive clock (``receive_s``,
    ``time.monotonic()``) within any ``window_s`` wall seconds, as wall seconds (a SITL process
    starved of CPU on a loaded machine runs below its ``--speedup`` for a while and never makes
    the time up, so a plan streamed at the speed-up runs ahead of it). ``at_s`` counts from the
    first report. None without reports enough.

    A late *report* only makes the lag look smaller (its receive stamp is later), so the
    measure cannot blame the link's latency on the simulator.
    """
    recv, boot = np.asarray(receive_s, dtype=float), np.asarray(boot_s, dtype=float)
    if len(recv) < 10 or not speedup > 0:
        return None
    lag = (recv - recv[0]) * speedup - (boot - boot[0])  # vehicle seconds behind
    ahead = np.searchsorted(recv, recv + window_s)
    ok = ahead < len(recv)
    if not ok.any():
        return None
    growth = lag[ahead[ok]] - lag[ok]
    k = int(np.argmax(growth))
    return Gap("simulator", float(growth[k]) / speedup, float(recv[k] - recv[0]))


def tracking_gap_s(error_m: float, *, speed_m_s: float, time_scale: float) -> float:
    """The shortest wall-clock gap that can put a vehicle ``error_m`` metres off a plan
    flown at up to ``speed_m_s`` and ``time_scale`` plan seconds per wall second: while no
    setpoint arrives, the plan runs on by at most ``speed_m_s * time_scale`` m per second."""
    if speed_m_s <= 0 or time_scale <= 0:
        raise ValueError(f"tracking_gap_s needs a positive speed_m_s and time_scale, got {speed_m_s}, {time_scale}")
    return error_m / (speed_m_s * time_scale)


class StallMeter:
    """Measure machine stalls over a ``with`` block (or between :meth:`start` and :meth:`stop`).

    ``threshold_s`` is the shortest gap that counts (30 ms). ``clock`` (monotonic seconds)
    and ``witness`` (a factory of :class:`Witness`) are injectable, so a test can replay a
    synthetic machine exactly."""

    def __init__(self, threshold_s: float = STALL_THRESHOLD_S, *, clock: Callable[[], float] = time.monotonic,
                 witness: Callable[[], Witness] = ProcessWitness) -> None:
        if not (threshold_s > 0 and math.isfinite(threshold_s)):
            raise ValueError(f"threshold_s must be a positive number of seconds, got {threshold_s}")
        self.threshold_s = float(threshold_s)
        self.window_s = 0.0
        self.witness_gap: Gap | None = None
        self.steal_gap: Gap | None = None
        self.gc_gap: Gap | None = None
        self.witness: Witness | None = None
        self._clock = clock
        self._make_witness = witness
        self._running = False
        self._stopped = False
        self._gc_t0: float | None = None
        self._t0 = 0.0

    def start(self) -> StallMeter:
        self.witness = self._make_witness()
        self.witness.start()
        gc.callbacks.append(self._on_gc)
        self._t0 = self._clock()
        self._running, self._stopped = True, False
        return self

    def _on_gc(self, phase: str, info: dict[str, int]) -> None:
        if info.get("generation") != 2:
            return
        if phase == "start":
            self._gc_t0 = self._clock()
        elif self._gc_t0 is not None:
            pause = self._clock() - self._gc_t0
            if self.gc_gap is None or pause > self.gc_gap.duration_s:
                self.gc_gap = Gap("gc", pause, self._gc_t0 - self._t0)
            self._gc_t0 = None

    def stop(self) -> StallMeter:
        if not self._running:
            raise RuntimeError("StallMeter.stop() before start()")
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)
        record = self.witness.stop() if self.witness is not None else None
        self.window_s = self._clock() - self._t0
        if record is not None:
            self.witness_gap = self._gap("witness", record.get("oversleep_s"), record.get("oversleep_at_s"))
            self.steal_gap = self._gap("steal", record.get("steal_s"), record.get("steal_at_s"))
        self._running, self._stopped = False, True
        return self

    def _gap(self, source: GapSource, duration_s: float | int | None, at_s: float | int | None) -> Gap | None:
        if duration_s is None:
            return None
        return Gap(source, float(duration_s), None if at_s is None else max(float(at_s) - self._t0, 0.0))

    def __enter__(self) -> StallMeter:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def longest_gap(self) -> Gap | None:
        """The longest gap in one piece of the three measures, None when none was measured."""
        gaps = [g for g in (self.witness_gap, self.steal_gap, self.gc_gap) if g is not None]
        return max(gaps, key=lambda g: g.duration_s, default=None)

    def explaining_gap(self, explain_s: float = 0.0) -> Gap | None:
        """The longest gap when it is at least ``threshold_s`` and ``explain_s``, else None."""
        gap = self.longest_gap
        return gap if gap is not None and gap.duration_s >= max(self.threshold_s, explain_s) else None

    @property
    def stalled(self) -> bool:
        """True when a gap of at least ``threshold_s`` was measured."""
        return self.explaining_gap() is not None

    def describe(self) -> str:
        def ms(gap: Gap | None) -> str:
            return "unknown" if gap is None else f"{gap.duration_s * 1000:.0f} ms"

        collection = ("no full garbage collection" if self.gc_gap is None
                      else f"a full garbage collection of {ms(self.gc_gap)}")
        return (f"over {self.window_s:.1f} s the longest gaps in one piece were: a witness oversleep of "
                f"{ms(self.witness_gap)}, a CPU stolen for {ms(self.steal_gap)}, {collection}")

    def check_timing(self, what: str, value: float, *, below: float | None = None, at_most: float | None = None,
                     explain_s: float = 0.0, detail: object = None) -> None:
        """Check one measured timing number (a tracking error in m, an interval in s, a count
        of overruns) against its bound: ``value < below`` or ``value <= at_most``.

        ``explain_s`` is the shortest wall-clock gap that could cause a miss (see the module
        docstring). A miss raises :class:`MachineStalled` when the meter measured a gap of at
        least ``max(threshold_s, explain_s)`` in one piece, else :class:`TimingMiss`. Takes
        numbers only: an outcome or a mode change is a plain ``assert`` outside the meter."""
        if not self._stopped:
            raise RuntimeError(f"check_timing({what!r}) needs a stopped meter: stop it when the flight ends")
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise TypeError(f"check_timing({what!r}) checks a measured number, got {type(value).__name__} "
                            f"{value!r}: check outcomes and mode changes with a plain assert")
        if below is not None and at_most is not None:
            raise TypeError(f"check_timing({what!r}) takes one of below= and at_most=, not both")
        if not (explain_s >= 0 and math.isfinite(explain_s)):
            raise ValueError(f"check_timing({what!r}): explain_s must be a non-negative number of seconds, "
                             f"got {explain_s}")
        if below is not None:
            passed, bound = value < below, f"below {below:g}"
        elif at_most is not None:
            passed, bound = value <= at_most, f"at most {at_most:g}"
        else:
            raise TypeError(f"check_timing({what!r}) needs a bound: below= or at_most=")
        if passed:
            return
        miss = f"{what} {value:g}, bound {bound}" + ("" if detail is None else f" ({detail})")
        needs_s = max(self.threshold_s, explain_s)
        gap = self.explaining_gap(explain_s)
        if gap is not None:
            raise MachineStalled(f"{miss}: the machine stalled: {gap.describe()}; a miss like this needs "
                                 f"{needs_s * 1000:.0f} ms", gap)
        longest = self.longest_gap
        raise TimingMiss(f"{miss}; no gap in one piece explains it (it needs {needs_s * 1000:.0f} ms; "
                         f"{'none measured' if longest is None else 'the longest: ' + longest.describe()})")
