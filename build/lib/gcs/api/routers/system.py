"""Service health: the database round-trip and every part registered in the health registry."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from fastapi.responses import Response

from gcs.api.deps import ServicesDep
from gcs.api.health import HealthStatus
from gcs.api.schemas import Health

router = APIRouter(tags=["system"])


@router.get("/health", response_model=Health, responses={503: {"model": Health}})
async def health(services: ServicesDep) -> Any:
    """Each registered check's part (``checks``); 503 when a critical one (the database) fails.

    Answered on the event loop; the checks run on the registry's own threads with short
    timeouts, so a saturated API thread pool or database pool does not delay it. A report is
    reused for ``Settings.health_cache_s`` (1 s), so a burst of requests runs the checks once.
    """
    def build(status: HealthStatus, checks: dict[str, dict[str, Any]]) -> tuple[int, bytes]:
        body = Health(status=status, plan_jobs_active=services.runner.active(),
                      vehicles=services.fleet.count(), commands_enabled=services.settings.token is not None,
                      checks=checks)
        return (503 if status == "unavailable" else 200), body.model_dump_json().encode()

    code, content = await services.health.answer(build, max_age_s=services.settings.health_cache_s)
    headers = {"Retry-After": "5"} if code == 503 else None
    return Response(content, status_code=code, media_type="application/json", headers=headers)
