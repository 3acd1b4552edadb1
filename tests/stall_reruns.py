"""Reruns only for a measured machine stall, and every one reported (``tests.stall_reruns``,
loaded by tests/conftest.py).

pytest-rerunfailures reruns a test marked
``@pytest.mark.flaky(reruns=2, only_rerun=["MachineStalled"])`` when it fails with
:class:`sitl_fixtures.stalls.MachineStalled`: a timing bound missed while the StallMeter
measured a gap in one piece long enough to explain it. This plugin keeps it that way:

- at collection, a ``flaky`` marker that reruns on anything but ``MachineStalled`` is a
  usage error naming the test;
- every rerun is recorded with the gap that justified it (``MachineStalled.gap``), or as
  *without a stall* when the failure was anything else (a global ``--reruns``, another
  exception whose text happens to match the pattern);
- the terminal summary lists every rerun, and a rerun without a stall fails the session
  (exit status 1) even when the test passed on its next attempt;
- with ``$GCS_RERUN_REPORT`` set, each rerun is appended to that file as one line,
  ``RERUN <nodeid> attempt <n>: stall: <gap>`` or ``RERUN <nodeid> attempt <n>: NO STALL:
  <error>``; the file is created at the start of the session, so ``.ci/run`` can tell that
  the plugin ran.
"""

from __future__ import annotations

import os
from collections.abc import Generator
from dataclasses import dataclass
from pathlib import Path

import pytest

from sitl_fixtures.stalls import MachineStalled

REPORT_ENV = "GCS_RERUN_REPORT"
_STALL_PROPERTY = "machine_stall"
STALL_ONLY = "MachineStalled"


@dataclass(frozen=True)
class Rerun:
    nodeid: str
    attempt: int
    stall: str | None  # the gap that justified the rerun, None when there was none
    error: str

    def line(self) -> str:
        why = f"stall: {self.stall}" if self.stall is not None else f"NO STALL: {self.error}"
        return f"RERUN {self.nodeid} attempt {self.attempt}: {why}"


def _reruns_only_on_a_stall(marker: pytest.Mark) -> bool:
    only = marker.kwargs.get("only_rerun")
    patterns = [only] if isinstance(only, (str, type)) else list(only or [])
    return bool(patterns) and all(p == STALL_ONLY or p is MachineStalled for p in patterns) \
        and "rerun_except" not in marker.kwargs


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    bad = [item.nodeid for item in items if any(not _reruns_only_on_a_stall(m) for m in item.iter_markers("flaky"))]
    if bad:
        raise pytest.UsageError(
            "reruns are for a measured machine stall only: mark a timing-bound test "
            f'@pytest.mark.flaky(reruns=2, only_rerun=["{STALL_ONLY}"]) and nothing else; not so: ' + ", ".join(bad))


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Generator[None, pytest.TestReport,
                                                                                          pytest.TestReport]:
    """Carry the gap of a MachineStalled on the report (where the test ran: an xdist worker too)."""
    report = yield
    exc = call.excinfo.value if call.excinfo is not None else None
    if report.failed and isinstance(exc, MachineStalled) and exc.gap is not None:
        report.user_properties.append((_STALL_PROPERTY, exc.gap.describe()))
    return report


class RerunGuard:
    """Records each rerun as it is reported, summarises them, fails the session on one without a stall."""

    def __init__(self, report_path: Path | None) -> None:
        self.report_path = report_path
        self.reruns: list[Rerun] = []
        if report_path is not None:
            report_path.parent.mkdir(parents=True, exist_ok=True)
            report_path.touch()

    def pytest_runtest_logreport(self, report: pytest.TestReport) -> None:
        if report.outcome != "rerun":
            return
        stall = dict(report.user_properties).get(_STALL_PROPERTY)
        crash = getattr(report.longrepr, "reprcrash", None)
        error = (crash.message if crash is not None else str(report.longrepr)).strip().splitlines() or ["?"]
        rerun = Rerun(report.nodeid, int(getattr(report, "rerun", 0)) + 1,
                      None if stall is None else str(stall), error[0])
        self.reruns.append(rerun)
        if self.report_path is not None:
            with self.report_path.open("a") as f:
                f.write(rerun.line() + "\n")

    @property
    def unjustified(self) -> list[Rerun]:
        return [r for r in self.reruns if r.stall is None]

    def pytest_terminal_summary(self, terminalreporter: pytest.TerminalReporter) -> None:
        if not self.reruns:
            return
        terminalreporter.write_sep("=", f"reruns: {len(self.reruns)}, {len(self.unjustified)} without a stall")
        for rerun in self.reruns:
            terminalreporter.write_line(rerun.line(), red=rerun.stall is None, yellow=rerun.stall is not None)
        if self.unjustified:
            terminalreporter.write_line("a rerun without a measured stall fails the run: the failure was the "
                                        "code's, or something reran it that is not a stall", red=True, bold=True)

    @pytest.hookimpl(trylast=True)
    def pytest_sessionfinish(self, session: pytest.Session) -> None:
        if self.unjustified and session.exitstatus == pytest.ExitCode.OK:
            session.exitstatus = pytest.ExitCode.TESTS_FAILED


def pytest_configure(config: pytest.Config) -> None:
    if hasattr(config, "workerinput"):  # an xdist worker: its reports reach the controller, which checks them
        return
    path = os.environ.get(REPORT_ENV)
    config.pluginmanager.register(RerunGuard(Path(path) if path else None), "stall_reruns_guard")
