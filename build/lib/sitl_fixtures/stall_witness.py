"""The stall witness: a process that watches the machine for gaps in one piece.

Run by :class:`sitl_fixtures.stalls.ProcessWitness` as a script, by path (it imports
nothing of the package, so it starts in a few milliseconds), and imported by the
meter and its tests for :func:`watch`, which takes its clock, its wait and its
``/proc/stat`` reader as arguments so a test can replay a synthetic machine exactly.

It measures two gaps, each in one piece:

- **oversleep**: it waits 1 ms at a time; the largest excess of one wait over 1 ms is
  the longest the machine kept it from running;
- **steal**: every ``STEAL_SAMPLE_S`` it reads each CPU's steal ticks from
  ``/proc/stat`` (10 ms ticks, USER_HZ 100) and keeps the longest *piece*: a run of
  consecutive sampling intervals in which one CPU was stolen for at least half the
  interval, plus the steal of the interval on either side of the run (where the piece
  began and ended). An interval stolen for less than half stands alone as a piece of
  its own steal. Ordinary steal (a tick now and then) is therefore a piece of 10 ms,
  however long the window; a 150 ms theft of a CPU is a piece of 150 ms whether the
  witness ran on that CPU (one long interval) or on another (several short ones).

Protocol on stdin/stdout: it prints ``ready`` once its clock runs, watches until stdin
has something to read (or closes), then prints one JSON line (:func:`watch`'s result).
"""

from __future__ import annotations

import json
import os
import select
import sys
import time
from collections.abc import Callable

TICK_S = 0.01  # USER_HZ 100: /proc/stat counts in 10 ms ticks on every Linux we run
SLEEP_S = 0.001
STEAL_SAMPLE_S = 0.05
_STEAL_FIELD = 8  # "cpuN user nice system idle iowait irq softirq steal ..."


def parse_steal(text: str) -> tuple[int, ...] | None:
    """Steal ticks of each CPU from the text of ``/proc/stat``: one per ``cpuN`` line, or
    the all-CPU ``cpu`` line alone where there are no per-CPU lines; None without either."""
    total: tuple[int, ...] | None = None
    per_cpu: list[int] = []
    for line in text.splitlines():
        fields = line.split()
        if not fields or not fields[0].startswith("cpu") or len(fields) <= _STEAL_FIELD:
            continue
        if fields[0] == "cpu":
            total = (int(fields[_STEAL_FIELD]),)
        elif fields[0][3:].isascii() and fields[0][3:].isdigit():
            per_cpu.append(int(fields[_STEAL_FIELD]))
    return tuple(per_cpu) if per_cpu else total


def read_proc_stat() -> str | None:
    """The text of ``/proc/stat``, or None where there is none (not Linux)."""
    try:
        with open("/proc/stat") as f:
            return f.read()
    except OSError:
        return None


class StealPieces:
    """The longest steal piece of one CPU over a run of samples (the rule in the module
    docstring), fed one ``(time_s, ticks per CPU)`` sample at a time."""

    def __init__(self) -> None:
        self.longest_s = 0.0
        self.longest_at_s: float | None = None  # when the piece began: the sample before it
        self._last: tuple[float, tuple[int, ...]] | None = None
        self._before: list[float] = []  # per CPU: steal of the interval before its current run
        self._run: list[float] = []  # per CPU: steal of its current run of mostly-stolen intervals
        self._run_at: list[float] = []
        self._before_at: list[float] = []

    def add(self, time_s: float, ticks: tuple[int, ...]) -> None:
        last, self._last = self._last, (time_s, ticks)
        if last is None or len(last[1]) != len(ticks):  # the first sample, or CPUs came or went
            self._before, self._run = [0.0] * len(ticks), [0.0] * len(ticks)
            self._run_at, self._before_at = [time_s] * len(ticks), [time_s] * len(ticks)
            return
        t0, ticks0 = last
        interval_s = time_s - t0
        for cpu, (a, b) in enumerate(zip(ticks0, ticks, strict=True)):
            stolen_s = (b - a) * TICK_S
            if stolen_s > 0 and stolen_s >= 0.5 * interval_s:  # stolen most of the interval: a run
                if self._run[cpu] == 0.0:  # the piece began in the interval before, if it lost any
                    self._run_at[cpu] = self._before_at[cpu] if self._before[cpu] else t0
                self._run[cpu] += stolen_s
                self._keep(self._before[cpu] + self._run[cpu], self._run_at[cpu])
                continue
            if self._run[cpu]:  # the run ended inside this interval
                self._keep(self._before[cpu] + self._run[cpu] + stolen_s, self._run_at[cpu])
            else:  # an interval on its own
                self._keep(stolen_s, t0)
            self._before[cpu], self._before_at[cpu], self._run[cpu] = stolen_s, t0, 0.0

    def _keep(self, piece_s: float, at_s: float) -> None:
        if piece_s > self.longest_s:
            self.longest_s, self.longest_at_s = piece_s, at_s


def watch(stop_requested: Callable[[float], bool], *, clock: Callable[[], float] = time.monotonic,
          read_stat: Callable[[], str | None] = read_proc_stat, started: Callable[[], None] | None = None,
          sleep_s: float = SLEEP_S, sample_s: float = STEAL_SAMPLE_S) -> dict[str, float | int | None]:
    """Watch until ``stop_requested(timeout_s)`` (which waits up to ``timeout_s``) says so;
    ``started()`` is called once the clock runs, so a gap from then on is measured.

    Returns ``oversleep_s`` and ``oversleep_at_s`` (the largest single oversleep of a
    ``sleep_s`` wait and the ``clock`` time it began), ``steal_s`` and ``steal_at_s`` (the
    longest steal piece of one CPU, None where ``read_stat`` finds no steal counters), and
    how many ``samples`` of steal it took."""
    pieces = StealPieces()
    samples = 0

    def sample(now: float) -> None:
        nonlocal samples
        text = read_stat()
        ticks = parse_steal(text) if text is not None else None
        if ticks is not None:
            pieces.add(now, ticks)
            samples += 1

    oversleep_s, oversleep_at_s = 0.0, None
    last = clock()
    sample(last)
    next_sample = last + sample_s
    if started is not None:
        started()
    while True:
        done = stop_requested(sleep_s)
        now = clock()
        if now - last - sleep_s > oversleep_s:
            oversleep_s, oversleep_at_s = now - last - sleep_s, last
        last = now
        if now >= next_sample or done:
            sample(now)
            next_sample = now + sample_s
        if done:
            break
    return {"oversleep_s": oversleep_s, "oversleep_at_s": oversleep_at_s,
            "steal_s": pieces.longest_s if samples else None,
            "steal_at_s": pieces.longest_at_s if samples else None, "samples": samples}


def _stdin_ready(timeout_s: float) -> bool:
    readable, _, _ = select.select([sys.stdin], [], [], timeout_s)
    return bool(readable)


def main() -> None:
    try:
        os.nice(-10)  # raised priority where allowed, so load of our own does not delay it
    except OSError:
        pass
    print(json.dumps(watch(_stdin_ready, started=lambda: print("ready", flush=True))), flush=True)


if __name__ == "__main__":
    main()
