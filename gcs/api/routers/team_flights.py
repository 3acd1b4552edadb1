"""Team flights: fly a team plan on several vehicles at once; hold, resume, abort, RTL them all.

Each member is an ordinary flight (``/flights/{id}``: hold, resume, abort, RTL one vehicle);
the work is in :mod:`gcs.api.teams`.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Query, Response, status
from sqlalchemy import select

from gcs.api import teams
from gcs.api.deps import (
    FleetDep,
    MapsDep,
    PageDep,
    PilotScope,
    ServicesDep,
    SessionDep,
    TeamFlightId,
)
from gcs.api.records import API, page_rows
from gcs.api.schemas import (
    MAX_ID,
    ErrorOut,
    TeamCommandOut,
    TeamFlightIn,
    TeamFlightOut,
    TeamFlightPage,
    TeamResumeIn,
)
from gcs.db.models import TeamFlight

router = APIRouter(prefix="/team-flights", tags=["team flights"])

_ERRORS: dict[int | str, dict[str, Any]] = {
    401: {"model": ErrorOut}, 404: {"model": ErrorOut}, 409: {"model": ErrorOut},
    422: {"model": ErrorOut}, 503: {"model": ErrorOut},
}


@router.post("", status_code=status.HTTP_201_CREATED, response_model=TeamFlightOut, responses=_ERRORS)
def fly_team(body: TeamFlightIn, _who: PilotScope, services: ServicesDep, fleet: FleetDep, maps: MapsDep,
             response: Response) -> TeamFlightOut:
    """Fly the mission's team plan: one flight per team vehicle, each on the registered vehicle
    ``vehicles`` names for it, each in its own vehicle process.

    Refused, with nothing started: 404 for an unknown mission or vehicle; 422 for a name not in
    the team, a team vehicle without a vehicle, or a vehicle listed twice; 409 for a plan that is
    not a team plan or not certified feasible, a busy vehicle, or a vehicle whose plan does not fit
    its endurance or its limits (unless ``set_vehicle_limits``). Every message names the team vehicle.
    ``adaptive``: every member replans in flight on the mission's map, each replan certified
    against the others' committed plans before it is spliced in (:mod:`gcs.adaptive.team`).
    """
    adaptive = None
    if body.adaptive:
        adaptive = {**body.replan_request(), "map": maps.get(body.mission_id).pmap.flat}
    row = teams.start_team_flight(services.sessions, fleet, body, adaptive=adaptive)
    response.headers["Location"] = f"{API}/team-flights/{row.id}"
    with services.sessions() as session:
        return teams.team_out(session, teams.team_or_404(session, row.id), fleet.snapshot())


@router.get("", response_model=TeamFlightPage, responses={422: {"model": ErrorOut}})
def list_team_flights(session: SessionDep, page: PageDep, fleet: FleetDep,
                      mission_id: int | None = Query(default=None, ge=1, le=MAX_ID)) -> TeamFlightPage:  # noqa: B008
    """Every team flight, oldest first (``?mission_id=`` filters), one page at a time."""
    query = select(TeamFlight).order_by(TeamFlight.id)
    if mission_id is not None:
        query = query.where(TeamFlight.mission_id == mission_id)
    rows, total = page_rows(session, query, limit=page.limit, offset=page.offset)
    live = fleet.snapshot()
    return TeamFlightPage(items=[teams.team_out(session, r, live) for r in rows], total=total,
                          limit=page.limit, offset=page.offset)


@router.get("/{team_flight_id}", response_model=TeamFlightOut, responses=_ERRORS)
def read_team_flight(team_flight_id: TeamFlightId, session: SessionDep, fleet: FleetDep) -> TeamFlightOut:
    """The team flight, its status from its members' flights, and each member's flight."""
    return teams.team_out(session, teams.team_or_404(session, team_flight_id), fleet.snapshot())


@router.post("/{team_flight_id}/hold", response_model=TeamCommandOut, responses=_ERRORS)
def hold_team(team_flight_id: TeamFlightId, _who: PilotScope, services: ServicesDep, fleet: FleetDep) -> TeamCommandOut:
    """Hold every active member (streaming stops, each vehicle holds where it is)."""
    return teams.command_team(services.sessions, fleet, team_flight_id, "hold")


@router.post("/{team_flight_id}/resume", response_model=TeamCommandOut, responses=_ERRORS)
def resume_team(team_flight_id: TeamFlightId, _who: PilotScope, services: ServicesDep, fleet: FleetDep,
                body: TeamResumeIn | None = None) -> TeamCommandOut:
    """Resume every held member from where it stopped (a new flight each, taken over in the air)."""
    body = body or TeamResumeIn()
    return teams.command_team(services.sessions, fleet, team_flight_id, "resume", time_scale=body.time_scale,
                              set_vehicle_limits=body.set_vehicle_limits)


@router.post("/{team_flight_id}/abort", response_model=TeamCommandOut, responses=_ERRORS)
def abort_team(team_flight_id: TeamFlightId, _who: PilotScope, services: ServicesDep, fleet: FleetDep) -> TeamCommandOut:
    """Abort every active member (streaming stops, the team flight's policy mode)."""
    return teams.command_team(services.sessions, fleet, team_flight_id, "abort")


@router.post("/{team_flight_id}/rtl", response_model=TeamCommandOut, responses=_ERRORS)
def rtl_team(team_flight_id: TeamFlightId, _who: PilotScope, services: ServicesDep, fleet: FleetDep) -> TeamCommandOut:
    """Return every vehicle of the team to launch: active members are aborted then commanded to
    RTL; a member whose flight ended with its vehicle still armed is commanded to RTL."""
    return teams.command_team(services.sessions, fleet, team_flight_id, "rtl")
