"""Where the suite's time goes, and the order its groups start in.

- With ``GCS_CPU_REPORT=path`` set, each test appends one line
  ``<cpu s>\\t<wall s>\\t<xdist group>\\t<nodeid>`` to that file: CPU of this process and of the
  children it waited for, over setup, call and teardown. `make test` is CPU-bound on two
  cores, so CPU, not wall time on a busy machine, says which tests to make cheaper.
- ``python -m tests.cpu_meter REPORT`` sums the wall seconds per xdist group into
  ``tests/durations.json``. The suite's conftest starts the longest groups first (xdist runs
  with ``--no-loadscope-reorder``): longest-first keeps a long group from starting last and
  leaving the other workers idle while it finishes. The file only orders the groups; a stale or
  missing entry costs time, never a result.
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
    """Reorder ``items`` in place: groups by their measured duration, longest first (stable within a group)."""
    known: dict[str, float] = json.loads(DURATIONS.read_text()) if DURATIONS.exists() else {}
    counts: dict[str, int] = defaultdict(int)
    for item in items:
        counts[group_of(item)] += 1
    estimate = {g: known.get(g, DEFAULT_TEST_S * n) for g, n in counts.items()}
    items.sort(key=lambda item: -estimate[group_of(item)])


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Iterator[None]:
    path = os.environ.get("GCS_CPU_REPORT")
    if not path:
        yield
        return
    cpu0, wall0 = _cpu_s(), time.monotonic()
    yield
    line = f"{_cpu_s() - cpu0:.3f}\t{time.monotonic() - wall0:.3f}\t{group_of(item)}\t{item.nodeid}\n"
    with open(path, "a") as fh:  # one short O_APPEND write per test: whole lines from every worker
        fh.write(line)


def write_durations(report: Path) -> dict[str, float]:
    """Sum a report's wall seconds per group into :data:`DURATIONS` (rounded to 0.1 s). The groups
    the report does not hold keep their entries: a run of `make test` leaves the slow groups'."""
    wall: dict[str, float] = defaultdict(float)
    for line in report.read_text().splitlines():
        fields = line.split("\t")
        if len(fields) == 4:
            wall[fields[2]] += float(fields[1])
    known: dict[str, float] = json.loads(DURATIONS.read_text()) if DURATIONS.exists() else {}
    merged = {**known, **{g: round(s, 1) for g, s in wall.items()}}
    table = dict(sorted(merged.items(), key=lambda kv: -kv[1]))
    DURATIONS.write_text(json.dumps(table, indent=1) + "\n")
    return table


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python -m tests.cpu_meter REPORT.tsv  (a GCS_CPU_REPORT of a quiet run of the suite)")
    groups = write_durations(Path(sys.argv[1]))
    print(f"{DURATIONS}: {len(groups)} groups, {sum(groups.values()):.0f} s in all")
