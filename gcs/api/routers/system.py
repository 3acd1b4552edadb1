"""Service health: the database round-trip and every part registered in the health registry."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from fastapi.responses import JSONResponse

from gcs.api.deps import ServicesDep
from gcs.api.schemas import Health

router = APIRouter(tags=["system"])


@router.get("/health", response_model=Health, responses={503: {"model": Health}})
async def health(services: ServicesDep) -> Any:
    """Each registered check's part (``checks``); 503 when a critical one (the database) fails.

    Answered on the event loop; the checks run on the registry's own threads with short
    timeouts, so a saturated API thread pool or database pool does not delay it.
    """
    status, checks = await services.health.report()
    body = Health(status=status, plan_jobs_active=services.runner.active(),  # type: ignore[arg-type]
                  vehicles=services.fleet.count(), commands_enabled=services.settings.token is not None,
                  checks=checks)
    if status == "unavailable":
        return JSONResponse(body.model_dump(mode="json"), status_code=503, headers={"Retry-After": "5"})
    return body
