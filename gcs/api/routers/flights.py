"""Flights: fly a planned mission on a vehicle, hold, abort; replan from the current state.

Every endpoint here that commands a vehicle needs the API token.
"""

from __future__ import annotations

import math
from typing import Any

from fastapi import APIRouter, Query, Response, status
from sqlalchemy import select

from gcs.api.deps import (
    FleetDep,
    FlightId,
    MapsDep,
    MissionId,
    PageDep,
    PilotScope,
    PlanScope,
    RunnerDep,
    SessionDep,
    SettingsDep,
    require_also,
)
from gcs.api.errors import Conflict, NotFound
from gcs.api.records import (
    API,
    flight_out,
    flight_replans,
    job_out,
    mission_or_404,
    page_rows,
    plan_to_fly,
)
from gcs.api.replan import replan_mission
from gcs.api.routers.missions import validate_mission
from gcs.api.schemas import (
    MAX_ID,
    ErrorOut,
    FlightIn,
    FlightOut,
    FlightPage,
    JobOut,
    ReplanIn,
    ReplanSettingsIn,
    ResumeIn,
)
from gcs.db.models import Flight, Job, Plan, Vehicle
from planner import PlanFile, endurance_refusal, is_team_plan, recheck_plan

router = APIRouter(tags=["flights"])

_ERRORS: dict[int | str, dict[str, Any]] = {
    401: {"model": ErrorOut}, 404: {"model": ErrorOut}, 409: {"model": ErrorOut},
    422: {"model": ErrorOut}, 503: {"model": ErrorOut},
}


@router.post("/flights", status_code=status.HTTP_201_CREATED, response_model=FlightOut, responses=_ERRORS)
def fly(body: FlightIn, _who: PilotScope, session: SessionDep, fleet: FleetDep, maps: MapsDep,
        response: Response) -> FlightOut:
    """Fly a plan of the mission on the vehicle: ``plan_id``, or by default the mission's current
    plan (its latest of origin plan; a replan made for another vehicle never flies here).

    409: unplanned mission, busy vehicle, a plan whose duration and way home exceed the mission's
    ``vehicle.endurance_s`` less ``reserve_s`` (the message names every number), or a plan beyond
    the vehicle's own limits (the message names the parameter and both values) unless
    ``set_vehicle_limits`` raises them for the flight.
    ``adaptive``: the vehicle's process replans the flight from the mission's map, which it is
    sent after every scan posted (422 when the mission has no target or ``replan`` is out of bounds).
    """
    mission_or_404(session, body.mission_id)
    if session.get(Vehicle, body.vehicle_id) is None:
        raise NotFound(f"no vehicle with id {body.vehicle_id}")
    plan = plan_to_fly(session, mission_id=body.mission_id, vehicle_id=body.vehicle_id, plan_id=body.plan_id)
    if is_team_plan(plan.body):
        raise Conflict(f"plan {plan.id} of mission {body.mission_id} is a team plan: fly it on every team vehicle "
                       f"with POST {API}/team-flights")
    planned, plan_file = validate_mission(plan.planned_mission), PlanFile.model_validate(plan.body)
    short = endurance_refusal(planned, plan_file)
    if short is not None:
        raise Conflict(f"plan {plan.id} does not fit the vehicle's endurance: {short}")
    check = recheck_plan(planned, plan_file)  # the stored certificate is a claim: recompute it before take-off
    if check.differences:
        raise Conflict(f"plan {plan.id} does not hold what its certificate claims against its mission: "
                       f"{'; '.join(check.differences)}")
    session.close()  # the vehicle's checks take seconds: give the connection back first
    adaptive = None
    if body.adaptive:
        adaptive = {**(body.replan or ReplanSettingsIn()).request(), "map": maps.get(body.mission_id).pmap.flat}
    row = fleet.fly(mission_id=body.mission_id, vehicle_id=body.vehicle_id, plan=plan,
                    time_scale=body.time_scale, policy=body.policy, airborne_handover=body.airborne,
                    set_vehicle_limits=body.set_vehicle_limits, adaptive=adaptive)
    response.headers["Location"] = f"{API}/flights/{row.id}"
    return flight_out(row)


