"""Plans (plan file v1 or v2, or a team plan file), their picture (PNG) and their GeoJSON export (WGS-84).

Each is reachable by plan id (``/plans/{id}``, the job's ``result`` link) and as the
mission's current plan (``/missions/{id}/plan``: its latest of origin ``plan``).
``/missions/{id}/plans`` lists every plan of the mission, replans included.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from fastapi.responses import JSONResponse, Response
from sqlalchemy import select

from gcs.api import geo, pictures
from gcs.api.deps import (
    MissionId,
    PageDep,
    PlanId,
    SessionDep,
)
from gcs.api.errors import Conflict
from gcs.api.records import (
    latest_plan,
    mission_or_404,
    page_rows,
    plan_or_404,
    plan_or_409,
    plan_summary,
)
from gcs.api.schemas import ErrorOut, PlanPage
from gcs.db.models import Plan
from planner import PlanFile, TeamPlanFile, is_team_plan, plan_to_dict, team_plan_to_dict

router = APIRouter(tags=["plans"])

_ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorOut}, 409: {"model": ErrorOut}, 422: {"model": ErrorOut},
}
_PLAN: dict[int | str, dict[str, Any]] = {200: {"model": PlanFile}, **_ERRORS}


def _plan_file(plan: Plan) -> dict[str, Any]:
    # through the model: a plan stored before the certificate had accel_max_m_s2 gets it here
    if is_team_plan(plan.body):
        return team_plan_to_dict(TeamPlanFile.model_validate(plan.body))
    return plan_to_dict(PlanFile.model_validate(plan.body))


_PNG: dict[int | str, dict[str, Any]] = {200: {"content": {"image/png": {}}}, **_ERRORS}
_GEOJSON: dict[int | str, dict[str, Any]] = {200: {"content": {"application/geo+json": {}}}, **_ERRORS}


def _png(plan: Plan) -> Response:
    if is_team_plan(plan.body):
        raise Conflict(f"plan {plan.id} is a team plan: the service draws one vehicle's plan; read the team plan "
                       f"(GET /plans/{plan.id}) or its GeoJSON (GET /plans/{plan.id}/geojson, one line per vehicle)")
    return Response(pictures.plan_png(plan.planned_mission, plan.body), media_type="image/png")


def _geojson(plan: Plan) -> JSONResponse:
    if is_team_plan(plan.body):
        return JSONResponse(geo.team_plan_geojson(plan.planned_mission, plan.body, plan_id=plan.id),
                            media_type="application/geo+json")
    return JSONResponse(geo.plan_geojson(plan.planned_mission, plan.body, plan_id=plan.id),
                        media_type="application/geo+json")


@router.get("/plans/{plan_id}", responses=_PLAN)
def read_plan(plan_id: PlanId, session: SessionDep) -> dict[str, Any]:
    """The plan file of plan ``plan_id`` (v1, v2 for a composite plan, or a team plan file: every
    vehicle's plan and the separation certificate with each pair's minimum separation)."""
    return _plan_file(plan_or_404(session, plan_id))


@router.get("/plans/{plan_id}/picture.png", response_class=Response, responses=_PNG)
def plan_picture(plan_id: PlanId, session: SessionDep) -> Response:
    return _png(plan_or_404(session, plan_id))


@router.get("/plans/{plan_id}/geojson", response_class=JSONResponse, responses=_GEOJSON)
def plan_geojson(plan_id: PlanId, session: SessionDep) -> JSONResponse:
    """The trajectory in WGS-84 (lon, lat, alt), one per vehicle for a team plan; 409 when the
    mission has no ``frame.origin``."""
    return _geojson(plan_or_404(session, plan_id))


@router.get("/missions/{mission_id}/plans", response_model=PlanPage, responses=_ERRORS)
def list_mission_plans(mission_id: MissionId, session: SessionDep, page: PageDep) -> PlanPage:
    """Every plan of the mission, oldest first, with its origin (plan or replan) and vehicle,
    one page at a time; ``current_plan_id`` is the mission's whatever the page."""
    mission_or_404(session, mission_id)
    query = select(Plan).where(Plan.mission_id == mission_id).order_by(Plan.id)
    rows, total = page_rows(session, query, limit=page.limit, offset=page.offset)
    current = latest_plan(session, mission_id)
    return PlanPage(mission_id=mission_id, current_plan_id=current.id if current else None,
                    items=[plan_summary(p) for p in rows], total=total, limit=page.limit, offset=page.offset)


@router.get("/missions/{mission_id}/plan", responses=_PLAN)
def read_mission_plan(mission_id: MissionId, session: SessionDep) -> dict[str, Any]:
    """The mission's current plan file v1 (its latest of origin plan); 409 when it has not been planned."""
    mission_or_404(session, mission_id)
    return _plan_file(plan_or_409(session, mission_id))


@router.get("/missions/{mission_id}/plan/picture.png", response_class=Response, responses=_PNG)
def mission_plan_picture(mission_id: MissionId, session: SessionDep) -> Response:
    mission_or_404(session, mission_id)
    return _png(plan_or_409(session, mission_id))


@router.get("/missions/{mission_id}/plan/geojson", response_class=JSONResponse, responses=_GEOJSON)
def mission_plan_geojson(mission_id: MissionId, session: SessionDep) -> JSONResponse:
    mission_or_404(session, mission_id)
    return _geojson(plan_or_409(session, mission_id))
