"""The vehicles the service talks to and the flights it runs, owned by the lifespan.

Each registered vehicle has its own process (:mod:`gcs.api.fleet.child`, supervised by
:class:`~gcs.api.fleet.supervisor.VehicleProcess`) that owns its link and runs its flight,
so HTTP load, plan jobs and database writes cannot delay a setpoint. Here, in the service
process: registration (canonical URLs, one vehicle per endpoint), the cached status that
HTTP reads, the requests to the vehicle processes, and the flight rows, written by one
thread (:class:`~gcs.api.fleet.writer.FlightWriter`). One flight per vehicle at a time:
:meth:`Fleet.fly` refuses a busy vehicle (409).
"""

from __future__ import annotations

import logging
import os
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session, sessionmaker

from gcs.api.errors import Conflict, InvalidInput, NotFound, Unavailable
from gcs.api.fleet import replan_fly, signup, urls, views
from gcs.api.fleet.keys import KeyStore
from gcs.api.fleet.refusals import RefusalAudit
from gcs.api.fleet.supervisor import VehicleProcess
from gcs.api.fleet.writer import FlightWriter
from gcs.api.schemas import (
    VehicleAction,
    VehicleCommandOut,
    VehicleLimitsOut,
    VehicleOut,
    VehicleStateOut,
)
from gcs.db.engine import ACTIVE_FLIGHT_STATES, describe_vehicle_setup
from gcs.db.models import Flight, Plan, Vehicle, utcnow
from gcs.link import signing as link_signing
from gcs.settings import Settings, check_signing_key_hex

if TYPE_CHECKING:
    from gcs.adaptive import TeamSplices
    from gcs.api.live import LiveRelay
    from gcs.api.replicas import Replicas

log = logging.getLogger(__name__)

PREPARE_TIMEOUT_S = 60.0  # read the limits (and raise them): a few parameter round trips
REQUEST_TIMEOUT_S = 10.0
NOTE_WAIT_S = 5.0  # how long rtl() waits for the writer thread to write its note
COMMAND_TIMEOUT_S = 900.0  # an operator command waits for its effect (a take-off, a landing)


@dataclass
class ActiveFlight:
    flight_id: int
    mission_id: int
    vehicle_id: int
    plan_duration_s: float
    adaptive: bool = False
    team: tuple[int, str] | None = None  # (team flight id, team vehicle name) of a team's member flight
    progress: dict[str, Any] = field(default_factory=lambda: {
        "phase": "starting", "plan_time_s": 0.0, "fraction": 0.0, "streaming": False, "detail": ""})
    ended: threading.Event = field(default_factory=threading.Event)

    def elapsed_plan_s(self) -> float:
        return float(self.progress["plan_time_s"])


@dataclass(frozen=True)
class PreparedFlight:
    """A flight :meth:`Fleet.prepare` checked and reserved its vehicle for: what :meth:`Fleet.launch` flies."""

    token: str
    proc: VehicleProcess
    mission_id: int
    vehicle_id: int
    plan: Plan
    body: dict[str, Any]
    time_scale: float
    policy: str
    airborne_handover: bool
    plan_offset_s: float
    message: str
    adaptive: dict[str, Any] | None
    setup: dict[str, Any]
    team: tuple[int, str] | None
    team_start: dict[str, Any] | None = None  # a member of a team's start barrier (gcs.api.teams)


