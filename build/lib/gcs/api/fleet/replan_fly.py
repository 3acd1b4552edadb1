"""Flights that follow other flights: a replan flown when its job succeeds, a held flight resumed."""

from __future__ import annotations

import threading
from typing import Any, Protocol

from sqlalchemy.orm import Session, sessionmaker

from gcs.api.errors import Conflict, InvalidInput, NotFound, Unavailable
from gcs.api.fleet.writer import FlightWriter
from gcs.api.records import member_plan
from gcs.api.schemas import VehicleStateOut
from gcs.db.models import Flight, Job, Plan
from planner import PlanFile

HANDOVER_JOIN_TIMEOUT_S = 15.0  # how long a hold waits for the vehicle's current flight to end
RESUME_MIN_REMAINING_S = 0.5


class FlightOnVehicle(Protocol):
    """The flight a vehicle is flying, as these handovers see it."""

    flight_id: int
    ended: threading.Event


class Fleet(Protocol):
    """What a flight that follows another needs of the fleet; :class:`gcs.api.fleet.core.Fleet`
    passes itself (this module does not import it: the core imports this one)."""

    writer: FlightWriter

    def active(self, vehicle_id: int) -> FlightOnVehicle | None: ...

    def state(self, vehicle_id: int) -> VehicleStateOut: ...

    def command(self, flight_id: int, action: str) -> Flight: ...

    def fly(self, *, mission_id: int, vehicle_id: int, plan: Plan, time_scale: float | None,
            policy: str, airborne_handover: bool = False) -> Flight: ...


def on_job_finished(fleet: Fleet, sessions: sessionmaker[Session], job_id: int) -> None:
    """A replan job with ``fly_vehicle_id`` flies its plan when it succeeded."""
    with sessions() as session:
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
    threading.Thread(target=_fly_replanned, name=f"replan-fly-{job_id}", daemon=True,
                     args=(fleet, job_id, mission_id, vehicle_id, plan, time_scale)).start()


def _fly_replanned(fleet: Fleet, job_id: int, mission_id: int, vehicle_id: int, plan: Plan,
                   time_scale: float | None) -> None:
    active = fleet.active(vehicle_id)
    try:
        airborne = active is not None or fleet.state(vehicle_id).armed
    except (NotFound, Unavailable) as exc:
        fleet.writer.job_message(job_id, f"planned, but not flown: {exc}")
        return
    note = "planned and flown"
    if active is not None:
        # Switch plans in the air: the current flight holds and ends (streaming stops, the
        # vehicle brakes in the hold mode), then the new flight takes the vehicle over there.
        try:
            fleet.command(active.flight_id, "hold")
        except (Conflict, Unavailable, NotFound):
            pass  # it ended meanwhile
        if not active.ended.wait(HANDOVER_JOIN_TIMEOUT_S):
            fleet.writer.job_message(job_id, f"planned, not flown: flight {active.flight_id} did not end "
                                             f"within {HANDOVER_JOIN_TIMEOUT_S:.0f} s after hold")
            return
        note = f"planned and flown: flight {active.flight_id} held, the new flight took over in the air"
    try:
        row = fleet.fly(mission_id=mission_id, vehicle_id=vehicle_id, plan=plan, time_scale=time_scale,
                        policy="hold", airborne_handover=airborne)
    except (Conflict, Unavailable, NotFound, InvalidInput) as exc:
        fleet.writer.job_message(job_id, f"planned, but not flown: {exc}")
        return
    fleet.writer.job_message(job_id, f"{note} (flight {row.id})")


def resume_args(sessions: sessionmaker[Session], flight_id: int) -> dict[str, Any]:
    """The :meth:`Fleet.fly` arguments that fly the rest of held flight ``flight_id`` from where
    it stopped: a new flight taking the vehicle over in the air, on the plan split at the held time."""
    with sessions() as session:
        row = session.get(Flight, flight_id)
        if row is None:
            raise NotFound(f"no flight with id {flight_id}")
        plan = session.get(Plan, row.plan_id)
        if plan is None:
            raise Conflict(f"flight {flight_id}: its plan {row.plan_id} no longer exists")
        session.expunge(plan)
        session.expunge(row)
    team = None
    if row.team_flight_id is not None and row.team_member is not None:  # a team's member flight stays one
        team = (row.team_flight_id, row.team_member)
        plan = member_plan(plan, row.team_member)
    if row.status != "held":
        raise Conflict(f"flight {flight_id} is {row.status}, not held: only a held flight can be resumed")
    if row.adaptive is not None:
        raise Conflict(f"flight {flight_id} was adaptive: its plan was rewritten in flight, so the stored plan "
                       "is not what it flew; start a new adaptive flight (airborne: true) or replan it "
                       f"(POST /missions/{row.mission_id}/replan with fly: true)")
    full = PlanFile.model_validate(plan.body)
    offset = float((row.report or {}).get("plan_offset_s") or 0.0)
    resume_at = offset + float(row.progress) * (full.duration_s - offset)
    if full.duration_s - resume_at < RESUME_MIN_REMAINING_S:
        raise Conflict(f"flight {flight_id} was held at plan time {resume_at:.2f} s of {full.duration_s:.2f} s: "
                       "nothing left to resume")
    rest = full.remainder(resume_at)
    return {"mission_id": row.mission_id, "vehicle_id": row.vehicle_id, "plan": plan,
            "time_scale": row.time_scale, "policy": "hold", "airborne_handover": True,
            "plan_body": rest.model_dump(mode="json", exclude_none=True), "plan_offset_s": resume_at, "team": team,
            "message": f"starting: resumes flight {flight_id} from plan time {resume_at:.2f} s"}
