"""The vehicles the service talks to and the flights it runs, owned by the lifespan.

One :class:`~gcs.link.connection.VehicleLink` per registered vehicle, opened at
registration (and again at startup for vehicles registered before a restart).
One flight per vehicle at a time: :meth:`Fleet.fly` refuses a busy vehicle (409).
Each flight runs ``gcs.link`` 's flight procedure in its own thread
(:mod:`gcs.api.flying`); its status, progress and report go to the ``flights`` row.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session, sessionmaker

from gcs.api import flying
from gcs.api.errors import Conflict, InvalidInput, NotFound, Unavailable
from gcs.api.schemas import (
    LimitOut,
    ParamLimitOut,
    VehicleCommandOut,
    VehicleLimitsOut,
    VehicleOut,
    VehicleStateOut,
    VehicleStatusOut,
)
from gcs.db.engine import ACTIVE_FLIGHT_STATES
from gcs.db.models import Flight, Job, Plan, Vehicle, utcnow
from gcs.link.connection import VehicleLink
from gcs.link.errors import ConnectionLost, LinkError, ParameterError
from gcs.link.limits import VehicleLimits, check_plan, raised_limits, read_vehicle_limits
from gcs.link.operator import Operator
from gcs.link.params import ParamClient
from gcs.link.transport import parse_connection_string
from gcs.settings import Settings, check_signing_key_hex
from planner.planfile import PlanFile

log = logging.getLogger(__name__)

_PROGRESS_PERIOD_S = 0.5


@dataclass
class ActiveFlight:
    flight_id: int
    mission_id: int
    vehicle_id: int
    plan_duration_s: float
    handle: flying.FlightHandle


HANDOVER_JOIN_TIMEOUT_S = 15.0  # how long a replan-and-fly waits for the current flight to end
LIMITS_MAX_AGE_S = 10.0  # GET .../limits reuses a read this recent; a flight always reads afresh
RESUME_MIN_REMAINING_S = 0.5


class Fleet:
    """Registered vehicles (their links) and their active flights; thread-safe."""

    def __init__(self, sessions: sessionmaker[Session], *, settings: Settings) -> None:
        self._sessions = sessions
        self._settings = settings
        self._links: dict[int, VehicleLink] = {}
        self._flights: dict[int, ActiveFlight] = {}  # vehicle id -> its flight
        self._limits: dict[int, tuple[float, VehicleLimits]] = {}  # vehicle id -> (monotonic, limits)
        self._commanding: set[int] = set()  # vehicles running an operator command
        self._lock = threading.RLock()
        self._closing = False
        self._stop = threading.Event()
        self._persister = threading.Thread(target=self._persist_progress, name="flight-progress", daemon=True)

    def start(self) -> None:
        """Reopen the links of vehicles registered before a restart (failures are logged)."""
        with self._sessions() as session:
            rows = session.scalars(select(Vehicle).order_by(Vehicle.id)).all()
        for row in rows:
            try:
                self._open(row.id, row.url, row.signing_key_hex)
            except (OSError, ValueError, LinkError) as exc:
                log.warning("vehicle %s (%s): cannot reopen the link: %s", row.id, row.url, exc)
        self._persister.start()

    def shutdown(self) -> None:
        """Stop streaming (each flight's policy commands a hold) and close every link."""
        with self._lock:
            self._closing = True
            flights = list(self._flights.values())
            links = list(self._links.values())
        for active in flights:
            active.handle.abort()
        for active in flights:
            active.handle.join(timeout_s=5.0)
        self._stop.set()
        if self._persister.is_alive():
            self._persister.join(timeout=5.0)
        for link in links:
            link.close()

    # vehicles ---------------------------------------------------------------------

    def count(self) -> int:
        with self._lock:
            return len(self._links)

    def vehicle_ids(self) -> list[int]:
        with self._lock:
            return sorted(self._links)

    def check_url(self, url: str) -> None:
        """Validate a connection string and the host policy; InvalidInput naming the problem."""
        try:
            endpoint = parse_connection_string(url)
        except ValueError as exc:
            raise InvalidInput(f"body.url: {exc}") from None
        if endpoint.kind == "serial":
            if not self._settings.allow_serial:
                raise InvalidInput("body.url: serial devices are disabled (set GCS_ALLOW_SERIAL=true)")
            return
        if endpoint.host not in self._settings.vehicle_hosts:
            raise InvalidInput(
                f"body.url: host {endpoint.host!r} is not allowed; allowed hosts are "
                f"{self._settings.vehicle_hosts} (GCS_VEHICLE_HOSTS)"
            )

    def register(self, *, url: str, name: str | None, signing_key_hex: str | None) -> Vehicle:
        """Open a link to ``url`` and store the vehicle (committed) once the link is open."""
        self.check_url(url)
        with self._sessions() as session:
            taken = session.scalars(select(Vehicle.id).where(Vehicle.url == url)).first()
        if taken is not None:
            raise Conflict(f"vehicle {taken} is already registered with url {url!r}")
        key_hex = signing_key_hex
        if key_hex is None and self._settings.signing_key_hex is not None:
            key_hex = self._settings.signing_key_hex.get_secret_value()
        with self._sessions.begin() as session:
            row = Vehicle(name=name or url, url=url, signing_key_hex=key_hex)
            session.add(row)
            session.flush()
            try:
                self._open(row.id, url, key_hex)
            except OSError as exc:  # rolls the row back: nothing half-stored
                raise InvalidInput(f"body.url: cannot open {url!r}: {exc.strerror or exc}") from None
            except LinkError as exc:
                raise InvalidInput(f"body.url: cannot open {url!r}: {exc}") from None
            session.expunge(row)
        return row

    def _open(self, vehicle_id: int, url: str, key_hex: str | None) -> None:
        key = check_signing_key_hex(key_hex) if key_hex else None
        logs = Path(self._settings.data_dir)
        logs.mkdir(parents=True, exist_ok=True)
        link = VehicleLink.connect(
            url, signing_key=key, tlog_path=logs / f"vehicle-{vehicle_id}.tlog",
            heartbeat_timeout_s=self._settings.heartbeat_timeout_s,
        )
        with self._lock:
            old = self._links.pop(vehicle_id, None)
            self._links[vehicle_id] = link
        if old is not None:
            old.close()

    def link(self, vehicle_id: int) -> VehicleLink:
        with self._lock:
            link = self._links.get(vehicle_id)
        if link is None:
            with self._sessions() as session:
                known = session.get(Vehicle, vehicle_id) is not None
            if known:
                raise Unavailable(f"vehicle {vehicle_id}: its link could not be opened")
            raise NotFound(f"no vehicle with id {vehicle_id}")
        return link

    def vehicle_out(self, row: Vehicle) -> VehicleOut:
        with self._lock:
            link = self._links.get(row.id)
            active = self._flights.get(row.id)
        state = link.state if link is not None else None
        connected = bool(link is not None and state is not None and state.heartbeat_time_s is not None
                         and not link.heartbeat_lost)
        return VehicleOut(id=row.id, name=row.name, url=row.url, signing=row.signing_key_hex is not None,
                          connected=connected, flavor=state.flavor if state else None,
                          flight_id=active.flight_id if active else None)

    def state(self, vehicle_id: int) -> VehicleStateOut:
        """Telemetry in the mission frame: x = east, y = north (the vehicle's local NED origin)."""
        link = self.link(vehicle_id)
        s = link.state
        pos = vel = None
        if s.position_ned_m is not None:
            pos = (float(s.position_ned_m[1]), float(s.position_ned_m[0]))
        if s.velocity_ned_m_s is not None:
            vel = (float(s.velocity_ned_m_s[1]), float(s.velocity_ned_m_s[0]))
        heading = None if s.yaw_rad is None else math.degrees(s.yaw_rad) % 360.0
        age = s.heartbeat_age_s()
        return VehicleStateOut(
            vehicle_id=vehicle_id, connected=s.heartbeat_time_s is not None and not link.heartbeat_lost,
            flavor=s.flavor, mode=s.mode, armed=s.armed, position_m=pos, altitude_m=s.altitude_m,
            velocity_m_s=vel, heading_deg=heading, lat_deg=s.lat_deg, lon_deg=s.lon_deg,
            heartbeat_age_s=None if math.isinf(age) else age,
        )

    def pose(self, vehicle_id: int) -> tuple[tuple[float, float], float]:
        """``(position_m, heading_deg)`` from telemetry; Conflict when not known yet."""
        st = self.state(vehicle_id)
        if st.position_m is None or st.heading_deg is None:
            raise Conflict(f"vehicle {vehicle_id} has not reported its position and attitude yet")
        return st.position_m, st.heading_deg

    # the vehicle's own limits and operator commands --------------------------------------

    @staticmethod
    def _require_connected(vehicle_id: int, link: VehicleLink) -> None:
        """409 at once for a vehicle not heard now (no waiting on a request thread)."""
        if link.state.heartbeat_time_s is None or link.heartbeat_lost:
            raise Conflict(f"vehicle {vehicle_id} is not connected: no heartbeat from {link.transport.description}")

    def _read_limits(self, vehicle_id: int, link: VehicleLink) -> VehicleLimits:
        self._require_connected(vehicle_id, link)
        try:
            limits = read_vehicle_limits(link, client=ParamClient(link, timeout_s=0.3, retries=3),
                                         timeout_s=self._settings.heartbeat_timeout_s)
        except ConnectionLost as exc:
            raise Conflict(f"vehicle {vehicle_id}: {exc}") from None
        except ParameterError as exc:
            raise Conflict(f"vehicle {vehicle_id}: reading its limits failed: {exc}") from None
        with self._lock:
            self._limits[vehicle_id] = (time.monotonic(), limits)
        return limits

    def limits(self, vehicle_id: int) -> VehicleLimitsOut:
        """The vehicle's limits, read over the link (a read under ``LIMITS_MAX_AGE_S`` old is reused)."""
        link = self.link(vehicle_id)
        with self._lock:
            cached = self._limits.get(vehicle_id)
        if cached is None or time.monotonic() - cached[0] > LIMITS_MAX_AGE_S:
            self._read_limits(vehicle_id, link)
            with self._lock:
                cached = self._limits[vehicle_id]
        stamp, limits = cached
        data = limits.to_dict()
        return VehicleLimitsOut(
            vehicle_id=vehicle_id, flavor=limits.flavor, vehicle=limits.vehicle_block(),
            setpoints={k: None if v is None else LimitOut(**v) for k, v in data["setpoints"].items()},
            mission={k: None if v is None else LimitOut(**v) for k, v in data["mission"].items()},
            params=[ParamLimitOut(**p) for p in data["params"]], missing=data["missing"],
            age_s=round(time.monotonic() - stamp, 3),
        )

    def command_vehicle(self, vehicle_id: int, action: str, *, altitude_m: float | None,
                        wait_landed: bool, time_scale: float | None) -> VehicleCommandOut:
        """Run one operator command and wait for its effect (:mod:`gcs.link.operator`).

        With a flight active on the vehicle only ``hold`` is taken, as that flight's own
        hold (``POST /flights/{id}/hold``); anything else is a 409.
        """
        link = self.link(vehicle_id)
        with self._lock:
            active = self._flights.get(vehicle_id)
            if active is None:
                if vehicle_id in self._commanding:
                    raise Conflict(f"vehicle {vehicle_id} is running another operator command; wait for it")
                self._commanding.add(vehicle_id)
        if active is not None:
            if action != "hold":
                raise Conflict(f"vehicle {vehicle_id} is flying flight {active.flight_id}: "
                               f"hold or abort that flight before {action!r}")
            self.command(active.flight_id, "hold")
            active.handle.join(timeout_s=HANDOVER_JOIN_TIMEOUT_S)
            status = VehicleStatusOut(**_status_dict(link))
            return VehicleCommandOut(vehicle_id=vehicle_id, action=action, status=status,  # type: ignore[arg-type]
                                     message=f"flight {active.flight_id} held; vehicle in {status.mode}")
        try:
            self._require_connected(vehicle_id, link)
            scale = time_scale if time_scale is not None else self._settings.flight_time_scale
            operator = Operator(link, time_scale=scale, connect_timeout_s=self._settings.heartbeat_timeout_s)
            result = operator.run(action, altitude_m=altitude_m, wait_landed=wait_landed)
        except ValueError as exc:
            raise InvalidInput(f"body: {exc}") from None
        except ConnectionLost as exc:
            raise Conflict(f"vehicle {vehicle_id}: {exc}") from None
        except LinkError as exc:
            state = _status_dict(link)
            raise Conflict(f"vehicle {vehicle_id}: {action} failed: {type(exc).__name__}: {exc}; "
                           f"vehicle in mode {state['mode']}, {'armed' if state['armed'] else 'disarmed'}, "
                           f"altitude {state['altitude_m']} m") from None
        finally:
            with self._lock:
                self._commanding.discard(vehicle_id)
        return VehicleCommandOut(vehicle_id=vehicle_id, action=action,  # type: ignore[arg-type]
                                 status=VehicleStatusOut(**result.to_dict()),
                                 message=f"{action} done; vehicle {result.describe()}")

    # flights ------------------------------------------------------------------------

    def active_flight_for_mission(self, mission_id: int) -> int | None:
        with self._lock:
            return next((a.flight_id for a in self._flights.values() if a.mission_id == mission_id), None)

    def vehicle_flying_mission(self, mission_id: int) -> int | None:
        with self._lock:
            return next((a.vehicle_id for a in self._flights.values() if a.mission_id == mission_id), None)

    def active(self, vehicle_id: int) -> ActiveFlight | None:
        with self._lock:
            return self._flights.get(vehicle_id)

    def snapshot(self) -> list[dict[str, Any]]:
        """Active flights with live progress (for the stream)."""
        with self._lock:
            flights = list(self._flights.values())
        return [{"flight_id": a.flight_id, "mission_id": a.mission_id, "vehicle_id": a.vehicle_id,
                 **a.handle.progress()} for a in flights]

    def _check_free(self, vehicle_id: int) -> None:
        if self._closing:
            raise Unavailable("the service is shutting down")
        busy = self._flights.get(vehicle_id)
        if busy is not None:
            raise Conflict(
                f"vehicle {vehicle_id} is flying mission {busy.mission_id} (flight {busy.flight_id}): "
                "one flight per vehicle; hold or abort it first"
            )
        if vehicle_id in self._commanding:
            raise Conflict(f"vehicle {vehicle_id} is running an operator command; wait for it")

    def fly(self, *, mission_id: int, vehicle_id: int, plan: Plan, time_scale: float | None,
            policy: str, airborne_handover: bool = False, set_vehicle_limits: bool = False,
            plan_body: dict[str, Any] | None = None, plan_offset_s: float = 0.0,
            message: str = "starting") -> Flight:
        """Start flying ``plan`` on ``vehicle_id``; 409 when the vehicle is busy, the plan infeasible,
        or beyond the vehicle's own limits (then the message names the parameter, both values and
        the remedies) unless ``set_vehicle_limits`` raises them for the flight.

        ``airborne_handover`` lets the flight take over a vehicle already in the air (holding
        after a previous flight) instead of refusing an armed vehicle. ``plan_body`` (default
        the plan's own) and ``plan_offset_s`` fly a part of the plan: a resumed flight.
        """
        if not plan.feasible:
            raise Conflict(f"plan {plan.id} of mission {mission_id} is not certified feasible: replan first")
        body = plan_body if plan_body is not None else plan.body
        link = self.link(vehicle_id)
        scale = time_scale if time_scale is not None else self._settings.flight_time_scale
        with self._lock:
            self._check_free(vehicle_id)
        check = check_plan(self._read_limits(vehicle_id, link), PlanFile.model_validate(body).certificate)
        if not check.ok and not set_vehicle_limits:
            with self._sessions() as session:
                url = session.get(Vehicle, vehicle_id).url  # type: ignore[union-attr]
            raise Conflict(check.refusal(connect=url))
        restore = contextlib.ExitStack()
        with self._lock:
            self._check_free(vehicle_id)
            if not check.ok:
                try:
                    changed = restore.enter_context(raised_limits(link, check))
                except LinkError as exc:
                    raise Conflict(f"vehicle {vehicle_id}: raising its limits failed: {exc}") from None
                finally:
                    self._limits.pop(vehicle_id, None)
                message = f"{message}; vehicle limits raised for the flight: " + ", ".join(
                    f"{name} {old:g} -> {new:g}" for name, (old, new) in changed.items())
            try:
                with self._sessions.begin() as session:
                    row = Flight(mission_id=mission_id, plan_id=plan.id, vehicle_id=vehicle_id,
                                 status="starting", message=message, time_scale=scale)
                    session.add(row)
                    session.flush()
                    session.expunge(row)
                handle = flying.FlightHandle(
                    link, plan=body, mission=plan.planned_mission, time_scale=scale, policy=policy,
                    heartbeat_timeout_s=self._settings.heartbeat_timeout_s,
                    log_dir=Path(self._settings.data_dir) / f"flight-{row.id}",
                    on_done=lambda result, fid=row.id, vid=vehicle_id: self._done(fid, vid, result),
                    airborne_handover=airborne_handover, plan_offset_s=plan_offset_s,
                    cleanup=self._restorer(vehicle_id, restore),
                )
            except BaseException:
                restore.close()
                raise
            self._flights[vehicle_id] = ActiveFlight(row.id, mission_id, vehicle_id,
                                                     float(body["duration_s"]), handle)
        handle.start()
        return row

    def _restorer(self, vehicle_id: int, stack: contextlib.ExitStack):  # noqa: ANN202 - () -> None
        def restore() -> None:
            try:
                stack.close()  # raised_limits' exit: write back and read back every raised parameter
            finally:
                with self._lock:
                    self._limits.pop(vehicle_id, None)

        return restore

    def resume(self, flight_id: int, *, time_scale: float | None, set_vehicle_limits: bool) -> Flight:
        """Fly the rest of held flight ``flight_id`` from where it stopped: a new flight that takes
        the vehicle over in the air and flies the plan split at the held plan time."""
        with self._sessions() as session:
            row = session.get(Flight, flight_id)
            if row is None:
                raise NotFound(f"no flight with id {flight_id}")
            plan = session.get(Plan, row.plan_id)
            if plan is None:
                raise Conflict(f"flight {flight_id}: its plan {row.plan_id} no longer exists")
            session.expunge(plan)
            session.expunge(row)
        if row.status != "held":
            raise Conflict(f"flight {flight_id} is {row.status}, not held: only a held flight can be resumed")
        full = PlanFile.model_validate(plan.body)
        offset = float((row.report or {}).get("plan_offset_s") or 0.0)
        flown = float(row.progress) * (full.duration_s - offset)
        resume_at = offset + flown
        if full.duration_s - resume_at < RESUME_MIN_REMAINING_S:
            raise Conflict(f"flight {flight_id} was held at plan time {resume_at:.2f} s of {full.duration_s:.2f} s: "
                           "nothing left to resume")
        rest = full.remainder(resume_at)
        return self.fly(
            mission_id=row.mission_id, vehicle_id=row.vehicle_id, plan=plan,
            time_scale=time_scale if time_scale is not None else row.time_scale, policy="hold",
            airborne_handover=True, set_vehicle_limits=set_vehicle_limits,
            plan_body=rest.model_dump(mode="json", exclude_none=True), plan_offset_s=resume_at,
            message=f"starting: resumes flight {flight_id} from plan time {resume_at:.2f} s",
        )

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
        if action == "hold":
            active.handle.hold()
        else:
            active.handle.abort()
        values: dict[str, Any] = {"message": f"{action} requested by the operator", "updated_at": utcnow()}
        if action == "hold":
            values["status"] = "holding"
        with self._sessions.begin() as session:
            session.execute(update(Flight).where(Flight.id == flight_id,
                                                 Flight.status.in_(ACTIVE_FLIGHT_STATES)).values(**values))
        with self._sessions() as session:
            return session.get(Flight, flight_id) or row

    def _persist_progress(self) -> None:
        """Every ``_PROGRESS_PERIOD_S``, write each active flight's phase and progress
        (here, never on the link's streamer thread, so a slow disk cannot delay a setpoint)."""
        written: dict[int, dict[str, Any]] = {}
        while not self._stop.wait(_PROGRESS_PERIOD_S):
            with self._lock:
                flights = list(self._flights.values())
            for active in flights:
                progress = active.handle.progress()
                if written.get(active.flight_id) == progress:
                    continue
                try:
                    self._progress(active.flight_id, progress)
                    written[active.flight_id] = progress
                except Exception:  # keep persisting the other flights; retry next period
                    log.exception("storing progress of flight %s failed", active.flight_id)

    def _progress(self, flight_id: int, progress: dict[str, Any]) -> None:
        # Conditional UPDATEs: a flight that finished meanwhile keeps its final status and message.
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

    def _done(self, flight_id: int, vehicle_id: int, result: flying.FlightResult) -> None:
        try:
            with self._sessions.begin() as session:
                row = session.get(Flight, flight_id)
                if row is not None:
                    row.status = result.status
                    row.message = result.message
                    row.report = result.report
                    row.progress = result.fraction
                    row.updated_at = utcnow()
        finally:
            with self._lock:
                active = self._flights.get(vehicle_id)
                if active is not None and active.flight_id == flight_id:
                    del self._flights[vehicle_id]

    # replanning ----------------------------------------------------------------------

    def on_job_finished(self, job_id: int) -> None:
        """Job-runner hook: a replan job with ``fly_vehicle_id`` flies its plan when it succeeded."""
        with self._sessions() as session:
            job = session.get(Job, job_id)
            if job is None or job.fly_vehicle_id is None or job.status != "succeeded" or job.plan_id is None:
                return
            plan = session.get(Plan, job.plan_id)
            if plan is None:
                return
            session.expunge(plan)
            mission_id, vehicle_id = job.mission_id, job.fly_vehicle_id
            time_scale = (job.options or {}).get("time_scale")
        # Not on this thread: it is the executor's callback thread, and a handover waits for
        # the current flight to end.
        threading.Thread(target=self._fly_replanned, name=f"replan-fly-{job_id}", daemon=True,
                         args=(job_id, mission_id, vehicle_id, plan, time_scale)).start()

    def _fly_replanned(self, job_id: int, mission_id: int, vehicle_id: int, plan: Plan,
                       time_scale: float | None) -> None:
        active = self.active(vehicle_id)
        airborne = active is not None or self.link(vehicle_id).state.armed
        note = "planned and flown"
        if active is not None:
            # Switch plans in the air: the current flight holds and ends (streaming stops, the
            # vehicle brakes in the hold mode), then the new flight takes the vehicle over there.
            active.handle.hold()
            if not active.handle.join(timeout_s=HANDOVER_JOIN_TIMEOUT_S):
                self._job_message(job_id, f"planned, not flown: flight {active.flight_id} did not end "
                                          f"within {HANDOVER_JOIN_TIMEOUT_S:.0f} s after hold")
                return
            note = f"planned and flown: flight {active.flight_id} held, the new flight took over in the air"
        try:
            row = self.fly(mission_id=mission_id, vehicle_id=vehicle_id, plan=plan, time_scale=time_scale,
                           policy="hold", airborne_handover=airborne)
        except (Conflict, Unavailable, NotFound) as exc:
            self._job_message(job_id, f"planned, but not flown: {exc}")
            return
        self._job_message(job_id, f"{note} (flight {row.id})")

    def _job_message(self, job_id: int, message: str) -> None:
        with self._sessions.begin() as session:
            row = session.get(Job, job_id)
            if row is not None:
                row.message = message


def _status_dict(link: VehicleLink) -> dict[str, Any]:
    s = link.state
    return {"flavor": s.flavor or "unknown", "mode": s.mode, "armed": s.armed,
            "altitude_m": None if s.altitude_m is None else round(s.altitude_m, 2)}
