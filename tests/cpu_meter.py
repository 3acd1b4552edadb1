"""Where the suite's CPU goes: with ``GCS_CPU_REPORT=path`` set, each test appends one line
``<cpu seconds>\t<wall seconds>\t<nodeid>`` to that file (this process and the children it
waited for, over setup, call and teardown). `make test` is CPU-bound on two cores, so this,
not wall time on a busy machine, says which tests to make cheaper."""

from __future__ import annotations

import os
import resource
import time
from collections.abc import Iterator

import pytest


def _cpu_s() -> float:
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Iterator[None]:
    path = os.environ.get("GCS_CPU_REPORT")
    if not path:
        yield
        return
    cpu0, wall0 = _cpu_s(), time.monotonic()
    yield
    line = f"{_cpu_s() - cpu0:.3f}\t{time.monotonic() - wall0:.3f}\t{item.nodeid}\n"
    with open(path, "a") as fh:  # one short O_APPEND write per test: whole lines from every worker
        fh.write(line)
