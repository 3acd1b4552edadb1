"""Several ``gcs serve`` on one PostgreSQL database, behaving as one service (docs/replicas.md).

Each replica has a row in ``replicas`` (its id, the process running it, the address the others
forward to, a heartbeat ``seen_at``) and holds the vehicles whose ``vehicle_leases`` row names
it. A thread of :class:`Replicas` ticks every ``GCS_LEASE_S / 3``:

1. it renews its heartbeat and its leases (to the database's clock, ``now() + lease``);
2. it finds dead replicas: a heartbeat older than the lease, or a process on this host that
   no longer exists; their running jobs and active flights become ``interrupted`` saying which
   replica stopped, and their leases and row are removed;
3. it takes the lease of every vehicle that has none (or an expired one) with a conditional
   UPDATE, marks a flight the previous holder left active ``interrupted``, and opens the
   vehicle's link (its own process, as for a vehicle registered here);
4. it closes the link of a vehicle whose lease is no longer its own.

A replica that cannot renew for 0.8 of the lease (the database is unreachable) closes its
vehicles' links itself: by the time another replica takes the lease, nobody else talks to
the vehicle. On SQLite the service is one process: every other replica row is dead, so start-up
marks every unfinished job and flight as before.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
import uuid
from datetime import UTC, datetime, timedelta
from typing import TYPE_CHECKING, Any

from sqlalchemy import delete, func, or_, select, update
from sqlalchemy.exc import IntegrityError, SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker

from gcs.api.fleet import urls
from gcs.db.engine import ACTIVE_FLIGHT_STATES, interrupt_work, rows_matched
from gcs.db.models import Flight, Job, Replica, Vehicle, VehicleLease, utcnow
from gcs.settings import Settings

if TYPE_CHECKING:
    from gcs.api.fleet import Fleet

log = logging.getLogger(__name__)

SAFE_FRACTION = 0.8  # of the lease: a replica that could not renew this long lets its vehicles go


class ReplicaConflict(RuntimeError):
    """Another live service runs under this replica id."""


def _aware(at: datetime) -> datetime:
    return at if at.tzinfo is not None else at.replace(tzinfo=UTC)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class Replicas:
    """This replica's identity, heartbeat and vehicle leases; owned by the lifespan."""

    def __init__(self, sessions: sessionmaker[Session], settings: Settings, *, shared: bool) -> None:
        self._sessions = sessions
        self._settings = settings
        self.shared = shared  # PostgreSQL: other replicas may exist
        host = socket.gethostname()
        self.host = host
        nonce = uuid.uuid4().hex[:8]
        # by default every service (every lifespan, even two apps in one process) is a replica of
        # its own: a restart is a new replica, and the dead one's work is interrupted by the sweep
        self.id = settings.replica_id or f"{host}-{os.getpid()}-{nonce}"
        self.instance = f"{host}:{os.getpid()}:{nonce}"
        self.lease_s = settings.lease_s
        self.address = settings.replica_address.rstrip("/") if settings.replica_address else None
        self._fleet: Fleet | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_ok = time.monotonic()
        self._opening: set[int] = set()
        self._registering: set[int] = set()  # leased in a registration not yet committed
        self._lock = threading.Lock()
        self.takeovers = 0

    # lifecycle -------------------------------------------------------------------------
    def register(self) -> None:
        """Register (ReplicaConflict when another live service has this id) and interrupt what a
        previous run of this replica left unfinished (on SQLite: whatever is unfinished)."""
        with self._sessions.begin() as session:
            now = self._now(session)
            row = session.get(Replica, self.id)
            if row is not None and row.instance != self.instance and not self._dead(row, now):
                age = (now - _aware(row.seen_at)).total_seconds()
                raise ReplicaConflict(
                    f"another service runs as replica {self.id!r} ({row.instance}, heartbeat {age:.1f} s ago): "
                    "give each replica its own GCS_REPLICA_ID")
            if not self.shared:
                self._refuse_a_second_process(session)
            if row is None:
                session.add(Replica(id=self.id, instance=self.instance, address=self.address,
                                    started_at=now, seen_at=now))
            else:
                row.instance, row.address, row.started_at, row.seen_at = self.instance, self.address, now, now
            if self.shared:
                interrupt_work(session, (Job.replica_id == self.id, Flight.replica_id == self.id),
                               ran="the service stopped while this job ran",
                               flight="the service stopped during this flight")
                session.execute(delete(VehicleLease).where(VehicleLease.replica_id == self.id))
            else:  # one process per SQLite database: whatever is unfinished was left by a previous run
                interrupt_work(session, None, ran="the service stopped while this job ran",
                               flight="the service stopped during this flight")
                session.execute(delete(VehicleLease))
                session.execute(delete(Replica).where(Replica.id != self.id))

    def _refuse_a_second_process(self, session: Session) -> None:
        """SQLite is served by one process: refuse to start beside another live ``gcs serve`` of this host."""
        for other in session.scalars(select(Replica)).all():
            host, _, rest = other.instance.partition(":")
            pid = rest.partition(":")[0]
            if host == self.host and pid.isascii() and pid.isdigit() and int(pid) != os.getpid() and _pid_alive(int(pid)):
                raise ReplicaConflict(
                    f"another gcs serve (pid {pid}, replica {other.id}) serves this SQLite database: SQLite is "
                    "served by one process; use PostgreSQL for several replicas (docs/replicas.md)")

    def start(self, fleet: Fleet) -> None:
        """Take the free vehicles now (their links open before the service answers), then tick."""
        self._fleet = fleet
        self.tick(wait_open=True)
        self._thread = threading.Thread(target=self._run, name="replica-leases", daemon=True)
        self._thread.start()

    def shutdown(self) -> None:
        """Stop renewing; give the leases back and remove this replica's row (after the fleet closed)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        try:
            with self._sessions.begin() as session:
                session.execute(delete(VehicleLease).where(VehicleLease.replica_id == self.id))
                session.execute(delete(Replica).where(Replica.id == self.id, Replica.instance == self.instance))
        except SQLAlchemyError as exc:
            log.warning("replica %s: could not give its leases back: %s", self.id, exc)

    # what others ask -------------------------------------------------------------------
    def holder(self, vehicle_id: int) -> tuple[str, str | None] | None:
        """``(replica id, address)`` of the live replica holding ``vehicle_id``'s lease; None when none does."""
        with self._sessions() as session:
            now = self._now(session)
            row = session.execute(
                select(VehicleLease.replica_id, Replica.address)
                .join(Replica, Replica.id == VehicleLease.replica_id, isouter=True)
                .where(VehicleLease.vehicle_id == vehicle_id, VehicleLease.expires_at >= now)
            ).first()
        return None if row is None else (str(row[0]), row[1])

    def health(self) -> dict[str, Any]:
        """``replicas`` for ``/health``: this replica, the live ones, who holds which vehicle."""
        with self._sessions() as session:
            now = self._now(session)
            rows = session.scalars(select(Replica).order_by(Replica.id)).all()
            leases = session.execute(select(VehicleLease.vehicle_id, VehicleLease.replica_id)).all()
        stale = time.monotonic() - self._last_ok
        status = "ok" if stale < SAFE_FRACTION * self.lease_s else f"leases not renewed for {stale:.1f} s"
        return {"status": status, "id": self.id, "address": self.address, "lease_s": self.lease_s,
                "replicas": [{"id": r.id, "address": r.address,
                              "heartbeat_age_s": round((now - _aware(r.seen_at)).total_seconds(), 2)}
                             for r in rows],
                "vehicles": {str(vid): rid for vid, rid in sorted(leases)}}

    # the tick ----------------------------------------------------------------------------
    def _run(self) -> None:
        period = self.lease_s / 3.0
        while not self._stop.wait(period):
            try:
                self.tick()
            except Exception:  # the thread must survive a database outage; the safety check below acts
                log.exception("replica %s: lease tick failed", self.id)
            if time.monotonic() - self._last_ok > SAFE_FRACTION * self.lease_s and self._fleet is not None:
                held = self._fleet.vehicle_ids()
                if held:
                    log.warning("replica %s: leases not renewed for %.1f s: closing the links of %s",
                                self.id, time.monotonic() - self._last_ok, held)
                    for vid in held:
                        self._fleet.release(vid, "this replica could not renew its lease (database unreachable)")

    def tick(self, *, wait_open: bool = False) -> None:
        """One round: heartbeat, renewals, dead replicas, free vehicles (see the module's docstring)."""
        fleet = self._fleet
        if fleet is None:
            return
        if self.address is None:
            self.address = self._own_address()
        with self._sessions.begin() as session:
            now = self._now(session)
            alive = rows_matched(session, update(Replica)
                                 .where(Replica.id == self.id, Replica.instance == self.instance)
                                 .values(seen_at=now, address=self.address))
            if not alive:  # another replica found us dead and removed us: start again, holding nothing
                log.warning("replica %s: declared dead by another replica; registering again", self.id)
                session.add(Replica(id=self.id, instance=self.instance, address=self.address,
                                    started_at=now, seen_at=now))
                session.execute(delete(VehicleLease).where(VehicleLease.replica_id == self.id))
            self._sweep(session, now)
            session.execute(update(VehicleLease).where(VehicleLease.replica_id == self.id)
                            .values(expires_at=now + timedelta(seconds=self.lease_s)))
            held = set(session.scalars(select(VehicleLease.vehicle_id).where(VehicleLease.replica_id == self.id)))
            free = session.scalars(
                select(Vehicle.id).join(VehicleLease, VehicleLease.vehicle_id == Vehicle.id, isouter=True)
                .where(or_(VehicleLease.vehicle_id.is_(None), VehicleLease.expires_at < now))
                .order_by(Vehicle.id)).all()
        self._last_ok = time.monotonic()
        with self._lock:
            self._registering -= held
            registering = set(self._registering)
        for vid in set(fleet.vehicle_ids()) - held - registering:
            fleet.release(vid, f"its lease is held by another replica now, not by {self.id}")
        taken = [vid for vid in free if self._take(vid)]
        for vid in sorted((held | set(taken)) - set(fleet.vehicle_ids())):
            self._open(vid, wait=wait_open)

    def _sweep(self, session: Session, now: datetime) -> None:
        """Interrupt the work of dead replicas and remove them (and their leases)."""
        for row in session.scalars(select(Replica).where(Replica.id != self.id)).all():
            if not self._dead(row, now):
                continue
            age = (now - _aware(row.seen_at)).total_seconds()
            why = f"replica {row.id} stopped (no heartbeat for {age:.0f} s)"
            jobs, flights = interrupt_work(
                session, (Job.replica_id == row.id, Flight.replica_id == row.id),
                ran=f"{why} while this job ran", never_started=f"never started: {why}; plan again",
                flight=f"{why} during this flight: setpoints stopped, the autopilot's own failsafe has the vehicle; "
                       f"replica {self.id} takes its link over")
            session.execute(delete(VehicleLease).where(VehicleLease.replica_id == row.id))
            session.delete(row)
            if self._fleet is not None and self._fleet.live is not None:  # its last telemetry is not news
                self._fleet.live.forget(replica=row.id)
            log.warning("replica %s: %s; %d jobs and %d flights interrupted", self.id, why, jobs, flights)
        if not self.shared:
            return
        # work no replica owns (from before migration 0007, or a job whose submit never came)
        old = now - timedelta(seconds=self.lease_s)
        interrupt_work(session, (Job.replica_id.is_(None) & (Job.updated_at < old),
                                 Flight.replica_id.is_(None) & (Flight.updated_at < old)),
                       ran="the service stopped while this job ran", flight="the service stopped during this flight")

    def _take(self, vehicle_id: int) -> bool:
        """Take ``vehicle_id``'s free or expired lease (a conditional UPDATE, or the first INSERT)."""
        try:
            with self._sessions.begin() as session:
                now = self._now(session)
                expires = now + timedelta(seconds=self.lease_s)
                got = rows_matched(session, update(VehicleLease)
                                   .where(VehicleLease.vehicle_id == vehicle_id,
                                          or_(VehicleLease.expires_at < now, VehicleLease.replica_id == self.id))
                                   .values(replica_id=self.id, expires_at=expires))
                if not got:
                    if session.get(VehicleLease, vehicle_id) is not None:
                        return False
                    session.add(VehicleLease(vehicle_id=vehicle_id, replica_id=self.id, expires_at=expires))
                    session.flush()
                left = session.scalars(select(Flight).where(
                    Flight.vehicle_id == vehicle_id, Flight.status.in_(ACTIVE_FLIGHT_STATES),
                    or_(Flight.replica_id.is_(None), Flight.replica_id != self.id))).all()
                for flight in left:  # its replica let the lease expire without being found dead yet
                    flight.status, flight.updated_at = "interrupted", utcnow()
                    flight.message = (f"replica {flight.replica_id} let the vehicle's lease expire during this "
                                      f"flight; replica {self.id} took the vehicle's link over")
        except IntegrityError:
            return False
        if self._fleet is not None and self._fleet.live is not None:
            self._fleet.live.forget(vehicle_id=vehicle_id)  # shown from this replica's own link from now on
        self.takeovers += 1
        log.warning("replica %s: took the lease of vehicle %s", self.id, vehicle_id)
        return True

    def registering(self, vehicle_id: int) -> None:
        """A vehicle is being registered here: its link opens before its lease commits."""
        with self._lock:
            self._registering.add(vehicle_id)

    def take_for_registration(self, session: Session, vehicle_id: int) -> None:
        """The lease of a vehicle registered here (its link open), in the registering transaction."""
        now = self._now(session)
        session.add(VehicleLease(vehicle_id=vehicle_id, replica_id=self.id,
                                 expires_at=now + timedelta(seconds=self.lease_s)))

    def _open(self, vehicle_id: int, *, wait: bool) -> None:
        with self._lock:
            if vehicle_id in self._opening:
                return
            self._opening.add(vehicle_id)

        def run() -> None:
            try:
                if self._fleet is not None and not self._stop.is_set():
                    self._fleet.open_vehicle(vehicle_id)
            except ValueError as exc:
                log.warning("vehicle %s: cannot open the link: %s (retried next tick)", vehicle_id, exc)
            finally:
                with self._lock:
                    self._opening.discard(vehicle_id)

        if wait:
            run()
        else:
            threading.Thread(target=run, name=f"open-vehicle-{vehicle_id}", daemon=True).start()

    # helpers -------------------------------------------------------------------------------
    def _dead(self, row: Replica, now: datetime) -> bool:
        if not self.shared:
            return row.instance != self.instance
        if (now - _aware(row.seen_at)).total_seconds() > self.lease_s:
            return True
        host, _, rest = row.instance.partition(":")
        pid = rest.partition(":")[0]
        return host == self.host and pid.isascii() and pid.isdigit() and row.instance != self.instance and not _pid_alive(int(pid))

    def _now(self, session: Session) -> datetime:
        """The database's clock on PostgreSQL (every replica compares leases to one clock)."""
        if self.shared:
            # clock_timestamp(), not now(): now() is when the transaction began
            return _aware(session.execute(select(func.clock_timestamp())).scalar_one())
        return utcnow()

    def _own_address(self) -> str | None:
        """``http://<host>:<port>`` from the port this process listens on (known once uvicorn bound it)."""
        ports = sorted(urls.listening_ports({self._settings.port}))
        if not ports:
            return None
        host = self._settings.host
        if host in ("0.0.0.0", "::", ""):
            host = socket.gethostname()
        host = f"[{host}]" if ":" in host else host
        return f"http://{host}:{ports[0]}"
