"""Flight rows written by one thread in the service process, never on a flight's path.

The vehicle processes report progress several times a second; :class:`FlightWriter`
keeps only the latest progress per flight and writes it at most every ``PROGRESS_PERIOD_S``.
Final results, link-loss failures, the replans of adaptive flights and the audit rows of
what signed links refuse (:mod:`.refusals`) are written in the order they arrive, each
committed on its own. A failed write
is logged and retried (progress next period, results up to ``RETRIES`` times), so a slow or
locked database delays only the rows, never a setpoint.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from typing import Any

from sqlalchemy import update
from sqlalchemy.orm import Session, sessionmaker

from gcs.db.engine import ACTIVE_FLIGHT_STATES
from gcs.db.models import AuditEntry, Flight, Job, Replan, utcnow

log = logging.getLogger(__name__)

PROGRESS_PERIOD_S = 0.5
RETRIES = 20


class FlightWriter:
    """The database writer thread of the fleet."""

    def __init__(self, sessions: sessionmaker[Session]) -> None:
        self._sessions = sessions
        self._queue: queue.Queue[tuple[str, int, Any, int]] = queue.Queue()
        self._progress: dict[int, dict[str, Any]] = {}
        self._written: dict[int, dict[str, Any]] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="flight-writer", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self, *, timeout_s: float = 5.0) -> None:
        """Write what is queued, then stop."""
        self._stop.set()
        self._thread.join(timeout=timeout_s)

    def progress(self, flight_id: int, progress: dict[str, Any]) -> None:
        with self._lock:
            self._progress[flight_id] = progress

    def finish(self, flight_id: int, result: dict[str, Any]) -> None:
        """The flight's final status, message, progress and report."""
        self._queue.put(("finish", flight_id, result, 0))

    def fail(self, flight_id: int, message: str) -> None:
        """Mark a still active flight ``failed`` now (its final report may follow)."""
        self._queue.put(("fail", flight_id, message, 0))

    def note(self, flight_id: int, text: str) -> None:
        """Append ``text`` to the flight's message, after whatever was queued before (its final status)."""
        self._queue.put(("note", flight_id, text, 0))

    def replan(self, flight_id: int, record: dict[str, Any]) -> None:
        """One replan of an adaptive flight (a row of ``replans``), in the order they come."""
        self._queue.put(("replan", flight_id, record, 0))

    def audit(self, row: dict[str, Any]) -> None:
        """One row of ``audit`` (the columns of :class:`~gcs.db.models.AuditEntry` as a dict)."""
        self._queue.put(("audit", 0, row, 0))

    def job_message(self, job_id: int, message: str) -> None:
        self._queue.put(("job", job_id, message, 0))

    def _run(self) -> None:
        last = 0.0
        while True:
            try:
                item = self._queue.get(timeout=0.05)
            except queue.Empty:
                item = None
            if item is not None:
                self._write(item)
                self._queue.task_done()
            now = time.monotonic()
            if now - last >= PROGRESS_PERIOD_S:
                last = now
                self._write_progress()
            if self._stop.is_set() and self._queue.empty():
                return

    def _write(self, item: tuple[str, int, Any, int]) -> None:
        kind, key, value, tries = item
        try:
            if kind == "finish":
                self._write_finish(key, value)
            elif kind == "fail":
                self._write_fail(key, value)
            elif kind == "note":
                with self._sessions.begin() as session:
                    row = session.get(Flight, key)
                    if row is not None:
                        row.message = f"{row.message}; {value}"
                        row.updated_at = utcnow()
            elif kind == "replan":
                with self._sessions.begin() as session:
                    session.add(Replan(flight_id=key, seq=int(value["seq"]), reason=str(value["reason"]),
                                       accepted=bool(value["accepted"]), join_time_s=value.get("join_time_s"),
                                       record=value))
            elif kind == "audit":
                with self._sessions.begin() as session:
                    session.add(AuditEntry(**value))
            else:
                with self._sessions.begin() as session:
                    session.execute(update(Job).where(Job.id == key).values(message=value))
        except Exception:
            log.exception("writing %s of %s failed (try %d)", kind, key, tries + 1)
            if tries + 1 < RETRIES and not self._stop.is_set():
                time.sleep(0.2)
                self._queue.put((kind, key, value, tries + 1))

    def _write_finish(self, flight_id: int, result: dict[str, Any]) -> None:
        with self._lock:
            self._progress.pop(flight_id, None)
            self._written.pop(flight_id, None)
        with self._sessions.begin() as session:
            row = session.get(Flight, flight_id)
            if row is not None:
                row.status = result["status"]
                row.message = result["message"]
                row.report = result["report"]
                row.progress = float(result["fraction"])
                row.updated_at = utcnow()

    def _write_fail(self, flight_id: int, message: str) -> None:
        with self._lock:
            self._progress.pop(flight_id, None)
        with self._sessions.begin() as session:
            session.execute(update(Flight).where(Flight.id == flight_id, Flight.status.in_(ACTIVE_FLIGHT_STATES))
                            .values(status="failed", message=message, updated_at=utcnow()))

    def _write_progress(self) -> None:
        with self._lock:
            due = {fid: p for fid, p in self._progress.items() if self._written.get(fid) != p}
        for flight_id, progress in due.items():
            try:
                self._write_one_progress(flight_id, progress)
            except Exception:  # keep the others; retried next period
                log.exception("storing progress of flight %s failed", flight_id)
                continue
            with self._lock:
                self._written[flight_id] = progress

    def _write_one_progress(self, flight_id: int, progress: dict[str, Any]) -> None:
        # Conditional UPDATEs: a flight that finished or failed keeps its final status and message.
        live = Flight.status.in_(ACTIVE_FLIGHT_STATES)
        with self._sessions.begin() as session:
            session.execute(
                update(Flight).where(Flight.id == flight_id, live)
                .values(progress=float(progress["fraction"]), message=str(progress["phase"]),
                        updated_at=utcnow())
            )
            if progress.get("streaming"):
                session.execute(
                    update(Flight).where(Flight.id == flight_id, Flight.status.in_(("starting", "running")))
                    .values(status="running")
                )
