"""tests/stall_reruns.py: a rerun is only for a measured machine stall, and each is reported.

Each case runs a small suite in a pytest of its own (pytester) with the plugin loaded.
The "racy" test fails on its first attempt and passes on the next, as a race does that
loses one run in a few: it must fail the run unless a measured gap explains its miss."""

from __future__ import annotations

import pytest

from tests.stall_reruns import REPORT_ENV

RACY = '''
import pytest
from pathlib import Path
from sitl_fixtures.stalls import Gap, StallMeter

ATTEMPTS = Path(__file__).with_name("attempts")


def first_attempt():
    n = int(ATTEMPTS.read_text()) if ATTEMPTS.exists() else 0
    ATTEMPTS.write_text(str(n + 1))
    return n == 0


class Quiet:  # a witness that saw no gap
    def start(self):
        pass

    def stop(self):
        return {"oversleep_s": 0.001, "oversleep_at_s": None, "steal_s": 0.01, "steal_at_s": None}


class Stalled(Quiet):  # a witness held up 150 ms
    def stop(self):
        return {"oversleep_s": 0.15, "oversleep_at_s": None, "steal_s": 0.01, "steal_at_s": None}


{body}
'''

OUTCOME_RACE = '''
@pytest.mark.flaky(reruns=2, only_rerun=["MachineStalled"])
def test_racy_outcome():
    with StallMeter(witness=Stalled) as meter:
        outcome = "mode_changed" if first_attempt() else "completed"
    assert outcome == "completed"  # outside the meter: a stall does not excuse it
    meter.check_timing("tracking p95 (m)", 0.5, below=2.0)
'''

TIMING_RACE_NO_STALL = '''
@pytest.mark.flaky(reruns=2, only_rerun=["MachineStalled"])
def test_racy_timing():
    with StallMeter(witness=Quiet) as meter:
        p95 = 7.0 if first_attempt() else 0.5
    meter.check_timing("tracking p95 (m)", p95, below=2.0)
'''

TIMING_MISS_IN_A_STALL = '''
@pytest.mark.flaky(reruns=2, only_rerun=["MachineStalled"])
def test_stalled_timing():
    witness = Stalled if first_attempt() else Quiet
    with StallMeter(witness=witness) as meter:
        p95 = 7.0 if witness is Stalled else 0.5
    meter.check_timing("tracking p95 (m)", p95, below=2.0)
'''

PLAIN_RACE = '''
def test_racy_plain():
    assert not first_attempt()
'''


@pytest.fixture
def run(pytester, monkeypatch, tmp_path):
    report = tmp_path / "reruns.txt"
    monkeypatch.setenv(REPORT_ENV, str(report))

    def run(body: str, *args: str):
        pytester.makepyfile(test_racy=RACY.replace("{body}", body))
        result = pytester.runpytest_inprocess("-p", "tests.stall_reruns", "-p", "no:cacheprovider", *args)
        return result, report.read_text() if report.exists() else None

    return run


def test_an_outcome_that_fails_once_fails_the_run_though_the_machine_stalled(run):
    result, report = run(OUTCOME_RACE)
    result.assert_outcomes(failed=1)
    assert report == ""  # the plugin ran and saw no rerun


def test_a_timing_miss_with_no_stall_fails_at_once(run):
    result, report = run(TIMING_RACE_NO_STALL)
    result.assert_outcomes(failed=1)
    result.stdout.fnmatch_lines(["*TimingMiss: tracking p95 (m) 7, bound below 2; no gap in one piece explains it*"])
    assert report == ""


def test_a_timing_miss_in_a_measured_stall_is_rerun_and_reported(run):
    result, report = run(TIMING_MISS_IN_A_STALL)
    assert result.parseoutcomes() == {"passed": 1, "rerun": 1}
    assert result.ret == 0
    line = ("RERUN test_racy.py::test_stalled_timing attempt 1: stall: a witness process overslept 150 ms "
            "in one piece")
    result.stdout.fnmatch_lines(["*reruns: 1, 0 without a stall*", line])
    assert report == line + "\n"


def test_a_rerun_without_a_stall_fails_the_run_though_the_test_then_passed(run):
    result, report = run(PLAIN_RACE, "--reruns", "2")  # someone reruns the whole suite
    assert result.parseoutcomes() == {"passed": 1, "rerun": 1}
    assert result.ret == pytest.ExitCode.TESTS_FAILED
    line = "RERUN test_racy.py::test_racy_plain attempt 1: NO STALL: assert not True"
    result.stdout.fnmatch_lines(["*reruns: 1, 1 without a stall*", line + "*",
                                 "a rerun without a measured stall fails the run*"])
    assert report.startswith(line)


@pytest.mark.parametrize("marker", ["flaky(reruns=2)", 'flaky(reruns=2, only_rerun=["AssertionError"])',
                                    'flaky(reruns=2, only_rerun=["MachineStalled", "Timeout"])'])
def test_a_flaky_marker_for_anything_but_a_stall_is_refused(run, marker):
    result, _ = run(f"@pytest.mark.{marker}\n" + PLAIN_RACE)
    assert result.ret == pytest.ExitCode.USAGE_ERROR
    result.stderr.fnmatch_lines(["*reruns are for a measured machine stall only*test_racy.py::test_racy_plain*"])
