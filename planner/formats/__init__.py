"""The two file formats: mission files (input) and plan files (output)."""

from __future__ import annotations

from planner.formats.mission import (
    BetaAreaTarget,
    BetaTarget,
    GridTarget,
    KnownTarget,
    Mission,
    MissionError,
    PlannerOptions,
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

__all__ = ["PATTERN_KINDS", "PatternSpec", "BetaAreaTarget", "BetaTarget", "Certificate", "GridTarget", "KnownTarget", "Mission", "MissionError", "PlanFile", "PlannerOptions", "UnknownTarget", "load_mission", "load_plan", "parse_mission", "plan_to_dict", "save_plan"]
