"""Search campaigns of the service (``POST /campaigns``), owned by the app's lifespan.

One campaign runs at a time, in a thread of its own; its tasks fan out over the Dask
cluster (the service's one client, with ``GCS_DASK_SCHEDULER``) or over
``GCS_CAMPAIGN_WORKERS`` local processes. The campaign's row holds its spec, its stage
and progress (written at most every half second, and at least every
``HEARTBEAT_S`` while it runs: a heartbeat), and its result once done. A campaign whose
heartbeat is older than ``STALE_S`` (its service died) reads as ``interrupted``.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from datetime import timedelta
from typing import TYPE_CHECKING, Any

from sqlalchemy import update
from sqlalchemy.orm import Session, sessionmaker

from gcs.api.errors import InvalidInput, Unavailable
from gcs.campaigns import CampaignStopped, ProcessMapper, bridge_mapper
from gcs.db.engine import rows_matched
from gcs.db.models import Campaign, utcnow

if TYPE_CHECKING:
    from gcs.cluster import DaskBridge

log = logging.getLogger(__name__)

ACTIVE = ("queued", "running")
HEARTBEAT_S = 2.0
STALE_S = 30.0
_PROGRESS_PERIOD_S = 0.5
_PLANNING_SHARE = 0.1  # of the progress bar: the plans come first, the simulations are the rest


def stale(row: Campaign) -> bool:
    """A running campaign whose service stopped beating (it died): reported ``interrupted``."""
    if row.status != "running":
        return False
    seen = row.updated_at if row.updated_at.tzinfo is not None else row.updated_at.replace(tzinfo=utcnow().tzinfo)
    return utcnow() - seen > timedelta(seconds=STALE_S)


class CampaignRunner:
    """Queues campaigns and runs them one at a time on the cluster or on local processes."""

    def __init__(self, sessions: sessionmaker[Session], *, workers: int = 2, dask: DaskBridge | None = None) -> None:
        self._sessions = sessions
        self._workers = workers
        self._dask = dask
        self._pending: queue.Queue[int | None] = queue.Queue()
        self._thread: threading.Thread | None = None
        self._closing = threading.Event()
        self._cancelled: set[int] = set()
        self._lock = threading.Lock()
        self._current: int | None = None

    @property
    def where(self) -> str:
        return f"Dask cluster {self._dask.address}" if self._dask is not None else f"{self._workers} local processes"

    def start(self) -> None:
        self._thread = threading.Thread(target=self._serve, name="campaigns", daemon=True)
        self._thread.start()

    def submit(self, body: Any) -> int:
        """Validate ``body`` (422 naming the field), store it ``queued``, queue it; its id."""
        if self._closing.is_set() or self._thread is None:
            raise Unavailable("the service is shutting down: no new campaigns")
        from planner import CampaignError, parse_campaign

        try:
            spec = parse_campaign(body)
        except CampaignError as exc:
            field = str(exc).split(":", 1)[0] if ":" in str(exc) else ""
            raise InvalidInput(f"invalid campaign: {exc}", errors=[{"field": f"body.{field}" if field else "body",
                                                                     "reason": str(exc)}]) from None
        with self._sessions.begin() as session:
            row = Campaign(name=spec.name, status="queued", stage="", progress=0.0, message="queued", spec=body)
            session.add(row)
            session.flush()
            campaign_id = row.id
        self._pending.put(campaign_id)
        return campaign_id

    def cancel(self, campaign_id: int) -> bool:
        """Cancel a queued or running campaign; False when it had already ended."""
        with self._lock:
            self._cancelled.add(campaign_id)
        return self._set(campaign_id, only_active=True, status="cancelled", message="cancelled on request")

    def health(self) -> dict[str, Any]:
        alive = self._thread is not None and self._thread.is_alive()
        return {"status": "ok" if alive else "campaign thread not running", "executor": self.where,
                "running": self._current, "queued": self._pending.qsize()}

    def shutdown(self) -> None:
        """Stop the running campaign (``interrupted``) and mark the queued ones as never started."""
        self._closing.set()
        self._pending.put(None)
        if self._thread is not None:
            self._thread.join(timeout=30.0)
        while True:
            try:
                left = self._pending.get_nowait()
            except queue.Empty:
                break
            if left is not None:
                self._set(left, only_active=True, status="interrupted",
                          message="never started: the service stopped before it; submit it again")

    # internals ------------------------------------------------------------------

    def _stopped(self, campaign_id: int) -> bool:
        with self._lock:
            return self._closing.is_set() or campaign_id in self._cancelled

    def _serve(self) -> None:
        while True:
            campaign_id = self._pending.get()
            if campaign_id is None or self._closing.is_set():
                if campaign_id is not None:
                    self._set(campaign_id, only_active=True, status="interrupted",
                              message="never started: the service stopped before it; submit it again")
                return
            self._current = campaign_id
            try:
                self._run(campaign_id)
            except Exception:  # the thread must survive whatever one campaign does
                log.exception("campaign %s failed", campaign_id)
                self._set(campaign_id, only_active=True, status="failed", message="internal error: see the log")
            finally:
                self._current = None

    def _run(self, campaign_id: int) -> None:
        with self._sessions() as session:
            row = session.get(Campaign, campaign_id)
            if row is None or row.status != "queued":
                return
            body = row.spec
        if not self._set(campaign_id, only_queued=True, status="running", stage="planning",
                         message=f"planning on {self.where}"):
            return
        from planner import parse_campaign, run_campaign

        spec = parse_campaign(body)
        beat = threading.Event()
        last = [0.0]

        def heartbeat() -> None:
            while not beat.wait(HEARTBEAT_S):
                self._set(campaign_id, only_active=True)

        def progress(stage: str, done: int, total: int) -> None:
            now = time.monotonic()
            if now - last[0] < _PROGRESS_PERIOD_S and done < total:
                return
            last[0] = now
            share = _PLANNING_SHARE * done / total if stage == "planning" else \
                _PLANNING_SHARE + (1 - _PLANNING_SHARE) * done / total
            self._set(campaign_id, only_active=True, stage=stage, progress=share,
                      message=f"{stage}: {done} of {total} tasks on {self.where}")

        beater = threading.Thread(target=heartbeat, name=f"campaign-{campaign_id}-heartbeat", daemon=True)
        beater.start()
        stop = lambda: self._stopped(campaign_id)  # noqa: E731
        try:
            if self._dask is not None:
                result = run_campaign(spec, mapper=bridge_mapper(self._dask, stop=stop), progress=progress)
            else:
                with ProcessMapper(self._workers, stop=stop) as pool:
                    result = run_campaign(spec, mapper=pool, progress=progress)
        except CampaignStopped:
            if self._closing.is_set():
                self._set(campaign_id, only_active=True, status="interrupted",
                          message="the service stopped during the campaign")
            return
        except Exception as exc:  # noqa: BLE001 - a task's failure is the campaign's
            log.exception("campaign %s failed", campaign_id)
            self._set(campaign_id, only_active=True, status="failed", message=f"{type(exc).__name__}: {exc}")
            return
        finally:
            beat.set()
            beater.join(timeout=5.0)
        self._set(campaign_id, only_active=True, status="succeeded", stage="done", progress=1.0, result=result,
                  message=f"{result['tasks']} simulation tasks on {self.where}")

    def _set(self, campaign_id: int, *, only_active: bool = False, only_queued: bool = False, **values: Any) -> bool:
        query = update(Campaign).where(Campaign.id == campaign_id)
        if only_queued:
            query = query.where(Campaign.status == "queued")
        elif only_active:
            query = query.where(Campaign.status.in_(ACTIVE))
        with self._sessions.begin() as session:
            changed = rows_matched(session, query.values(updated_at=utcnow(), **values))
        return bool(changed)
