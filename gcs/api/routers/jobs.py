"""Plan jobs: read one, list a mission's."""

from __future__ import annotations

from fastapi import APIRouter, Query
from sqlalchemy import select

from gcs.api.deps import (
    JobId,
    SessionDep,
)
from gcs.api.errors import NotFound
from gcs.api.records import job_out
from gcs.api.schemas import MAX_ID, ErrorOut, JobOut
from gcs.db.models import Job

router = APIRouter(prefix="/jobs", tags=["jobs"])


@router.get("", response_model=list[JobOut])
def list_jobs(session: SessionDep, mission_id: int | None = Query(default=None, ge=1, le=MAX_ID)) -> list[JobOut]:  # noqa: B008
    query = select(Job).order_by(Job.id)
    if mission_id is not None:
        query = query.where(Job.mission_id == mission_id)
    return [job_out(j) for j in session.scalars(query).all()]


@router.get("/{job_id}", response_model=JobOut, responses={404: {"model": ErrorOut}})
def read_job(job_id: JobId, session: SessionDep) -> JobOut:
    job = session.get(Job, job_id)
    if job is None:
        raise NotFound(f"no job with id {job_id}")
    return job_out(job)
