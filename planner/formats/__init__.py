"""The two file formats: mission files (input) and plan files (output)."""

from __future__ import annotations

from planner.formats.endurance import endurance_refusal
from planner.formats.mission import (
    MISSION_VERSION,
    BetaAreaTarget,
    BetaTarget,
    GridTarget,
    KnownTarget,
    Mission,
    MissionError,
    PlannerOptions,
    PolygonArea,
    UnknownTarget,
    load_mission,
    parse_mission,
)
from planner.formats.planfile import (
    Certificate,
    PlanFile,
    load_plan,
    plan_to_dict,
    save_plan,
)

__all__ = ["MISSION_VERSION", "BetaAreaTarget", "BetaTarget", "Certificate", "GridTarget", "KnownTarget", "Mission", "MissionError", "PlanFile", "PlannerOptions", "PolygonArea", "UnknownTarget", "endurance_refusal", "load_mission", "load_plan", "parse_mission", "plan_to_dict", "save_plan"]
