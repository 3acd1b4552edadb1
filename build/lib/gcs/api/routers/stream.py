"""A websocket stream of live telemetry, setpoint progress and map peaks.

``/api/v1/stream`` (optionally ``?mission_id=N``) sends one JSON message every
``Settings.stream_interval_s``::

    {"type": "snapshot", "time": <unix s>,
     "vehicles": [{"vehicle_id", "connected", "mode", "armed", "position_m", "altitude_m", "heading_deg", ...}],
     "flights": [{"flight_id", "mission_id", "vehicle_id", "phase", "plan_time_s", "fraction", "streaming",
                  "detail", "plan_clock_s", "time_unix_s"}],
     "maps": [{"mission_id", "peak": {"position_m", "cell", "probability"}}]}

Only in-memory state is read (no database access on the event loop). With replicas on one
PostgreSQL, the vehicles and flights other replicas hold come from their notifications
(:mod:`gcs.api.live`), so every replica's clients see every vehicle. Clients that
ask for the same ``mission_id`` within half an interval share one snapshot, built
and encoded once (50 consoles cost what one does).
"""

from __future__ import annotations

import asyncio
import json
import time
from typing import Any

from fastapi import APIRouter, Query, WebSocket, WebSocketDisconnect

from gcs.api.deps import ServicesDep
from gcs.api.errors import ServiceError
from gcs.api.schemas import MAX_ID

router = APIRouter(tags=["stream"])


def snapshot(services: Any, mission_id: int | None) -> dict[str, Any]:
    fleet, maps = services.fleet, services.maps
    flights = [f for f in fleet.snapshot() if mission_id is None or f["mission_id"] == mission_id]
    vehicles = []
    for vid in fleet.all_vehicle_ids():
        if mission_id is not None and all(f["vehicle_id"] != vid for f in flights):
            continue
        try:
            vehicles.append(fleet.state(vid).model_dump())
        except ServiceError:
            continue
    peaks = [
        {"mission_id": mid, "peak": {"position_m": list(p.position_m), "cell": p.cell_index,
                                     "probability": p.probability}}
        for mid, p in maps.peaks().items() if mission_id is None or mid == mission_id
    ]
    return {"type": "snapshot", "time": time.time(), "vehicles": vehicles, "flights": flights, "maps": peaks}


def shared_snapshot(services: Any, mission_id: int | None) -> str:
    """The snapshot as JSON text, reused while younger than half the stream interval."""
    memo: dict[int | None, tuple[float, str]] = services.stream_memo
    now = time.monotonic()
    cached = memo.get(mission_id)
    if cached is not None and now - cached[0] < services.settings.stream_interval_s / 2:
        return cached[1]
    text = json.dumps(snapshot(services, mission_id), separators=(",", ":"))
    memo[mission_id] = (now, text)
    return text


@router.websocket("/stream")
async def stream(
    websocket: WebSocket,
    services: ServicesDep,
    mission_id: int | None = Query(default=None, ge=1, le=MAX_ID),  # noqa: B008
) -> None:
    await websocket.accept()
    interval = services.settings.stream_interval_s
    try:
        while True:
            await websocket.send_text(shared_snapshot(services, mission_id))
            await asyncio.sleep(interval)
    except (WebSocketDisconnect, RuntimeError):
        return
