"""Audit rows for what a signed vehicle link refuses (docs/api.md#get-apiv1audit).

A signed link counts the packets it refuses by reason (:class:`gcs.link.signing.SigningCounters`):
``unsigned_rejected``, ``bad_signature``, ``replay``, ``stale_timestamp``. The vehicle process
sends its counters with every status snapshot; :class:`RefusalAudit`, in the service process,
turns their rises into rows of ``audit``: one row for a kind as soon as its counter first rises,
then at most one row per kind and vehicle every ``period_s`` with the count since the last row,
so a flood of forged packets costs a row a minute, not a row a packet. What is still pending
when the service stops is written then; a kill -9 loses at most one period of it per kind.

A row: ``method`` ``MAVLINK``, ``route`` ``vehicles/{vehicle_id}/link`` (not an HTTP route),
``path`` the link (its connection string), ``status`` 403, no credential, ``targets``
``{"vehicle_id", "refused": the kind, "count": refused since the last row of that kind,
"total": the link's counter}``. Rows go through ``write`` (the fleet's writer thread commits
each one on its own), never through the thread that read the status.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from gcs.db.models import utcnow

REFUSAL_KINDS = ("unsigned_rejected", "bad_signature", "replay", "stale_timestamp")
METHOD = "MAVLINK"
ROUTE = "vehicles/{vehicle_id}/link"
STATUS = 403


@dataclass
class _Kind:
    seen: int = 0  # the counter in the last snapshot of the current vehicle process
    pending: int = 0  # refused since the last row
    last_row_s: float | None = None  # monotonic time of the last row (None: none yet)


class RefusalAudit:
    """Per vehicle and kind: the last counter seen, what is pending and when the last row was written; thread-safe."""

    def __init__(self, write: Callable[[dict[str, Any]], None], *, period_s: float,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not period_s > 0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        self._write = write
        self._period_s = float(period_s)
        self._clock = clock
        self._lock = threading.Lock()
        self._kinds: dict[tuple[int, str], _Kind] = {}
        self._links: dict[int, str] = {}

    def observe(self, vehicle_id: int, link: str | None, counters: Mapping[str, Any] | None) -> None:
        """One status snapshot's counters (None: the link is not signed); writes the rows now due."""
        if not counters:
            return
        now = self._clock()
        rows = []
        with self._lock:
            if link:
                self._links[vehicle_id] = link
            for kind in REFUSAL_KINDS:
                value = int(counters.get(kind) or 0)
                entry = self._kinds.setdefault((vehicle_id, kind), _Kind())
                # a counter below the last one seen: a new vehicle process, counting from zero
                entry.pending += value - entry.seen if value >= entry.seen else value
                entry.seen = value
                if entry.pending > 0 and (entry.last_row_s is None or now - entry.last_row_s >= self._period_s):
                    rows.append(self._row(vehicle_id, kind, entry, now))
        for row in rows:
            self._write(row)

    def restarted(self, vehicle_id: int) -> None:
        """The vehicle's process is gone: the next one counts from zero (what is pending stays)."""
        with self._lock:
            for (vid, _kind), entry in self._kinds.items():
                if vid == vehicle_id:
                    entry.seen = 0

    def flush(self, vehicle_id: int | None = None) -> None:
        """Write every pending count now (of ``vehicle_id``, or of all), whatever the period."""
        now = self._clock()
        with self._lock:
            rows = [self._row(vid, kind, entry, now) for (vid, kind), entry in self._kinds.items()
                    if entry.pending > 0 and (vehicle_id is None or vid == vehicle_id)]
        for row in rows:
            self._write(row)

    def _row(self, vehicle_id: int, kind: str, entry: _Kind, now: float) -> dict[str, Any]:
        count, entry.pending, entry.last_row_s = entry.pending, 0, now
        return {"at": utcnow(), "credential_id": None, "credential_name": None, "method": METHOD,
                "route": ROUTE, "path": self._links.get(vehicle_id, f"vehicle {vehicle_id}")[:500],
                "targets": {"vehicle_id": vehicle_id, "refused": kind, "count": count, "total": entry.seen},
                "status": STATUS}
