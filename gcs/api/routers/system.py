"""Service health."""

from __future__ import annotations

from fastapi import APIRouter

from gcs.api.deps import FleetDep, RunnerDep, SettingsDep
from gcs.api.schemas import Health

router = APIRouter(tags=["system"])


@router.get("/health", response_model=Health)
async def health(runner: RunnerDep, fleet: FleetDep, settings: SettingsDep) -> Health:
    """Answered on the event loop itself (no thread hop): the latency probe of the benchmark."""
    return Health(status="ok", plan_jobs_active=runner.active(), vehicles=fleet.count(),
                  commands_enabled=settings.token is not None)
