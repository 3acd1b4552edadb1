"""The suite's start order: a group is as long as its tests that this run selected (tests/cpu_meter.py)."""

from __future__ import annotations

import json
from dataclasses import dataclass

import pytest

from tests import cpu_meter


@dataclass
class _Mark:
    args: tuple[str, ...]
    kwargs: dict[str, str]


@dataclass
class _Item:
    nodeid: str
    group: str | None = None

    def get_closest_marker(self, name: str) -> _Mark | None:
        assert name == "xdist_group"
        return None if self.group is None else _Mark((self.group,), {})


@pytest.fixture()
def durations(tmp_path, monkeypatch):
    path = tmp_path / "durations.json"
    monkeypatch.setattr(cpu_meter, "DURATIONS", path)
    return path


def test_a_group_is_as_long_as_its_selected_tests(durations) -> None:
    # a vehicle's flight group: one short default test and one long slow one
    durations.write_text(json.dumps({"t.py::fly_default": 30.0, "t.py::fly_slow": 300.0, "u.py::a": 60.0,
                                     "u.py::b": 60.0}))
    default = [_Item("t.py::fly_default", "flight"), _Item("u.py::a", "u"), _Item("u.py::b", "u")]
    cpu_meter.longest_groups_first(default)
    assert [i.nodeid for i in default] == ["u.py::a", "u.py::b", "t.py::fly_default"]
    slow = [_Item("u.py::a", "u"), _Item("t.py::fly_slow", "flight")]
    cpu_meter.longest_groups_first(slow)
    assert [i.nodeid for i in slow] == ["t.py::fly_slow", "u.py::a"]


def test_unknown_tests_count_a_second_and_a_known_group_entry_stands_in_for_unknown_tests(durations) -> None:
    durations.write_text(json.dumps({"old-group": 500.0, "v.py::x": 3.0}))
    items = [_Item("v.py::x", "v"), _Item("v.py::new", "v"), _Item("w.py::y"), _Item("o.py::z", "old-group")]
    cpu_meter.longest_groups_first(items)
    assert [i.nodeid for i in items] == ["o.py::z", "v.py::x", "v.py::new", "w.py::y"]  # 500, 3 + 1, 1


def test_durations_are_written_per_test_keeping_the_tests_a_report_does_not_hold(durations, tmp_path) -> None:
    durations.write_text(json.dumps({"slow.py::s": 120.0, "old-group": 9.0, "t.py::a": 1.0}))
    report = tmp_path / "report.tsv"
    report.write_text("0.5\t2.345\tg\tt.py::a\n0.1\t0.2\tt.py::b\tt.py::b\n0.6\t2.5\tg\tt.py::a\t1766620000.000\tgw1\n"
                      "not a line\n")  # the older four fields, and the six with when and where
    table = cpu_meter.write_durations(report)
    assert table == {"slow.py::s": 120.0, "t.py::a": 2.5, "t.py::b": 0.2}  # a rerun keeps its last; groups go
    assert json.loads(durations.read_text()) == table