@router.get("/flights", response_model=FlightPage, responses={422: {"model": ErrorOut}})
def list_flights(session: SessionDep, page: PageDep,
                 mission_id: int | None = Query(default=None, ge=1, le=MAX_ID)) -> FlightPage:  # noqa: B008
    """Every flight, oldest first (``?mission_id=`` filters), one page at a time; an adaptive
    flight's replans are left out here (read the flight for them)."""
    query = select(Flight).order_by(Flight.id)
    if mission_id is not None:
        query = query.where(Flight.mission_id == mission_id)
    rows, total = page_rows(session, query, limit=page.limit, offset=page.offset)
    return FlightPage(items=[flight_out(f) for f in rows], total=total, limit=page.limit, offset=page.offset)


@router.get("/flights/{flight_id}", response_model=FlightOut, responses=_ERRORS)
def read_flight(flight_id: FlightId, session: SessionDep) -> FlightOut:
    row = session.get(Flight, flight_id)
    if row is None:
        raise NotFound(f"no flight with id {flight_id}")
    return flight_out(row, flight_replans(session, flight_id) if row.adaptive is not None else None)


@router.post("/flights/{flight_id}/hold", response_model=FlightOut, responses=_ERRORS)
def hold(flight_id: FlightId, _who: PilotScope, fleet: FleetDep) -> FlightOut:
    """Stop streaming and command the vehicle to hold where it is."""
    return flight_out(fleet.command(flight_id, "hold"))


@router.post("/flights/{flight_id}/resume", status_code=status.HTTP_201_CREATED, response_model=FlightOut,
             responses=_ERRORS)
def resume(flight_id: FlightId, _who: PilotScope, fleet: FleetDep, response: Response,
           body: ResumeIn | None = None) -> FlightOut:
    """Continue a held flight from where it stopped: a new flight that takes the vehicle over in
    the air and flies the rest of the plan (409 unless the flight is ``held``)."""
    body = body or ResumeIn()
    row = fleet.resume(flight_id, time_scale=body.time_scale, set_vehicle_limits=body.set_vehicle_limits)
    response.headers["Location"] = f"{API}/flights/{row.id}"
    return flight_out(row)


@router.post("/flights/{flight_id}/abort", response_model=FlightOut, responses=_ERRORS)
def abort(flight_id: FlightId, _who: PilotScope, fleet: FleetDep) -> FlightOut:
    """Stop streaming and command the flight's policy mode (hold or RTL)."""
    return flight_out(fleet.command(flight_id, "abort"))


@router.post("/flights/{flight_id}/rtl", response_model=FlightOut, responses=_ERRORS)
def rtl(flight_id: FlightId, _who: PilotScope, fleet: FleetDep) -> FlightOut:
    """Abort the flight (streaming stops), then command its vehicle to return to launch; answered
    once the vehicle is in its RTL mode (409 when the flight is not active or the vehicle refuses)."""
    return flight_out(fleet.rtl(flight_id))


@router.post("/missions/{mission_id}/replan", status_code=status.HTTP_202_ACCEPTED, response_model=JobOut,
             responses=_ERRORS)
def replan(
    mission_id: MissionId,
    body: ReplanIn,
    session: SessionDep,
    fleet: FleetDep,
    maps: MapsDep,
    runner: RunnerDep,
    settings: SettingsDep,
    response: Response,
    who: PlanScope,
) -> JobOut:
    """Plan again from the vehicle's current state and the current map (a background job).

    The new mission: start = the vehicle's position and heading, target = the map
    (``kind: grid``), duration = ``duration_s`` or what remains of the vehicle's flight.
    With ``fly: true`` (scope ``pilot`` as well) the new plan is flown on the vehicle when ready.
    """
    if body.fly:
        require_also(who, "pilot")
    mission = mission_or_404(session, mission_id)
    if session.get(Vehicle, body.vehicle_id) is None:
        raise NotFound(f"no vehicle with id {body.vehicle_id}")
    if isinstance(mission.body, dict) and mission.body.get("team") is not None:
        return _team_replan(mission_id, mission.body, body, session, fleet, maps, runner, response)
    position, heading = fleet.pose(body.vehicle_id)
    duration = body.duration_s
    if duration is None:
        active = fleet.active(body.vehicle_id)
        if active is None or active.mission_id != mission_id:
            raise Conflict(
                f"vehicle {body.vehicle_id} is not flying mission {mission_id}: give duration_s"
            )
        duration = active.plan_duration_s - active.elapsed_plan_s()
        if not math.isfinite(duration) or duration < 1.0:
            raise Conflict(f"only {duration:.1f} s of the flight remain: give duration_s to plan more")
    live = maps.get(mission_id)
    new_mission = replan_mission(mission.body, position_m=position, heading_deg=heading,
                                 duration_s=duration, values=live.pmap.flat.tolist())
    validate_mission(new_mission)
    options = {"time_scale": body.time_scale} if body.time_scale is not None else {}
    job = Job(mission_id=mission_id, kind="replan", status="queued", request=new_mission,
              message="queued", vehicle_id=body.vehicle_id,
              fly_vehicle_id=body.vehicle_id if body.fly else None, options=options,
              replica_id=runner.replica_id)  # owned from its first commit
    session.add(job)
    session.commit()
    runner.submit(job.id, new_mission)
    response.headers["Location"] = f"{API}/jobs/{job.id}"
    return job_out(job)


