"""Response schemas built from the vehicle processes' cached snapshots and replies."""

from __future__ import annotations

from typing import Any

from gcs.api.schemas import (
    LimitOut,
    ParamLimitOut,
    VehicleAction,
    VehicleCommandOut,
    VehicleLimitsOut,
    VehicleOut,
    VehicleStateOut,
    VehicleStatusOut,
)
from gcs.db.models import Vehicle

_STATE_FIELDS = ("connected", "flavor", "mode", "armed", "position_m", "altitude_m", "velocity_m_s",
                 "heading_deg", "lat_deg", "lon_deg", "heartbeat_age_s")

DISCONNECTED: dict[str, Any] = {"connected": False, "flavor": None, "mode": "UNKNOWN", "armed": False,
                                "position_m": None, "altitude_m": None, "velocity_m_s": None,
                                "heading_deg": None, "lat_deg": None, "lon_deg": None,
                                "heartbeat_age_s": None}


def vehicle_out(row: Vehicle, state: dict[str, Any] | None, flight_id: int | None) -> VehicleOut:
    state = state or DISCONNECTED
    return VehicleOut(id=row.id, name=row.name, url=row.url, signing=row.signing_fingerprint is not None,
                      signing_fingerprint=row.signing_fingerprint,
                      connected=bool(state["connected"]), flavor=state["flavor"], flight_id=flight_id)


def state_out(vehicle_id: int, state: dict[str, Any]) -> VehicleStateOut:
    """Telemetry in the mission frame: x = east, y = north (the vehicle's local NED origin)."""
    return VehicleStateOut(vehicle_id=vehicle_id, signing=state.get("signing"),
                           **{k: state[k] for k in _STATE_FIELDS})


def limits_out(vehicle_id: int, data: dict[str, Any]) -> VehicleLimitsOut:
    return VehicleLimitsOut(
        vehicle_id=vehicle_id, flavor=data["flavor"], vehicle=data["vehicle"],
        setpoints={k: None if v is None else LimitOut(**v) for k, v in data["setpoints"].items()},
        mission={k: None if v is None else LimitOut(**v) for k, v in data["mission"].items()},
        params=[ParamLimitOut(**p) for p in data["params"]], missing=data["missing"], age_s=data["age_s"],
        drag_per_s=data.get("drag_per_s"), drag_source=data.get("drag_source"), drag=data.get("drag", ""),
    )


def command_out(vehicle_id: int, action: VehicleAction, status: dict[str, Any],
                message: str) -> VehicleCommandOut:
    return VehicleCommandOut(vehicle_id=vehicle_id, action=action,
                             status=VehicleStatusOut(**status), message=message)


def status_of(state: dict[str, Any] | None) -> dict[str, Any]:
    """The command result block (flavour, mode, armed, altitude) from a cached state."""
    state = state or DISCONNECTED
    alt = state["altitude_m"]
    return {"flavor": state["flavor"] or "unknown", "mode": state["mode"], "armed": state["armed"],
            "altitude_m": None if alt is None else round(alt, 2)}
