"""Live vehicle state across replicas: PostgreSQL ``NOTIFY`` on channel ``gcs_live``.

Every ``Settings.stream_interval_s`` each replica publishes, for every vehicle whose link
it holds, one notification: ``{"replica", "vehicle_id", "state", "flight"}`` (the cached
telemetry the vehicle views show, and the active flight's progress as the stream shows it).
Every replica listens on the channel and keeps the latest entry per vehicle; an entry older
than ``STALE_PERIODS`` intervals is dropped (its replica stopped publishing). So the
websocket clients of any replica see every vehicle and flight, and ``GET /vehicles/{id}``
and ``.../state`` answer on every replica. Two connections of their own (one listens, one
publishes), outside the pool. Nothing here is needed on SQLite (one process).
"""

from __future__ import annotations

import json
import logging
import threading
import time
from typing import TYPE_CHECKING, Any

from sqlalchemy.engine import make_url

if TYPE_CHECKING:
    from gcs.api.fleet import Fleet

log = logging.getLogger(__name__)

CHANNEL = "gcs_live"
STALE_PERIODS = 6
MAX_PAYLOAD = 7900  # PostgreSQL refuses a NOTIFY payload of 8000 bytes or more
_RETRY_S = 1.0


def conninfo(db_url: str) -> str:
    """A libpq connection string for psycopg from the service's SQLAlchemy URL."""
    return make_url(db_url).set(drivername="postgresql").render_as_string(hide_password=False)


class LiveRelay:
    """Publishes this replica's vehicles, keeps the other replicas' (thread-safe)."""

    def __init__(self, db_url: str, *, replica_id: str, fleet: Fleet, interval_s: float) -> None:
        self._conninfo = conninfo(db_url)
        self.replica_id = replica_id
        self._fleet = fleet
        self.interval_s = interval_s
        self._lock = threading.Lock()
        self._entries: dict[int, tuple[float, dict[str, Any]]] = {}
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.published = self.received = 0

    def start(self) -> None:
        for target, name in ((self._listen, "live-listen"), (self._publish, "live-publish")):
            thread = threading.Thread(target=target, name=name, daemon=True)
            thread.start()
            self._threads.append(thread)

    def stop(self) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=3.0)

    # what the fleet asks ------------------------------------------------------------------
    def _fresh(self) -> dict[int, dict[str, Any]]:
        limit = time.monotonic() - STALE_PERIODS * self.interval_s - 1.0
        local = set(self._fleet.vehicle_ids())
        with self._lock:
            return {vid: entry for vid, (at, entry) in self._entries.items() if at >= limit and vid not in local}

    def vehicle(self, vehicle_id: int) -> dict[str, Any] | None:
        return self._fresh().get(vehicle_id)

    def vehicle_ids(self) -> list[int]:
        return sorted(self._fresh())

    def flights(self) -> list[dict[str, Any]]:
        return [e["flight"] for e in self._fresh().values() if e["flight"] is not None]

    def forget(self, *, vehicle_id: int | None = None, replica: str | None = None) -> None:
        """Drop what was published of ``vehicle_id``, or by ``replica`` (it died, or its lease passed)."""
        with self._lock:
            for vid in [v for v, (_, e) in self._entries.items()
                        if v == vehicle_id or (replica is not None and e.get("replica") == replica)]:
                del self._entries[vid]

    # the threads ----------------------------------------------------------------------------
    def _listen(self) -> None:
        import psycopg

        while not self._stop.is_set():
            try:
                with psycopg.connect(self._conninfo, autocommit=True, connect_timeout=5) as conn:
                    conn.execute(f"LISTEN {CHANNEL}")
                    while not self._stop.is_set():
                        for note in conn.notifies(timeout=0.5):
                            self._take(note.payload)
            except Exception as exc:  # noqa: BLE001 - reconnect: the relay must outlive an outage
                log.warning("live relay: listening failed: %s; retrying", exc)
                self._stop.wait(_RETRY_S)

    def _take(self, payload: str) -> None:
        try:
            entry = json.loads(payload)
            vid = int(entry["vehicle_id"])
        except (ValueError, KeyError, TypeError):
            log.warning("live relay: ignored a malformed notification %r", payload[:200])
            return
        if entry.get("replica") == self.replica_id:
            return
        self.received += 1
        with self._lock:
            self._entries[vid] = (time.monotonic(), entry)

    def _publish(self) -> None:
        import psycopg

        while not self._stop.is_set():
            try:
                with psycopg.connect(self._conninfo, autocommit=True, connect_timeout=5) as conn:
                    while not self._stop.wait(self.interval_s):
                        for payload in self._payloads():
                            conn.execute("SELECT pg_notify(%s, %s)", (CHANNEL, payload))
                            self.published += 1
            except Exception as exc:  # noqa: BLE001 - reconnect: the relay must outlive an outage
                log.warning("live relay: publishing failed: %s; retrying", exc)
                self._stop.wait(_RETRY_S)

    def _payloads(self) -> list[str]:
        flights = {f["vehicle_id"]: f for f in self._fleet.snapshot(local_only=True)}
        out = []
        for vid in self._fleet.vehicle_ids():
            state = self._fleet.local_state(vid)
            if state is None:
                continue
            text = json.dumps({"replica": self.replica_id, "vehicle_id": vid, "state": state,
                               "flight": flights.get(vid)}, separators=(",", ":"), default=str)
            if len(text.encode()) > MAX_PAYLOAD:  # never in practice: a state is a few hundred bytes
                log.warning("live relay: vehicle %s's state is %d bytes, too large to publish", vid, len(text))
                continue
            out.append(text)
        return out