class Fleet:
    """Registered vehicles (their processes) and their active flights; thread-safe."""

    def __init__(self, sessions: sessionmaker[Session], *, settings: Settings) -> None:
        self._sessions = sessions
        self._settings = settings
        self._procs: dict[int, VehicleProcess] = {}
        self._flights: dict[int, ActiveFlight] = {}  # vehicle id -> its flight
        self._busy: set[int] = set()  # vehicles starting a flight or running an operator command
        self._lock = threading.RLock()
        self._register_lock = threading.Lock()
        self._closing = False
        self.writer = FlightWriter(sessions)
        # what signed links refuse, as audit rows (one per kind at once, then at most one a period)
        self.refusals = RefusalAudit(self.writer.audit, period_s=settings.link_audit_period_s)
        self.keys = KeyStore(settings.data_dir)
        # several replicas on one database (gcs/api/replicas.py): the leases say which vehicles
        # this process opens; ``live`` shows the vehicles other replicas hold (gcs/api/live.py)
        self.replicas: Replicas | None = None
        self.live: LiveRelay | None = None
        self._aliases: set[int] = set()  # vehicles not opened: another one has their endpoint
        # adaptive team flights: the team's committed plans, by team flight id (gcs.adaptive.team)
        self.team_splices: dict[int, TeamSplices] = {}

    @property
    def replica_id(self) -> str | None:
        return None if self.replicas is None else self.replicas.id

    def start(self) -> None:
        """Start the processes of vehicles registered before a restart (failures are logged);
        with replicas, only the flight writer: the replica's lease tick opens the vehicles it holds."""
        self.writer.start()
        self._move_legacy_keys()
        if self.replicas is not None:
            return
        with self._sessions() as session:
            rows = session.scalars(select(Vehicle).order_by(Vehicle.id)).all()
        opened: list[str] = []
        for row in rows:
            alias = next((u for u in opened if urls.same_url(u, row.url)), None)
            if alias is not None:
                log.warning("vehicle %s (%s): same endpoint as %s, registered earlier: not opened",
                            row.id, row.url, alias)
                continue
            try:
                self._open(row.id, row.url, signed=row.signing_fingerprint is not None)
                opened.append(row.url)
            except ValueError as exc:
                log.warning("vehicle %s (%s): cannot reopen the link: %s", row.id, row.url, exc)

    def _move_legacy_keys(self) -> None:
        """Keys a service before migration 0006 kept in ``vehicles.signing_key_hex``: to their files."""
        with self._sessions.begin() as session:
            rows = session.scalars(select(Vehicle).where(Vehicle.signing_key_hex.is_not(None))).all()
            for row in rows:
                key = check_signing_key_hex(str(row.signing_key_hex))
                self.keys.save(row.id, key)
                row.signing_fingerprint = link_signing.key_fingerprint(key)
                row.signing_key_hex = None
                log.info("vehicle %s: signing key moved to %s", row.id, self.keys.key_path(row.id))

    def shutdown(self) -> None:
        """Stop every vehicle process (each flight's policy commands a hold), then the writer."""
        with self._lock:
            self._closing = True
            procs = list(self._procs.values())
        threads = [threading.Thread(target=p.close, daemon=True) for p in procs]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=15.0)
        self.refusals.flush()  # the refusals counted since their last row
        self.writer.stop()

    # vehicles ---------------------------------------------------------------------
    def count(self) -> int:
        with self._lock:
            return len(self._procs)

    def vehicle_ids(self) -> list[int]:
        with self._lock:
            return sorted(self._procs)

    def check_url(self, url: str) -> str:
        """The canonical form of ``url`` under the host policy; InvalidInput naming the problem."""
        try:
            return urls.check_url(url, allowed_hosts=self._settings.vehicle_hosts,
                                  allow_serial=self._settings.allow_serial,
                                  own_ports=urls.listening_ports({self._settings.port})).canonical
        except ValueError as exc:
            raise InvalidInput(f"body.url: {exc}") from None

    def register(self, *, url: str, name: str | None, signing_key_hex: str | None = None,
                 signing: bool = False, provision_url: str | None = None) -> Vehicle:
        """Start the vehicle's process on ``url`` and store the vehicle (committed, canonical URL)
        once its link is open; 409 when that endpoint is registered under any spelling.

        Signed when ``signing``, a key is given (or set in the settings) or ``provision_url``
        names the trusted link to provision the key over (SETUP_SIGNING, disarmed); the key is
        generated when none is given. A vehicle that cannot sign (PX4 v1.15), an armed one to
        provision, or a provisioning that is not confirmed is a 422 and nothing is stored.
        """
        canonical = self.check_url(url)
        trusted = self.check_url(provision_url) if provision_url is not None else None
        key: bytes | None = None
        if signing_key_hex is not None:
            key = check_signing_key_hex(signing_key_hex)
        elif self._settings.signing_key_hex is not None:
            key = check_signing_key_hex(self._settings.signing_key_hex.get_secret_value())
        if key is None and (signing or trusted is not None):
            key = link_signing.generate_key()
        with self._register_lock:
            with self._sessions() as session:
                stored = session.execute(select(Vehicle.id, Vehicle.url)).all()
            taken = next(((vid, u) for vid, u in stored if urls.same_url(u, canonical)), None)
            if taken is not None:
                raise Conflict(f"vehicle {taken[0]} is already registered with url {taken[1]!r} "
                               f"(the same endpoint as {url!r})")
            if key is not None:
                signup.check_vehicle(canonical, trusted, key)
            with self._sessions.begin() as session:
                row = Vehicle(name=name or canonical, url=canonical,
                              signing_fingerprint=None if key is None else link_signing.key_fingerprint(key))
                session.add(row)
                session.flush()
                if self.replicas is not None:  # the tick must not close the link before the lease commits
                    self.replicas.registering(row.id)
                try:
                    if key is not None:
                        self.keys.save(row.id, key)
                    self._open(row.id, canonical, signed=key is not None)
                except ValueError as exc:  # rolls the row back: nothing half-stored
                    self.keys.delete(row.id)
                    raise InvalidInput(f"body.url: cannot open {url!r}: {exc}") from None
                except BaseException:
                    self.keys.delete(row.id)
                    raise
                if self.replicas is not None:  # held here from the start: nobody else opens it
                    self.replicas.take_for_registration(session, row.id)
                session.expunge(row)
        return row

    def _open(self, vehicle_id: int, url: str, *, signed: bool) -> None:
        logs = Path(self._settings.data_dir)
        logs.mkdir(parents=True, exist_ok=True)
        config = {"vehicle_id": vehicle_id, "url": url,
                  "signing_key_file": str(self.keys.key_path(vehicle_id)) if signed else None,
                  "signing_timestamp_file": str(self.keys.stamp_path(vehicle_id)) if signed else None,
                  "tlog_path": str(logs / f"vehicle-{vehicle_id}.tlog"),
                  "heartbeat_timeout_s": self._settings.heartbeat_timeout_s, "parent_pid": os.getpid(),
                  "log_level": logging.getLogger("gcs").getEffectiveLevel()}
        proc = VehicleProcess(config, on_message=self._on_message, on_exit=self._on_exit)
        self.refusals.restarted(vehicle_id)
        proc.start()
        with self._lock:
            old = self._procs.pop(vehicle_id, None)
            self._procs[vehicle_id] = proc
        if old is not None:
            old.close()

    def open_vehicle(self, vehicle_id: int) -> None:
        """Open the link of stored vehicle ``vehicle_id`` here (this replica took its lease);
        ValueError with the reason when it cannot be opened."""
        with self._sessions() as session:
            row = session.get(Vehicle, vehicle_id)
        with self._lock:
            if row is None or vehicle_id in self._procs or self._closing:
                return
            alias = next((vid for vid, p in self._procs.items() if urls.same_url(p.url, row.url)), None)
        if alias is not None:  # rows stored before URLs were canonical may name one endpoint twice
            if vehicle_id not in self._aliases:
                self._aliases.add(vehicle_id)
                log.warning("vehicle %s (%s): same endpoint as vehicle %s: not opened", vehicle_id, row.url, alias)
            return
        self._open(row.id, row.url, signed=row.signing_fingerprint is not None)

    def release(self, vehicle_id: int, reason: str) -> None:
        """Close vehicle ``vehicle_id``'s link here (its lease is gone): its flight's policy
        commands a hold as at shutdown, and the flight fails with ``reason``."""
        with self._lock:
            proc = self._procs.pop(vehicle_id, None)
            active = self._flights.get(vehicle_id)
        if proc is None:
            return
        log.warning("vehicle %s: closing its link: %s", vehicle_id, reason)
        proc.close()
        self.refusals.flush(vehicle_id)
        if active is not None and not active.ended.is_set():
            self.writer.fail(active.flight_id, f"failed: {reason}; the flight was stopped (hold)")
            self._end(vehicle_id, active)

    def process(self, vehicle_id: int) -> VehicleProcess:
        with self._lock:
            proc = self._procs.get(vehicle_id)
        if proc is None:
            with self._sessions() as session:
                known = session.get(Vehicle, vehicle_id) is not None
            if known and self.replicas is not None:
                holder = self.replicas.holder(vehicle_id)
                if holder is not None and holder[0] != self.replicas.id:
                    raise Unavailable(f"vehicle {vehicle_id}: its link is held by replica {holder[0]} "
                                      f"({holder[1] or 'address not known yet'}); send the request there")
                if holder is None:
                    raise Unavailable(f"vehicle {vehicle_id}: no replica holds its link right now (a lease "
                                      f"expired); one takes it over within GCS_LEASE_S")
            if known:
                raise Unavailable(f"vehicle {vehicle_id}: its link could not be opened")
            raise NotFound(f"no vehicle with id {vehicle_id}")
        return proc

    def _cached_state(self, vehicle_id: int) -> dict[str, Any] | None:
        with self._lock:
            proc = self._procs.get(vehicle_id)
        if proc is None:
            remote = self._remote(vehicle_id)
            return None if remote is None else remote["state"]
        return proc.state()

    def local_state(self, vehicle_id: int) -> dict[str, Any] | None:
        """The cached telemetry of a vehicle whose link this process holds (None otherwise)."""
        with self._lock:
            proc = self._procs.get(vehicle_id)
        return None if proc is None else proc.state()

    def _remote(self, vehicle_id: int) -> dict[str, Any] | None:
        """What the replica holding ``vehicle_id`` last published of it (None: nothing fresh)."""
        return None if self.live is None else self.live.vehicle(vehicle_id)

    def _flight_id(self, vehicle_id: int) -> int | None:
        with self._lock:
            active = self._flights.get(vehicle_id)
            local = vehicle_id in self._procs
        if active is not None or local:
            return active.flight_id if active else None
        remote = self._remote(vehicle_id)
        return None if remote is None or remote["flight"] is None else int(remote["flight"]["flight_id"])

    def vehicle_out(self, row: Vehicle) -> VehicleOut:
        return views.vehicle_out(row, self._cached_state(row.id), self._flight_id(row.id))

    def all_vehicle_ids(self) -> list[int]:
        """The vehicles held here and those other replicas publish (the stream shows them all)."""
        remote = [] if self.live is None else self.live.vehicle_ids()
        return sorted(set(self.vehicle_ids()) | set(remote))

    def view_key(self) -> tuple[tuple[int, bool, str | None, int | None], ...]:
        """What the vehicle views show of the live state, for every vehicle: equal while they would
        not change (the read cache's version, gcs/api/readcache.py)."""
        with self._lock:
            procs = sorted(self._procs.items())
            flights = {vid: active.flight_id for vid, active in self._flights.items()}
        out = []
        for vid, proc in procs:
            state = proc.state() or views.DISCONNECTED
            out.append((vid, bool(state["connected"]), state["flavor"], flights.get(vid)))
        local = {vid for vid, _ in procs}
        for vid in ([] if self.live is None else self.live.vehicle_ids()):
            if vid not in local:
                state = self._cached_state(vid) or views.DISCONNECTED
                out.append((vid, bool(state["connected"]), state["flavor"], self._flight_id(vid)))
        return tuple(sorted(out))

    def state(self, vehicle_id: int) -> VehicleStateOut:
        """The cached telemetry (mission frame: x east, y north); never waits on the vehicle.
        A vehicle another replica holds shows what that replica last published of it."""
        remote = None
        with self._lock:
            local = vehicle_id in self._procs
        if not local:
            remote = self._remote(vehicle_id)
        if remote is None:
            self.process(vehicle_id)
        return views.state_out(vehicle_id, self._cached_state(vehicle_id) or views.DISCONNECTED)

    def pose(self, vehicle_id: int) -> tuple[tuple[float, float], float]:
        """``(position_m, heading_deg)`` from telemetry; Conflict when not known yet."""
        st = self.state(vehicle_id)
        if st.position_m is None or st.heading_deg is None:
            raise Conflict(f"vehicle {vehicle_id} has not reported its position and attitude yet")
        return st.position_m, st.heading_deg

    def health(self) -> list[dict[str, Any]]:
        """Each vehicle's link and process, for ``/health``."""
        out = []
        for vid in self.vehicle_ids():
            with self._lock:
                proc = self._procs.get(vid)
                active = self._flights.get(vid)
            state = proc.state() if proc is not None else None
            out.append({"vehicle_id": vid, "process_alive": bool(proc and proc.alive),
                        "connected": bool(state and state["connected"]),
                        "heartbeat_age_s": None if state is None else state["heartbeat_age_s"],
                        "flight_id": active.flight_id if active else None,
                        "restarts": proc.restarts if proc else 0,
                        "signing": None if state is None else state.get("signing"),
                        "last_exit": proc.last_exit if proc else None})
        return out

    # the vehicle's own limits and operator commands --------------------------------------
    def limits(self, vehicle_id: int) -> VehicleLimitsOut:
        """The vehicle's limits, read over the link (a read under 10 s old is reused)."""
        data = self.process(vehicle_id).request("limits", timeout_s=PREPARE_TIMEOUT_S)
        return views.limits_out(vehicle_id, data)

    def command_vehicle(self, vehicle_id: int, action: VehicleAction, *, altitude_m: float | None,
                        wait_landed: bool, time_scale: float | None) -> VehicleCommandOut:
        """Run one operator command in the vehicle's process and wait for its effect.

        With a flight active on the vehicle only ``hold`` is taken, as that flight's own
        hold (``POST /flights/{id}/hold``); anything else is a 409.
        """
        proc = self.process(vehicle_id)
        with self._lock:
            active = self._flights.get(vehicle_id)
            if active is None:
                if vehicle_id in self._busy:
                    raise Conflict(f"vehicle {vehicle_id} is running another operator command; wait for it")
                self._busy.add(vehicle_id)
        if active is not None:
            if action != "hold":
                raise Conflict(f"vehicle {vehicle_id} is flying flight {active.flight_id}: "
                               f"hold or abort that flight before {action!r}")
            self.command(active.flight_id, "hold")
            active.ended.wait(replan_fly.HANDOVER_JOIN_TIMEOUT_S)
            status = views.status_of(proc.state())
            return views.command_out(vehicle_id, action, status,
                                     f"flight {active.flight_id} held; vehicle in {status['mode']}")
        try:
            scale = time_scale if time_scale is not None else self._settings.flight_time_scale
            out = proc.request("command", timeout_s=COMMAND_TIMEOUT_S, action=action, altitude_m=altitude_m,
                               wait_landed=wait_landed, time_scale=scale)
        finally:
            with self._lock:
                self._busy.discard(vehicle_id)
        return views.command_out(vehicle_id, action, out["status"], f"{action} done; vehicle {out['describe']}")

    # flights ------------------------------------------------------------------------
    def active_flight_for_mission(self, mission_id: int) -> int | None:
        with self._lock:
            local = next((a.flight_id for a in self._flights.values() if a.mission_id == mission_id), None)
        if local is not None or self.live is None:
            return local
        return next((int(f["flight_id"]) for f in self.live.flights() if f["mission_id"] == mission_id), None)

    def vehicle_flying_mission(self, mission_id: int) -> int | None:
        with self._lock:
            return next((a.vehicle_id for a in self._flights.values() if a.mission_id == mission_id), None)

    def active(self, vehicle_id: int) -> ActiveFlight | None:
        with self._lock:
            return self._flights.get(vehicle_id)

    def snapshot(self, *, local_only: bool = False) -> list[dict[str, Any]]:
        """Active flights with live progress (for the stream), those of other replicas too."""
        with self._lock:
            flights = list(self._flights.values())
        out = [{"flight_id": a.flight_id, "mission_id": a.mission_id, "vehicle_id": a.vehicle_id,
                **a.progress} for a in flights]
        if self.live is not None and not local_only:
            mine = {f["flight_id"] for f in out}
            out += [f for f in self.live.flights() if f["flight_id"] not in mine]
        return out

    def _check_free(self, vehicle_id: int) -> None:
        if self._closing:
            raise Unavailable("the service is shutting down")
        busy = self._flights.get(vehicle_id)
        if busy is not None:
            raise Conflict(
                f"vehicle {vehicle_id} is flying mission {busy.mission_id} (flight {busy.flight_id}): "
                "one flight per vehicle; hold or abort it first"
            )
        if vehicle_id in self._busy:
            raise Conflict(f"vehicle {vehicle_id} is starting a flight or running an operator command "
                           "(one flight per vehicle); wait for it")

    def fly(self, *, mission_id: int, vehicle_id: int, plan: Plan, time_scale: float | None,
            policy: str, airborne_handover: bool = False, set_vehicle_limits: bool = False,
            plan_body: dict[str, Any] | None = None, plan_offset_s: float = 0.0,
            message: str = "starting", adaptive: dict[str, Any] | None = None,
            team: tuple[int, str] | None = None) -> Flight:
        """Start flying ``plan`` on ``vehicle_id``; 409 when the vehicle is busy, the plan infeasible,
        or beyond the vehicle's own limits (then the message names the parameter, both values and
        the remedies) unless ``set_vehicle_limits`` raises them for the flight.

        ``airborne_handover`` lets the flight take over a vehicle already in the air (holding
        after a previous flight) instead of refusing an armed vehicle. ``plan_body`` (default
        the plan's own) and ``plan_offset_s`` fly a part of the plan: a resumed flight.
        ``adaptive`` (``{"settings", "tolerance", "map"}``) replans the flight from the live map
        (:mod:`gcs.adaptive.live`); :meth:`feed_map` sends it the map after every scan.
        ``team`` (``(team flight id, team vehicle name)``) makes it a member flight of a team flight.
        :meth:`prepare` and :meth:`launch` are its two halves (a team flight prepares every vehicle
        before it starts any).
        """
        return self.launch(self.prepare(
            mission_id=mission_id, vehicle_id=vehicle_id, plan=plan, time_scale=time_scale, policy=policy,
            airborne_handover=airborne_handover, set_vehicle_limits=set_vehicle_limits, plan_body=plan_body,
            plan_offset_s=plan_offset_s, message=message, adaptive=adaptive, team=team))

    def prepare(self, *, mission_id: int, vehicle_id: int, plan: Plan, time_scale: float | None,
                policy: str, airborne_handover: bool = False, set_vehicle_limits: bool = False,
                plan_body: dict[str, Any] | None = None, plan_offset_s: float = 0.0,
                message: str = "starting", adaptive: dict[str, Any] | None = None,
                team: tuple[int, str] | None = None) -> PreparedFlight:
        """The checks of :meth:`fly` (the vehicle free, the plan within its limits, raised when
        asked) and the vehicle reserved for the flight; nothing flies until :meth:`launch`, and
        :meth:`cancel` gives the vehicle back as it was."""
        if not plan.feasible:
            raise Conflict(f"plan {plan.id} of mission {mission_id} is not certified feasible: replan first")
        body = plan_body if plan_body is not None else plan.body
        proc = self.process(vehicle_id)
        scale = time_scale if time_scale is not None else self._settings.flight_time_scale
        with self._lock:
            self._check_free(vehicle_id)
            self._busy.add(vehicle_id)
        token = uuid.uuid4().hex
        try:
            prepared = proc.request("prepare", timeout_s=PREPARE_TIMEOUT_S, token=token, plan=body,
                                    url=proc.url, set_vehicle_limits=set_vehicle_limits,
                                    mission=plan.planned_mission, adaptive=adaptive)
        except BaseException:
            self._cancel_token(proc, token)
            with self._lock:
                self._busy.discard(vehicle_id)
            raise
        setup = {k: v for k, v in (("limits_raised", prepared["changed"]),
                                   ("failsafe", prepared.get("failsafe"))) if v}
        if "limits_raised" in setup:
            limits = describe_vehicle_setup({"limits_raised": setup["limits_raised"]})
            message = f"{message}; vehicle limits raised for the flight: {limits}"
        if "failsafe" in setup:
            message = f"{message}; offboard-loss failsafe set to hold for the flight: {setup['failsafe']}"
        return PreparedFlight(token=token, proc=proc, mission_id=mission_id, vehicle_id=vehicle_id, plan=plan,
                              body=body, time_scale=scale, policy=policy, airborne_handover=airborne_handover,
                              plan_offset_s=plan_offset_s, message=message, adaptive=adaptive, setup=setup,
                              team=team)

    def cancel(self, prepared: PreparedFlight) -> None:
        """Give back a vehicle :meth:`prepare` reserved (what it changed on the vehicle is restored)."""
        try:
            self._cancel_token(prepared.proc, prepared.token)
        finally:
            with self._lock:
                self._busy.discard(prepared.vehicle_id)

    def launch(self, prepared: PreparedFlight) -> Flight:
        """Fly what :meth:`prepare` checked: the flight's row, then the flight in the vehicle's process."""
        p = prepared
        row: Flight | None = None
        try:
            with self._sessions.begin() as session:
                row = Flight(mission_id=p.mission_id, plan_id=p.plan.id, vehicle_id=p.vehicle_id,
                             replica_id=self.replica_id, status="starting", message=p.message,
                             time_scale=p.time_scale, vehicle_setup=p.setup or None,
                             adaptive=None if p.adaptive is None else
                             {k: v for k, v in p.adaptive.items() if k != "map"},
                             team_flight_id=None if p.team is None else p.team[0],
                             team_member=None if p.team is None else p.team[1])
                session.add(row)
                session.flush()
                session.expunge(row)
            active = ActiveFlight(row.id, p.mission_id, p.vehicle_id, float(p.body["duration_s"]),
                                  adaptive=p.adaptive is not None, team=p.team)
            with self._lock:
                self._flights[p.vehicle_id] = active
            p.proc.request("start", timeout_s=REQUEST_TIMEOUT_S, token=p.token, flight_id=row.id, plan=p.body,
                           mission=p.plan.planned_mission, time_scale=p.time_scale, policy=p.policy,
                           airborne_handover=p.airborne_handover, plan_offset_s=p.plan_offset_s,
                           log_dir=str(Path(self._settings.data_dir) / f"flight-{row.id}"), adaptive=p.adaptive,
                           team_start=p.team_start)
        except BaseException as exc:
            self._undo_start(p.proc, p.vehicle_id, p.token, row, exc)
            raise
        finally:
            with self._lock:
                self._busy.discard(p.vehicle_id)
        return row

    @staticmethod
    def _cancel_token(proc: VehicleProcess, token: str) -> None:
        try:
            proc.request("cancel", timeout_s=REQUEST_TIMEOUT_S, token=token)
        except (Conflict, InvalidInput, Unavailable):
            pass

    def _undo_start(self, proc: VehicleProcess, vehicle_id: int, token: str, row: Flight | None,
                    exc: BaseException) -> None:
        self._cancel_token(proc, token)
        if row is None:
            return
        with self._lock:
            active = self._flights.get(vehicle_id)
            if active is not None and active.flight_id == row.id:
                del self._flights[vehicle_id]
                active.ended.set()
        self.writer.fail(row.id, f"failed to start: {exc}")

    def resume(self, flight_id: int, *, time_scale: float | None, set_vehicle_limits: bool) -> Flight:
        """Fly the rest of held flight ``flight_id`` from where it stopped (a new flight)."""
        args = replan_fly.resume_args(self._sessions, flight_id)
        if time_scale is not None:
            args["time_scale"] = time_scale
        return self.fly(**args, set_vehicle_limits=set_vehicle_limits)

    def command(self, flight_id: int, action: str) -> Flight:
        """``hold`` or ``abort`` flight ``flight_id``; 409 when it is not active."""
        with self._sessions() as session:
            row = session.get(Flight, flight_id)
            if row is None:
                raise NotFound(f"no flight with id {flight_id}")
        with self._lock:
            active = self._flights.get(row.vehicle_id)
        if active is None or active.flight_id != flight_id:
            raise Conflict(f"flight {flight_id} is not active (status {row.status}): nothing to {action}")
        self.process(row.vehicle_id).request(action, timeout_s=REQUEST_TIMEOUT_S, flight_id=flight_id)
        values: dict[str, Any] = {"message": f"{action} requested by the operator", "updated_at": utcnow()}
        if action == "hold":
            values["status"] = "holding"
        with self._sessions.begin() as session:
            session.execute(update(Flight).where(Flight.id == flight_id,
                                                 Flight.status.in_(ACTIVE_FLIGHT_STATES)).values(**values))
        with self._sessions() as session:
            return session.get(Flight, flight_id) or row

    def depart(self, flight_id: int, *, keep_clear: list[tuple[float, float, float]]) -> None:
        """A team's departures: let flight ``flight_id`` (waiting for its turn before take-off) take off and
        fly to its start, its way kept at least ``distance`` from each ``(x, y, distance)`` of ``keep_clear``
        (mission frame). 409 when the flight is not active or not waiting for its turn."""
        vehicle_id = self._active_vehicle(flight_id, "depart")
        self.process(vehicle_id).request("depart", timeout_s=REQUEST_TIMEOUT_S, flight_id=flight_id,
                                         keep_clear=[list(map(float, row)) for row in keep_clear])

    def _active_vehicle(self, flight_id: int, what: str) -> int:
        """The vehicle of active flight ``flight_id``: 404 when there is no such flight, 409 when it is not active."""
        with self._sessions() as session:
            row = session.get(Flight, flight_id)
            if row is None:
                raise NotFound(f"no flight with id {flight_id}")
            vehicle_id = row.vehicle_id
        with self._lock:
            active = self._flights.get(vehicle_id)
        if active is None or active.flight_id != flight_id:
            raise Conflict(f"flight {flight_id} is not active: it cannot {what}")
        return vehicle_id

    def start_plan(self, flight_id: int, *, at_unix_s: float) -> float:
        """A team's start barrier: start the plan clock of flight ``flight_id`` (waiting at its start)
        at ``at_unix_s`` (``time.time()``); how many seconds ahead of that instant its vehicle process
        got it (negative: late). 409 when the flight is not active or not waiting at its start."""
        vehicle_id = self._active_vehicle(flight_id, "start its plan")
        out = self.process(vehicle_id).request("start_plan", timeout_s=REQUEST_TIMEOUT_S, flight_id=flight_id,
                                               at_unix_s=at_unix_s)
        return float(out["lead_s"])

    def rtl(self, flight_id: int, *, time_scale: float | None = None) -> Flight:
        """Return flight ``flight_id``'s vehicle to launch: the flight is aborted (streaming stops, its
        policy mode), then, once it ended, the vehicle is commanded to RTL (answered when the vehicle
        is in its RTL mode). 404/409 as :meth:`command`; 409 when the vehicle refuses RTL."""
        row = self.command(flight_id, "abort")
        with self._lock:
            active = self._flights.get(row.vehicle_id)
        if active is not None and active.flight_id == flight_id \
                and not active.ended.wait(replan_fly.HANDOVER_JOIN_TIMEOUT_S):
            raise Conflict(f"flight {flight_id} did not end within {replan_fly.HANDOVER_JOIN_TIMEOUT_S:.0f} s "
                           "after abort: RTL not commanded")
        out = self.command_vehicle(row.vehicle_id, "rtl", altitude_m=None, wait_landed=False,
                                   time_scale=time_scale if time_scale is not None else row.time_scale)
        note = f"RTL commanded by the operator: {out.message}"
        self.writer.note(flight_id, note)
        deadline = time.monotonic() + NOTE_WAIT_S
        while time.monotonic() < deadline:  # answer with the row the writer thread wrote
            with self._sessions() as session:
                now = session.get(Flight, flight_id)
                if now is not None and now.message.endswith(note):
                    return now
            time.sleep(0.02)
        return row

    def feed_map(self, mission_id: int, *, version: int, values: Any) -> int:
        """Send the mission's map (flat values after scan ``version``) to its adaptive flights,
        without waiting (an adaptive team's member gets what its teammates leave of it,
        :meth:`gcs.adaptive.TeamSplices.search_map`); returns how many were sent it."""
        with self._lock:
            flights = [a for a in self._flights.values() if a.mission_id == mission_id and a.adaptive]
            procs = [(a, self._procs.get(a.vehicle_id),
                      None if a.team is None else self.team_splices.get(a.team[0])) for a in flights]
        sent = 0
        for active, proc, splices in procs:
            own = values
            if splices is not None and active.team is not None:  # a team member searches what the others leave
                own = splices.search_map(active.team[1], values, at_s=active.elapsed_plan_s())
            if proc is not None and proc.notify("map", flight_id=active.flight_id, version=version, values=own):
                sent += 1
        return sent

    # messages from the vehicle processes (their reader threads) ---------------------------
    def _on_message(self, vehicle_id: int, msg: dict[str, Any]) -> None:
        if msg.get("kind") == "status":
            state = msg.get("state") or {}
            self.refusals.observe(vehicle_id, state.get("transport"), state.get("signing"))
        with self._lock:
            active = self._flights.get(vehicle_id)
        if active is None or msg.get("kind") not in ("status", "link_lost", "done", "replan", "team_splice"):
            return
        if msg["kind"] == "status":
            flight = msg["flight"]
            if flight is not None and flight["flight_id"] == active.flight_id:
                active.progress = {k: v for k, v in flight.items() if k != "flight_id"}
                self.writer.progress(active.flight_id, active.progress)
        elif msg["flight_id"] != active.flight_id:
            return
        elif msg["kind"] == "replan":
            self.writer.replan(active.flight_id, msg["record"])
        elif msg["kind"] == "team_splice":  # not on the reader thread: the answer is a request to the process
            threading.Thread(target=self._team_splice, args=(vehicle_id, active, msg), daemon=True,
                             name=f"team-splice-{active.flight_id}").start()
        elif msg["kind"] == "link_lost":
            active.progress = {**active.progress, "phase": "link_lost", "streaming": False}
            self.writer.fail(active.flight_id, f"link_lost: {msg['detail']}")
        else:
            self.writer.finish(active.flight_id, msg["result"])
            self._end(vehicle_id, active)

    def _on_exit(self, vehicle_id: int, how: str) -> None:
        self.refusals.restarted(vehicle_id)
        with self._lock:
            active = self._flights.get(vehicle_id)
        if active is not None:
            self.writer.fail(active.flight_id, f"failed: the vehicle process {how} during the flight; "
                                               "setpoints stopped, the autopilot's own failsafe has the vehicle")
            self._end(vehicle_id, active)

    def _team_splice(self, vehicle_id: int, active: ActiveFlight, msg: dict[str, Any]) -> None:
        """A team member's in-flight replan: certified by the team's splices, spliced by its vehicle
        process when it is (``team_splice`` answers), and the answer given either way."""
        proc = self._procs.get(vehicle_id)
        asked: list[bool] = []

        def answer(ok: bool, message: str) -> bool:
            asked.append(ok)
            if proc is None:
                return False
            try:
                out = proc.request("team_splice", timeout_s=REQUEST_TIMEOUT_S, flight_id=active.flight_id,
                                   request_id=msg["request_id"], ok=ok, message=message)
            except (Conflict, InvalidInput, NotFound, Unavailable) as exc:
                log.warning("flight %s: the team's answer to replan %s was not delivered: %s", active.flight_id,
                            msg["request_id"], exc)
                return False
            return bool(out["applied"])

        with self._lock:
            splices = None if active.team is None else self.team_splices.get(active.team[0])
        if splices is None or active.team is None:
            answer(False, "refused: the flight is not a member of an adaptive team flight")
            return
        try:
            spliced, message = splices.propose(active.team[1], float(msg["switch_s"]), msg["curve"],
                                               apply=lambda m: answer(True, m))
        except Exception as exc:  # noqa: BLE001 - a bad proposal is refused, never left unanswered
            log.exception("flight %s: team replan %s failed", active.flight_id, msg.get("request_id"))
            spliced, message = False, f"refused: {type(exc).__name__}: {exc}"
        if not spliced and not asked:
            answer(False, message)

    def _end(self, vehicle_id: int, active: ActiveFlight) -> None:
        with self._lock:
            if self._flights.get(vehicle_id) is active:
                del self._flights[vehicle_id]
            if active.team is not None and active.team[0] in self.team_splices:
                self.team_splices[active.team[0]].stop(active.team[1], f"ended its flight {active.flight_id}")
                if not any(a.team is not None and a.team[0] == active.team[0] for a in self._flights.values()):
                    del self.team_splices[active.team[0]]
        active.progress = {**active.progress, "streaming": False}
        active.ended.set()

    # replanning ----------------------------------------------------------------------
    def on_job_finished(self, job_id: int) -> None:
        """Job-runner hook: a replan job with ``fly_vehicle_id`` flies its plan when it succeeded."""
        replan_fly.on_job_finished(self, self._sessions, job_id)
