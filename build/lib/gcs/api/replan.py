"""The mission to plan when replanning from the current state."""

from __future__ import annotations

import copy
from typing import Any


def replan_mission(
    mission: dict[str, Any],
    *,
    position_m: tuple[float, float],
    heading_deg: float,
    duration_s: float,
    values: list[float],
) -> dict[str, Any]:
    """A copy of ``mission`` (mission file v1) starting at the vehicle's pose, for ``duration_s``
    seconds, with the current map as its prior: ``target = {"kind": "grid", "values": values}``
    (row-major, ``grid_points ** 2`` entries). The goal, area, obstacles and options are kept;
    a free duration becomes the fixed remaining duration. ``mission`` is not modified."""
    out = copy.deepcopy(mission)
    out["name"] = f"{mission.get('name', 'mission')}-replan"[:200]
    out["start"] = {"position_m": [float(position_m[0]), float(position_m[1])],
                    "heading_deg": float(heading_deg) % 360.0}
    out["duration_s"] = float(duration_s)
    out["target"] = {"kind": "grid", "values": [float(v) for v in values]}
    return out
