"""Plan jobs: read one, list a mission's, cancel one."""

from __future__ import annotations

from fastapi import APIRouter, Query
from sqlalchemy import select

from gcs.api.deps import (
    JobId,
    PageDep,
    PlanScope,
    RunnerDep,
    SessionDep,
)
from gcs.api.errors import Conflict, NotFound
from gcs.api.records import job_out, page_rows
from gcs.api.schemas import MAX_ID, ErrorOut, JobOut, JobPage
from gcs.db.engine import ACTIVE_JOB_STATES
from gcs.db.models import Job

router = APIRouter(prefix="/jobs", tags=["jobs"])

_CANCEL_ERRORS: dict[int | str, dict] = {404: {"model": ErrorOut}, 409: {"model": ErrorOut}}


@router.get("", response_model=JobPage, responses={422: {"model": ErrorOut}})
def list_jobs(session: SessionDep, page: PageDep,
              mission_id: int | None = Query(default=None, ge=1, le=MAX_ID)) -> JobPage:  # noqa: B008
    """Every job, oldest first (``?mission_id=`` filters), one page at a time."""
    query = select(Job).order_by(Job.id)
    if mission_id is not None:
        query = query.where(Job.mission_id == mission_id)
    rows, total = page_rows(session, query, limit=page.limit, offset=page.offset)
    return JobPage(items=[job_out(j) for j in rows], total=total, limit=page.limit, offset=page.offset)


@router.get("/{job_id}", response_model=JobOut, responses={404: {"model": ErrorOut}})
def read_job(job_id: JobId, session: SessionDep) -> JobOut:
    job = session.get(Job, job_id)
    if job is None:
        raise NotFound(f"no job with id {job_id}")
    return job_out(job)


@router.post("/{job_id}/cancel", response_model=JobOut, responses=_CANCEL_ERRORS)
def cancel_job(job_id: JobId, _who: PlanScope, session: SessionDep, runner: RunnerDep) -> JobOut:
    """Cancel a queued or running job: it ends ``cancelled`` and its worker stops within a
    second. Cancelling a cancelled job again is harmless; a finished one answers 409."""
    return _cancel(job_id, session, runner)


@router.delete("/{job_id}", response_model=JobOut, responses=_CANCEL_ERRORS)
def delete_job(job_id: JobId, _who: PlanScope, session: SessionDep, runner: RunnerDep) -> JobOut:
    """Same as ``POST /jobs/{id}/cancel``: the job's row stays, as a record, ``cancelled``."""
    return _cancel(job_id, session, runner)


def _cancel(job_id: int, session: SessionDep, runner: RunnerDep) -> JobOut:
    job = session.get(Job, job_id)
    if job is None:
        raise NotFound(f"no job with id {job_id}")
    if job.status not in (*ACTIVE_JOB_STATES, "cancelled"):
        raise Conflict(f"job {job_id} already ended ({job.status}): nothing to cancel")
    runner.cancel(job_id)
    session.refresh(job)
    return job_out(job)
