"""Missions: create (mission file v1), list, read, delete; start a plan job."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Body, Response, status
from sqlalchemy import select

from gcs.api.deps import (
    FleetDep,
    MapsDep,
    MissionId,
    PageDep,
    PlanScope,
    RunnerDep,
    SessionDep,
)
from gcs.api.errors import Conflict, InvalidInput
from gcs.api.records import API, job_out, mission_or_404, mission_out, page_rows
from gcs.api.schemas import ErrorOut, JobOut, MissionImportIn, MissionOut, MissionPage
from gcs.db.models import Job, Mission
from gcs.mission_import import GeoSource, ImportRefused, import_mission
from planner import MissionError, parse_mission

router = APIRouter(prefix="/missions", tags=["missions"])

_ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorOut}, 409: {"model": ErrorOut}, 422: {"model": ErrorOut},
}

_EXAMPLE = {
    "name": "detection-2",
    "area": {"x_min_m": 0, "x_max_m": 200, "y_min_m": 0, "y_max_m": 200},
    "start": {"position_m": [5, 100], "heading_deg": 90},
    "goal": {"position_m": [195, 100]},
    "duration_s": 30,
    "target": {"kind": "beta", "center_m": [165, 165], "extent_m": [70, 70], "alpha": 3},
}


def validate_mission(body: Any) -> Any:
    """``parse_mission`` with its ``(field, reason)`` list turned into a 422."""
    try:
        return parse_mission(body)
    except MissionError as exc:
        errors = [{"field": f"body.{field}", "reason": reason} for field, reason in exc.errors]
        raise InvalidInput(f"invalid mission: {exc}", errors=errors) from None


@router.post("", status_code=status.HTTP_201_CREATED, response_model=MissionOut, responses=_ERRORS)
def create_mission(
    _who: PlanScope,
    session: SessionDep,
    response: Response,
    body: dict[str, Any] = Body(description="a mission file v1 (docs/formats.md#mission-file-v1)", examples=[_EXAMPLE]),  # noqa: B008
) -> MissionOut:
    """Store a mission after validating it as mission file v1 (422 naming the field otherwise)."""
    mission = validate_mission(body)
    row = Mission(name=mission.name, body=body)
    session.add(row)
    session.commit()
    response.headers["Location"] = f"{API}/missions/{row.id}"
    return mission_out(session, row)


@router.post("/import", status_code=status.HTTP_201_CREATED, response_model=MissionOut, responses=_ERRORS)
def import_mission_files(_who: PlanScope, session: SessionDep, response: Response, body: MissionImportIn) -> MissionOut:
    """Store a mission file v2 made from a search area and no-fly zones in WGS-84 (GeoJSON or KML).

    ``frame.origin`` is the area's centroid; the other blocks come from ``template``. Bad geometry
    (an empty or unreadable file, a feature that is not a polygon, coordinates out of range, a
    self-intersecting ring, a start outside the area or in a no-fly zone) is a 422 whose
    ``errors`` name the field (``body.area``, ``body.no_fly.1``, ``body.start``...); nothing is stored.
    """
    sources = [GeoSource(body.area.content, body.area.format, body.area.name or "area file", "area")]
    sources += [GeoSource(f.content, f.format, f.name or f"no-fly file {i}", f"no_fly.{i}")
                for i, f in enumerate(body.no_fly)]
    start = None if body.start is None else (body.start.lat_deg, body.start.lon_deg)
    try:
        mission_body = import_mission(sources[0], sources[1:], template=body.template, name=body.name,
                                      start_lat_lon=start, duration_s=body.duration_s)
    except ImportRefused as exc:
        errors = [{"field": f"body.{field}", "reason": reason} for field, reason in exc.errors]
        raise InvalidInput(f"invalid import: {exc}", errors=errors) from None
    row = Mission(name=mission_body["name"], body=mission_body)
    session.add(row)
    session.commit()
    response.headers["Location"] = f"{API}/missions/{row.id}"
    return mission_out(session, row)


@router.get("", response_model=MissionPage, responses={422: {"model": ErrorOut}})
def list_missions(session: SessionDep, page: PageDep) -> MissionPage:
    """The stored missions, oldest first, one page (``?limit=&offset=``) at a time."""
    rows, total = page_rows(session, select(Mission).order_by(Mission.id), limit=page.limit, offset=page.offset)
    return MissionPage(items=[mission_out(session, m) for m in rows], total=total,
                       limit=page.limit, offset=page.offset)


@router.get("/{mission_id}", response_model=MissionOut, responses=_ERRORS)
def read_mission(mission_id: MissionId, session: SessionDep) -> MissionOut:
    return mission_out(session, mission_or_404(session, mission_id))


@router.delete("/{mission_id}", status_code=status.HTTP_204_NO_CONTENT, responses=_ERRORS)
def delete_mission(mission_id: MissionId, _who: PlanScope, session: SessionDep, fleet: FleetDep, maps: MapsDep,
                   runner: RunnerDep) -> Response:
    """Delete a mission with its plans, jobs, scans and maps; 409 while it is being flown.
    Its unfinished plan jobs are cancelled first (their workers stop)."""
    mission = mission_or_404(session, mission_id)
    busy = fleet.active_flight_for_mission(mission_id)
    if busy is not None:
        raise Conflict(f"mission {mission_id} is being flown (flight {busy}): abort it first")
    runner.cancel_mission(mission_id)
    session.delete(mission)
    session.commit()
    maps.forget(mission_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.post("/{mission_id}/plan", status_code=status.HTTP_202_ACCEPTED, response_model=JobOut,
             responses=_ERRORS)
def plan_mission(mission_id: MissionId, _who: PlanScope, session: SessionDep, runner: RunnerDep, response: Response) -> JobOut:
    """Start planning the mission in the background; poll the returned job. A mission with a team
    is planned jointly: the job's plan is a team plan (every vehicle's plan and the separation
    certificate), flown with ``POST /team-flights``."""
    mission = mission_or_404(session, mission_id)
    job = Job(mission_id=mission.id, kind="plan", status="queued", request=mission.body,
              message="queued", replica_id=runner.replica_id)  # owned from its first commit
    session.add(job)
    session.commit()
    runner.submit(job.id, mission.body)
    response.headers["Location"] = f"{API}/jobs/{job.id}"
    return job_out(job)