def _team_replan(mission_id: int, team_mission: dict[str, Any], body: ReplanIn, session: SessionDep, fleet: FleetDep,
                 maps: MapsDep, runner: RunnerDep, response: Response) -> JobOut:
    """A team member's replan (a background job): from where the vehicle flies its part of the
    team plan, for the rest of it, on what the others leave of the map and fenced off their paths
    (``planner.team_replan_mission``); the job's plan is the rest of the team plan with this
    member replanned, every pair certified again (``planner.splice_member_replan``), and the job
    fails naming the pair when the replan is not certified apart from the others."""
    from planner import TeamPlanFile, parse_mission, team_replan_mission

    if body.fly:
        raise Conflict("a team member's replan through this route is certified and stored, not flown: leave fly "
                       "out; to replan members in flight, fly the team with \"adaptive\": true (POST /team-flights), "
                       "which certifies each replan against the others before splicing it")
    if body.duration_s is not None:
        raise Conflict("a team replan lasts the rest of the team plan: leave duration_s out")
    active = fleet.active(body.vehicle_id)
    row = None if active is None else session.get(Flight, active.flight_id)
    if active is None or row is None or active.mission_id != mission_id or row.team_member is None:
        raise Conflict(f"vehicle {body.vehicle_id} is not flying mission {mission_id}'s team plan: a team replan "
                       "starts from where a member flies")
    team_plan = session.get(Plan, row.plan_id)
    if team_plan is None or not is_team_plan(team_plan.body):
        raise Conflict(f"flight {row.id} flies plan {row.plan_id}, not a team plan")
    team = TeamPlanFile.model_validate(team_plan.body)
    at_s = team.duration_s - active.plan_duration_s + active.elapsed_plan_s()  # the team's plan time now
    if not team.duration_s - at_s >= 1.0:
        raise Conflict(f"only {team.duration_s - at_s:.1f} s of the team plan remain: nothing to replan")
    position, heading = fleet.pose(body.vehicle_id)
    whole = parse_mission(team_mission)
    names = [v.name for v in team.vehicles]
    member = whole.member(names.index(row.team_member)).model_dump(mode="json", exclude_none=True)
    live = maps.get(mission_id)
    alone = replan_mission(member, position_m=position, heading_deg=heading, duration_s=team.duration_s - at_s,
                           values=live.pmap.flat.tolist())
    try:
        searching, note = team_replan_mission(whole, team, row.team_member, parse_mission(alone), at_s=at_s)
    except ValueError as exc:
        raise Conflict(f"no team replan of {row.team_member}: {exc}") from None
    request = searching.model_dump(mode="json", exclude_none=True)
    validate_mission(request)
    options = {"team": {"plan_id": team_plan.id, "member": row.team_member, "at_s": at_s, "note": note}}
    job = Job(mission_id=mission_id, kind="replan", status="queued", request=request,
              message=f"queued: {row.team_member} from team plan time {at_s:.2f} s, {note}",
              vehicle_id=body.vehicle_id, options=options, replica_id=runner.replica_id)
    session.add(job)
    session.commit()
    runner.submit(job.id, request)
    response.headers["Location"] = f"{API}/jobs/{job.id}"
    return job_out(job)
