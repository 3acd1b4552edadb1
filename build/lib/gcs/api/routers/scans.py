"""Scans (detections of a camera frame) and the mission's probability map."""

from __future__ import annotations

from typing import Any

import numpy as np
from fastapi import APIRouter, Response, status
from sqlalchemy import select

from gcs.api import pictures
from gcs.api.deps import (
    CameraScope,
    FleetDep,
    MapsDep,
    MissionId,
    PageDep,
    SessionDep,
)
from gcs.api.errors import Conflict, Forbidden
from gcs.api.records import mission_or_404, page_rows
from gcs.api.schemas import ErrorOut, GridOut, MapOut, Peak, ScanIn, ScanOut, ScanPage
from gcs.db.models import Scan

router = APIRouter(prefix="/missions/{mission_id}", tags=["scans and map"])

_ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorOut}, 409: {"model": ErrorOut}, 422: {"model": ErrorOut},
}


def _peak(p: Any) -> Peak:
    return Peak(position_m=p.position_m, cell=p.cell_index, probability=p.probability)


@router.post("/scans", status_code=status.HTTP_201_CREATED, response_model=ScanOut, responses=_ERRORS)
def ingest_scan(mission_id: MissionId, who: CameraScope, body: ScanIn, maps: MapsDep,
                fleet: FleetDep) -> ScanOut:
    """Update the mission's map with one frame's detections (prediction first for a moving target).

    The pose is given (``vehicle``) or read from telemetry (``use_telemetry``: the vehicle
    ``vehicle_id``, or the one flying this mission). An adaptive flight of the mission is sent
    the new map at once (it replans on it). Needs scope ``camera`` (for this mission, when the
    credential was made for one).
    """
    if who.mission_id is not None and who.mission_id != mission_id:
        raise Forbidden(f"credential '{who.name}' may post scans for mission {who.mission_id} only, "
                        f"not mission {mission_id}")
    maps.get(mission_id)  # 404 before anything else
    if body.vehicle is not None:
        position, heading = body.vehicle.position_m, body.vehicle.heading_deg
    else:
        vehicle_id = body.vehicle_id
        if vehicle_id is None:
            vehicle_id = fleet.vehicle_flying_mission(mission_id)
            if vehicle_id is None:
                raise Conflict(
                    f"use_telemetry: no vehicle is flying mission {mission_id}; give vehicle_id"
                )
        position, heading = fleet.pose(vehicle_id)
    done = maps.ingest(mission_id, time_s=body.time_s, position_m=position, heading_deg=heading,
                       detections_m=list(body.detections))
    fleet.feed_map(mission_id, version=done.scan_id, values=done.values)  # adaptive flights replan on it
    return ScanOut(id=done.scan_id, mission_id=mission_id, time_s=body.time_s, position_m=position,
                   heading_deg=heading, detections=len(body.detections), peak=_peak(done.peak))


@router.get("/scans", response_model=ScanPage, responses=_ERRORS)
def list_scans(mission_id: MissionId, session: SessionDep, page: PageDep) -> ScanPage:
    """The mission's scans in order, each with the map's peak right after it, one page at a time."""
    mission_or_404(session, mission_id)
    query = select(Scan).where(Scan.mission_id == mission_id).order_by(Scan.id)
    rows, total = page_rows(session, query, limit=page.limit, offset=page.offset)
    items = [ScanOut(id=r.id, mission_id=mission_id, time_s=r.time_s, position_m=tuple(r.position_m),
                     heading_deg=r.heading_deg, detections=len(r.detections_m), peak=Peak(**r.peak))
             for r in rows]
    return ScanPage(items=items, total=total, limit=page.limit, offset=page.offset)


@router.get("/map", response_model=MapOut, responses=_ERRORS)
def read_map(mission_id: MissionId, maps: MapsDep) -> MapOut:
    """The current map: grid, row-major values (y rows from y_min) and peak."""
    live = maps.get(mission_id)
    pmap, time_s, scans = live.pmap, live.last_scan_time_s, live.scans  # one consistent version
    g = pmap.grid
    return MapOut(
        mission_id=mission_id, time_s=time_s, scans=scans,
        grid=GridOut(x_min_m=g.x_min_m, x_max_m=g.x_max_m, y_min_m=g.y_min_m, y_max_m=g.y_max_m, n=g.n),
        values=pmap.flat.tolist(), peak=_peak(pmap.peak()),
    )


@router.get("/map/picture.png", response_class=Response,
            responses={200: {"content": {"image/png": {}}}, **_ERRORS})
def map_picture(mission_id: MissionId, session: SessionDep, maps: MapsDep) -> Response:
    live = maps.get(mission_id)
    pmap, scans = live.pmap, live.scans
    g = pmap.grid
    rows = session.scalars(select(Scan.position_m).where(Scan.mission_id == mission_id)
                           .order_by(Scan.id)).all()
    path = np.asarray(rows, dtype=float).reshape(-1, 2)
    peak = pmap.peak()
    png = pictures.map_png(
        pmap.values, extent_m=(g.x_min_m, g.x_max_m, g.y_min_m, g.y_max_m),
        peak_m=peak.position_m, path_m=path, circles=live.mission.circles(),
        polygons=live.mission.polygons(),
        title=f"{live.mission.name}: {scans} scans, peak p = {peak.probability:.3f}",
    )
    return Response(png, media_type="image/png")
