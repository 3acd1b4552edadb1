"""Vehicles: register by connection URL (token required), list, read, telemetry state, the
vehicle's own limits, and operator commands (token required)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Response, status
from sqlalchemy import select

from gcs.api.deps import (
    FleetDep,
    PageDep,
    PilotScope,
    SessionDep,
    VehicleId,
)
from gcs.api.errors import NotFound
from gcs.api.records import API, page_rows
from gcs.api.schemas import (
    ErrorOut,
    VehicleCommandIn,
    VehicleCommandOut,
    VehicleIn,
    VehicleLimitsOut,
    VehicleOut,
    VehiclePage,
    VehicleStateOut,
)
from gcs.db.models import Vehicle

router = APIRouter(prefix="/vehicles", tags=["vehicles"])

_ERRORS: dict[int | str, dict[str, Any]] = {
    401: {"model": ErrorOut}, 404: {"model": ErrorOut}, 409: {"model": ErrorOut},
    422: {"model": ErrorOut}, 503: {"model": ErrorOut},
}


@router.post("", status_code=status.HTTP_201_CREATED, response_model=VehicleOut, responses=_ERRORS)
def register_vehicle(body: VehicleIn, _who: PilotScope, fleet: FleetDep, response: Response) -> VehicleOut:
    """Start the vehicle's process, which opens a MAVLink link to ``url`` (loopback hosts unless
    configured), and register the vehicle under the canonical URL (409 for another spelling of a
    registered endpoint; 422 for whitespace, an unbracketed IPv6 host or the service's own port).

    Signed (``signing``, ``signing_key_hex`` or ``provision_url``): the key is kept in an
    owner-only file, never returned; ``provision_url`` gives it to the vehicle first
    (SETUP_SIGNING, disarmed); a vehicle that cannot sign (PX4 v1.15) is a 422."""
    row = fleet.register(url=body.url, name=body.name, signing_key_hex=body.signing_key_hex,
                         signing=body.signing, provision_url=body.provision_url)
    response.headers["Location"] = f"{API}/vehicles/{row.id}"
    return fleet.vehicle_out(row)


@router.get("", response_model=VehiclePage, responses={422: {"model": ErrorOut}})
def list_vehicles(session: SessionDep, fleet: FleetDep, page: PageDep) -> VehiclePage:
    """The registered vehicles, oldest first, with their live link state, one page at a time."""
    rows, total = page_rows(session, select(Vehicle).order_by(Vehicle.id), limit=page.limit, offset=page.offset)
    return VehiclePage(items=[fleet.vehicle_out(r) for r in rows], total=total,
                       limit=page.limit, offset=page.offset)


@router.get("/{vehicle_id}", response_model=VehicleOut, responses=_ERRORS)
def read_vehicle(vehicle_id: VehicleId, session: SessionDep, fleet: FleetDep) -> VehicleOut:
    row = session.get(Vehicle, vehicle_id)
    if row is None:
        raise NotFound(f"no vehicle with id {vehicle_id}")
    return fleet.vehicle_out(row)


@router.get("/{vehicle_id}/state", response_model=VehicleStateOut, responses=_ERRORS)
def vehicle_state(vehicle_id: VehicleId, fleet: FleetDep) -> VehicleStateOut:
    """Latest telemetry, mission frame (x east, y north, metres; compass heading)."""
    return fleet.state(vehicle_id)


@router.get("/{vehicle_id}/limits", response_model=VehicleLimitsOut, responses=_ERRORS)
def vehicle_limits(vehicle_id: VehicleId, fleet: FleetDep) -> VehicleLimitsOut:
    """The vehicle's own speed, acceleration and yaw-rate limits, read over the parameter protocol
    (cached 10 s), each with the parameter behind it, and the mission ``vehicle`` block that matches."""
    return fleet.limits(vehicle_id)


@router.post("/{vehicle_id}/commands", response_model=VehicleCommandOut, responses=_ERRORS)
def vehicle_command(vehicle_id: VehicleId, body: VehicleCommandIn, _who: PilotScope,
                    fleet: FleetDep) -> VehicleCommandOut:
    """Take off (``altitude_m``), land, return to launch, hold, arm or disarm; answers once the
    effect is seen (mode, armed flag, altitude) with the state the vehicle is left in.
    409 when the vehicle refuses, or is flying a flight (only ``hold`` is taken then: the flight's)."""
    return fleet.command_vehicle(vehicle_id, body.action, altitude_m=body.altitude_m,
                                 wait_landed=body.wait_landed, time_scale=body.time_scale)
