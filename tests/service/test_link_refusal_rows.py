"""The rows :class:`~gcs.api.fleet.refusals.RefusalAudit` makes of a signed link's refusal counters,
on a clock the test moves: a kind's first rise is a row at once, later rises wait for the period
and come as one row with the count since the last, a vehicle process that restarts counting from
zero loses nothing, and what is pending when the service stops is written then. The service
writing them as audit rows, in both signing flavours and through a kill -9, is
tests/service/test_vehicle_signing.py."""

from __future__ import annotations

from typing import Any

import pytest

from gcs.api.fleet.refusals import RefusalAudit

PERIOD_S = 60.0
LINK = "udpin:127.0.0.1:14550"


class Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def counters(**refused: int) -> dict[str, int]:
    return {"signed_accepted": 40, "unsigned_allowed": 2, "unsigned_rejected": 0, "bad_signature": 0,
            "replay": 0, "stale_timestamp": 0, **refused}


@pytest.fixture
def audit() -> tuple[RefusalAudit, list[dict[str, Any]], Clock]:
    rows: list[dict[str, Any]] = []
    clock = Clock()
    return RefusalAudit(rows.append, period_s=PERIOD_S, clock=clock), rows, clock


def brief(rows: list[dict[str, Any]]) -> list[tuple[int, str, int, int]]:
    return [(r["targets"]["vehicle_id"], r["targets"]["refused"], r["targets"]["count"], r["targets"]["total"])
            for r in rows]


def test_a_first_refusal_is_a_row_at_once_and_a_flood_a_row_a_period(audit):
    observer, rows, clock = audit
    observer.observe(3, LINK, counters())
    assert rows == []  # nothing refused, nothing written
    observer.observe(3, LINK, counters(bad_signature=2))
    assert brief(rows) == [(3, "bad_signature", 2, 2)]
    assert (rows[0]["method"], rows[0]["route"], rows[0]["path"], rows[0]["status"], rows[0]["credential_id"]) == (
        "MAVLINK", "vehicles/{vehicle_id}/link", LINK, 403, None)
    for n in range(3, 401):  # a flood, one snapshot every 1/8 s, all within the period
        clock.t += 0.125
        observer.observe(3, LINK, counters(bad_signature=n))
    assert len(rows) == 1
    clock.t = 1000.0 + PERIOD_S
    observer.observe(3, LINK, counters(bad_signature=400))
    assert brief(rows)[1:] == [(3, "bad_signature", 398, 400)]  # the one row of the period
    observer.observe(3, LINK, counters(bad_signature=400, replay=1))  # another kind: its own first row
    assert brief(rows)[2:] == [(3, "replay", 1, 1)]
    observer.observe(3, LINK, counters(bad_signature=999, replay=1))
    clock.t += PERIOD_S - 0.125
    observer.observe(3, LINK, counters(bad_signature=999, replay=1))
    assert len(rows) == 3  # not yet
    clock.t += 0.125
    observer.observe(3, LINK, counters(bad_signature=999, replay=1))
    assert brief(rows)[3:] == [(3, "bad_signature", 599, 999)]
    assert sum(c for _, kind, c, _ in brief(rows) if kind == "bad_signature") == 999


def test_vehicles_are_counted_apart_and_an_unsigned_link_makes_no_rows(audit):
    observer, rows, _clock = audit
    observer.observe(1, LINK, None)
    observer.observe(1, LINK, counters(unsigned_rejected=4))
    observer.observe(2, "udpout:127.0.0.1:5501", counters(unsigned_rejected=1, stale_timestamp=7))
    assert brief(rows) == [(1, "unsigned_rejected", 4, 4), (2, "unsigned_rejected", 1, 1), (2, "stale_timestamp", 7, 7)]
    assert rows[1]["path"] == "udpout:127.0.0.1:5501"


def test_a_restarted_vehicle_process_counting_from_zero_loses_nothing(audit):
    observer, rows, clock = audit
    observer.observe(1, LINK, counters(replay=5))
    observer.observe(1, LINK, counters(replay=9))  # 4 pending (within the period)
    observer.restarted(1)  # the process died; the new one counts from zero
    observer.observe(1, LINK, counters(replay=12))  # 12 of the new process, more than the old one's 9
    clock.t += PERIOD_S
    observer.observe(1, LINK, counters(replay=12))
    assert brief(rows) == [(1, "replay", 5, 5), (1, "replay", 16, 12)]
    observer.observe(1, LINK, counters(replay=3))  # a restart the observer was not told of: below the last
    clock.t += PERIOD_S
    observer.observe(1, LINK, counters(replay=3))
    assert brief(rows)[2:] == [(1, "replay", 3, 3)]


def test_what_is_pending_is_written_when_the_service_stops(audit):
    observer, rows, _clock = audit
    observer.observe(1, LINK, counters(bad_signature=1))
    observer.observe(1, LINK, counters(bad_signature=30))
    observer.observe(2, LINK, counters(unsigned_rejected=1))
    observer.observe(2, LINK, counters(unsigned_rejected=2))
    observer.flush(2)  # vehicle 2's link closed here (its lease moved)
    assert brief(rows)[2:] == [(2, "unsigned_rejected", 1, 2)]
    observer.flush()
    assert brief(rows)[3:] == [(1, "bad_signature", 29, 30)]
    observer.flush()
    assert len(rows) == 4  # nothing pending: nothing more


def test_a_period_that_is_not_positive_is_refused():
    with pytest.raises(ValueError, match="period_s must be > 0, got 0"):
        RefusalAudit(lambda row: None, period_s=0)
