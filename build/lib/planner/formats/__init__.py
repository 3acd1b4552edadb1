"""The file formats: mission files (input), plan files and team plan files (output)."""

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
from planner.formats.pattern_spec import PATTERN_KINDS, PatternSpec
from planner.formats.planfile import (
    Certificate,
    PlanFile,
    load_plan,
    plan_to_dict,
    save_plan,
)
from planner.formats.teamfile import (
    TEAM_PLAN_VERSION,
    PairCertificate,
    TeamCertificate,
    TeamPlanFile,
    is_team_plan,
    load_team_plan,
    save_team_plan,
    team_plan_to_dict,
)

__all__ = ["BetaAreaTarget", "BetaTarget", "Certificate", "GridTarget", "KnownTarget", "MISSION_VERSION", "Mission", "MissionError", "PATTERN_KINDS", "PairCertificate", "PatternSpec", "PlanFile", "PlannerOptions", "PolygonArea", "TEAM_PLAN_VERSION", "TeamCertificate", "TeamPlanFile", "UnknownTarget", "endurance_refusal", "is_team_plan", "load_mission", "load_plan", "load_team_plan", "parse_mission", "plan_to_dict", "save_plan", "save_team_plan", "team_plan_to_dict"]
