"""Where the suite's time goes, and the order its groups start in.

- With ``GCS_CPU_REPORT=path`` set, each test appends one line
  ``<cpu s>\\t<wall s>\\t<xdist group>\\t<nodeid>\\t<end, Unix s>\\t<xdist worker>`` to that file: CPU of
  this process and of the children it waited for, over setup, call and teardown; when the test ended and
  on which worker, for a timeline of the run (how long each worker sat idle at the end). `make test` is
  CPU-bound on two cores, so CPU, not wall time on a busy machine, says which tests to make cheaper.
- ``python -m tests.cpu_meter REPORT`` writes each test's wall seconds into ``tests/durations.json``.
  The suite's conftest starts the longest groups first (xdist runs with ``--no-loadscope-reorder``):
  longest-first keeps a long group from starting last and leaving the other workers idle while it
  finishes. A group's length is the sum over the tests of it that this run selected, so `make test`
  orders its groups by their default-suite tests and `make test-slow` by their slow ones (one
  vehicle's flight group holds both: 37 s of default tests, 280 s in all). The file only orders
  the groups; a stale or missing entry costs time, never a result.
"""

from __future__ import annotations

import json
import os
import resource
import sys
import time
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path

import pytest

DURATIONS = Path(__file__).resolve().parent / "durations.json"
DEFAULT_TEST_S = 1.0  # a test of a group the file does not know


def _cpu_s() -> float:
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def group_of(item: pytest.Item) -> str:
    mark = item.get_closest_marker("xdist_group")
    if mark is None:
        return item.nodeid
    return str(mark.args[0] if mark.args else mark.kwargs.get("name", item.nodeid))


def longest_groups_first(items: list[pytest.Item]) -> None:
    """Reorder ``items`` in place: groups by the measured duration of their tests among ``items``, longest
    first (stable within a group). A group none of whose tests the file knows takes the file's entry for the
    group, where it has one."""
    known: dict[str, float] = json.loads(DURATIONS.read_text()) if DURATIONS.exists() else {}
    tests: dict[str, list[float | None]] = defaultdict(list)
    for item in items:
        tests[group_of(item)].append(known.get(item.nodeid))
    estimate = {g: (sum(DEFAULT_TEST_S if s is None else s for s in seconds)
                    if any(s is not None for s in seconds) else known.get(g, DEFAULT_TEST_S * len(seconds)))
                for g, seconds in tests.items()}
    items.sort(key=lambda item: -estimate[group_of(item)])


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Iterator[None]:
    path = os.environ.get("GCS_CPU_REPORT")
    if not path:
        yield
        return
    cpu0, wall0 = _cpu_s(), time.monotonic()
    yield
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    line = (f"{_cpu_s() - cpu0:.3f}\t{time.monotonic() - wall0:.3f}\t{group_of(item)}\t{item.nodeid}\t"
            f"{time.time():.3f}\t{worker}\n")
    with open(path, "a") as fh:  # one short O_APPEND write per test: whole lines from every worker
        fh.write(line)


def write_durations(*reports: Path) -> dict[str, float]:
    """Each test's wall seconds in ``reports`` into :data:`DURATIONS` (rounded to 0.01 s; a test run twice, a
    rerun, keeps its last). The tests the reports do not hold keep their entries: a run of `make test` leaves
    the slow tests'."""
    wall: dict[str, float] = {}
    for report in reports:
        for line in report.read_text().splitlines():
            fields = line.split("\t")
            if len(fields) >= 4:
                wall[fields[3]] = round(float(fields[1]), 2)
    known: dict[str, float] = json.loads(DURATIONS.read_text()) if DURATIONS.exists() else {}
    merged = {**{k: v for k, v in known.items() if "::" in k}, **wall}
    table = dict(sorted(merged.items()))
    DURATIONS.write_text(json.dumps(table, indent=0) + "\n")
    return table


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit("usage: python -m tests.cpu_meter REPORT.tsv [REPORT.tsv ...]  (GCS_CPU_REPORTs of quiet runs of the suites)")
    tests = write_durations(*(Path(a) for a in sys.argv[1:]))
    print(f"{DURATIONS}: {len(tests)} tests, {sum(tests.values()):.0f} s in all")
