"""Lookups shared by the routers: fetch-or-404 and row -> schema conversions."""

from __future__ import annotations

from collections.abc import Sequence
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import Select, func, select
from sqlalchemy.orm import Session

from gcs.api.errors import Conflict, InvalidInput, NotFound
from gcs.api.schemas import FlightAdaptiveOut, FlightOut, JobOut, MissionOut, PlanSummary, ReplanOut
from gcs.db.models import Flight, Job, Mission, Plan, Replan
from planner import TeamPlanFile, is_team_plan, parse_mission

API = "/api/v1"


def utc(moment: datetime) -> datetime:
    """SQLite returns naive datetimes; every stored time is UTC."""
    return moment if moment.tzinfo is not None else moment.replace(tzinfo=UTC)


def page_rows(session: Session, query: Select[Any], *, limit: int, offset: int) -> tuple[Sequence[Any], int]:
    """Rows ``offset`` to ``offset + limit - 1`` of ``query`` (ordered by the caller), and
    how many rows the whole query has."""
    total = session.scalar(select(func.count()).select_from(query.order_by(None).subquery()))
    return session.scalars(query.limit(limit).offset(offset)).all(), int(total or 0)


def mission_or_404(session: Session, mission_id: int) -> Mission:
    mission = session.get(Mission, mission_id)
    if mission is None:
        raise NotFound(f"no mission with id {mission_id}")
    return mission


def latest_plan(session: Session, mission_id: int) -> Plan | None:
    """The mission's current plan: its latest of origin ``plan`` (a replan, made from one
    vehicle's state, never becomes the mission's plan)."""
    return session.scalars(
        select(Plan).where(Plan.mission_id == mission_id, Plan.origin == "plan")
        .order_by(Plan.id.desc()).limit(1)
    ).first()


def plan_or_409(session: Session, mission_id: int) -> Plan:
    """The mission's current plan (:func:`latest_plan`); 409 naming what to do when it has none."""
    plan = latest_plan(session, mission_id)
    if plan is None:
        raise Conflict(
            f"mission {mission_id} has no plan yet: POST {API}/missions/{mission_id}/plan "
            "and wait for the job to succeed"
        )
    return plan


def plan_or_404(session: Session, plan_id: int) -> Plan:
    plan = session.get(Plan, plan_id)
    if plan is None:
        raise NotFound(f"no plan with id {plan_id}")
    return plan


def plan_to_fly(session: Session, *, mission_id: int, vehicle_id: int, plan_id: int | None) -> Plan:
    """The plan a new flight of ``mission_id`` on ``vehicle_id`` flies.

    Default: the mission's current plan (409 when it has none). A named ``plan_id`` must
    belong to the mission (422 otherwise), and a replan only flies on the vehicle it was
    planned for: it starts from that vehicle's position (409 otherwise).
    """
    if plan_id is None:
        return plan_or_409(session, mission_id)
    plan = plan_or_404(session, plan_id)
    if plan.mission_id != mission_id:
        raise InvalidInput(
            f"plan {plan_id} belongs to mission {plan.mission_id}, not mission {mission_id}",
            errors=[{"field": "body.plan_id", "reason": f"not a plan of mission {mission_id}"}])
    if plan.origin == "replan" and plan.vehicle_id != vehicle_id:
        raise Conflict(f"plan {plan_id} is a replan made from vehicle {plan.vehicle_id}'s state: "
                       f"it cannot fly on vehicle {vehicle_id}")
    return plan


def member_plan(plan: Plan, name: str) -> Plan:
    """Team vehicle ``name``'s part of team plan ``plan``, as a plan of its own (not stored): its
    plan file and its single-vehicle mission, under the team plan's id (the plan its flight flies)."""
    team = TeamPlanFile.model_validate(plan.body)
    names = [v.name for v in team.vehicles]
    if name not in names:
        raise Conflict(f"plan {plan.id} has no team vehicle {name!r}; its vehicles are {names}")
    mission = parse_mission(plan.planned_mission)
    own = team.plan_of(name)
    return Plan(id=plan.id, mission_id=plan.mission_id, job_id=plan.job_id, origin=plan.origin,
                planned_mission=mission.member(names.index(name)).model_dump(mode="json", exclude_none=True),
                body=own.model_dump(mode="json", exclude_none=True), objective=own.objective,
                feasible=bool(own.feasible and team.feasible), created_at=plan.created_at)


def plan_summary(plan: Plan) -> PlanSummary:
    return PlanSummary(
        id=plan.id, mission_id=plan.mission_id, origin=plan.origin,
        kind="team" if is_team_plan(plan.body) else "plan",
        vehicle_id=plan.vehicle_id, job_id=plan.job_id, created_at=utc(plan.created_at),
        objective=plan.objective, feasible=plan.feasible,
        links={"self": f"{API}/plans/{plan.id}", "picture": f"{API}/plans/{plan.id}/picture.png",
               "geojson": f"{API}/plans/{plan.id}/geojson"},
    )


def mission_out(session: Session, mission: Mission) -> MissionOut:
    plan = latest_plan(session, mission.id)
    base = f"{API}/missions/{mission.id}"
    return MissionOut(
        id=mission.id, name=mission.name, created_at=utc(mission.created_at), mission=mission.body,
        plan_id=plan.id if plan else None,
        links={"self": base, "plan": f"{base}/plan", "plans": f"{base}/plans", "map": f"{base}/map",
               "scans": f"{base}/scans"},
    )


def job_out(job: Job) -> JobOut:
    return JobOut(
        id=job.id, mission_id=job.mission_id, kind=job.kind, status=job.status,
        progress=job.progress, message=job.message, plan_id=job.plan_id,
        result=f"{API}/plans/{job.plan_id}" if job.plan_id is not None else None,
        fly_vehicle_id=job.fly_vehicle_id, created_at=utc(job.created_at), updated_at=utc(job.updated_at),
    )


def flight_out(flight: Flight, replans: list[Replan] | None = None) -> FlightOut:
    """The flight; an adaptive one with its settings, and its ``replans`` rows when given."""
    adaptive = None
    if flight.adaptive is not None:
        adaptive = FlightAdaptiveOut(settings=flight.adaptive.get("settings") or {},
                                     tolerance=flight.adaptive.get("tolerance") or {},
                                     team=bool(flight.adaptive.get("team")),
                                     replans=None if replans is None else [replan_out(r) for r in replans])
    return FlightOut(
        id=flight.id, mission_id=flight.mission_id, plan_id=flight.plan_id, vehicle_id=flight.vehicle_id,
        status=flight.status, message=flight.message, progress=flight.progress,
        time_scale=flight.time_scale, report=flight.report, adaptive=adaptive, vehicle_setup=flight.vehicle_setup,
        team_flight_id=flight.team_flight_id, team_member=flight.team_member,
        created_at=utc(flight.created_at), updated_at=utc(flight.updated_at),
    )


def flight_replans(session: Session, flight_id: int) -> list[Replan]:
    return list(session.scalars(select(Replan).where(Replan.flight_id == flight_id).order_by(Replan.seq)).all())


def replan_out(row: Replan) -> ReplanOut:
    r = row.record
    return ReplanOut(seq=row.seq, reason=row.reason, accepted=row.accepted, certified=bool(r.get("certified")),
                     message=str(r.get("message", "")), j_before=r.get("j_before"), j_after=r.get("j_after"),
                     elapsed_s=r.get("elapsed_s"), join_time_s=row.join_time_s, join_mode=r.get("join_mode"),
                     record=r)
