"""Search campaigns: submit one (missions x planners x seeds), follow its progress, read its result."""

from __future__ import annotations

import io
from typing import Any

from fastapi import APIRouter, Body, Response, status
from sqlalchemy import select

from gcs.api.campaigns import stale
from gcs.api.deps import CampaignId, CampaignsDep, PageDep, PlanScope, SessionDep
from gcs.api.errors import Conflict, NotFound
from gcs.api.records import API, page_rows, utc
from gcs.api.schemas import CampaignOut, CampaignPage, ErrorOut
from gcs.db.models import Campaign

router = APIRouter(prefix="/campaigns", tags=["campaigns"])

_ERRORS: dict[int | str, dict[str, Any]] = {404: {"model": ErrorOut}, 409: {"model": ErrorOut},
                                            422: {"model": ErrorOut}}
_EXAMPLE = {"name": "two planners", "missions": ["<a mission file v1 object>"], "seeds": [0, 1], "runs": 200,
            "planners": [{"label": "optimised", "planner": {}},
                         {"label": "parallel track", "planner": {"pattern": {"kind": "parallel_track"}}}]}


def campaign_out(row: Campaign, *, with_result: bool) -> CampaignOut:
    status_, message = row.status, row.message
    if stale(row):
        status_, message = "interrupted", f"no heartbeat from the service running it since {utc(row.updated_at)}"
    done = row.status == "succeeded" and row.result is not None
    return CampaignOut(id=row.id, name=row.name, status=status_, stage=row.stage, progress=row.progress,  # type: ignore[arg-type]
                       message=message, created_at=utc(row.created_at), updated_at=utc(row.updated_at),
                       plot=f"{API}/campaigns/{row.id}/plot.png" if done else None,
                       result=row.result if (with_result and done) else None)


def _row(session: SessionDep, campaign_id: int) -> Campaign:
    row = session.get(Campaign, campaign_id)
    if row is None:
        raise NotFound(f"no campaign with id {campaign_id}")
    return row


@router.post("", status_code=status.HTTP_202_ACCEPTED, response_model=CampaignOut, responses=_ERRORS)
def create_campaign(
    _who: PlanScope,
    session: SessionDep,
    campaigns: CampaignsDep,
    body: dict[str, Any] = Body(description="a campaign (docs/api.md#campaigns): missions (mission file v1 objects), "  # noqa: B008
                                            "planners, seeds, runs, batch_runs", examples=[_EXAMPLE]),
) -> CampaignOut:
    """Queue a campaign (422 naming the field when it cannot run); it runs on the Dask cluster
    when the service has one, else on ``GCS_CAMPAIGN_WORKERS`` local processes."""
    campaign_id = campaigns.submit(body)
    return campaign_out(_row(session, campaign_id), with_result=False)


@router.get("", response_model=CampaignPage, responses={422: {"model": ErrorOut}})
def list_campaigns(session: SessionDep, page: PageDep) -> CampaignPage:
    """Every campaign, oldest first, without results."""
    rows, total = page_rows(session, select(Campaign).order_by(Campaign.id), limit=page.limit, offset=page.offset)
    return CampaignPage(items=[campaign_out(r, with_result=False) for r in rows], total=total,
                        limit=page.limit, offset=page.offset)


@router.get("/{campaign_id}", response_model=CampaignOut, responses={404: {"model": ErrorOut}})
def read_campaign(campaign_id: CampaignId, session: SessionDep) -> CampaignOut:
    """The campaign's progress; with ``result`` once it succeeded."""
    return campaign_out(_row(session, campaign_id), with_result=True)


@router.get("/{campaign_id}/plot.png", response_class=Response,
            responses={200: {"content": {"image/png": {}}}, 404: {"model": ErrorOut}, 409: {"model": ErrorOut}})
def campaign_plot(campaign_id: CampaignId, session: SessionDep) -> Response:
    """Detection share per mission and planner (95 % intervals) and detection over time."""
    row = _row(session, campaign_id)
    if row.status != "succeeded" or row.result is None:
        raise Conflict(f"campaign {campaign_id} has no result yet ({row.status})")
    from gcs.campaign_plot import render_campaign_png

    buf = io.BytesIO()
    render_campaign_png(row.result, buf)
    return Response(buf.getvalue(), media_type="image/png")


@router.post("/{campaign_id}/cancel", response_model=CampaignOut, responses=_ERRORS)
def cancel_campaign(campaign_id: CampaignId, _who: PlanScope, session: SessionDep,
                    campaigns: CampaignsDep) -> CampaignOut:
    """Cancel a queued or running campaign (its remaining tasks are dropped); 409 once it ended."""
    row = _row(session, campaign_id)
    if row.status not in ("queued", "running", "cancelled"):
        raise Conflict(f"campaign {campaign_id} already ended ({row.status}): nothing to cancel")
    campaigns.cancel(campaign_id)
    session.refresh(row)
    return campaign_out(row, with_result=False)
