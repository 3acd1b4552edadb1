"""Replanning on a live map: receding horizon, the undetected-target map, adaptive search."""

from __future__ import annotations

from planner.replanning.adaptive import AdaptiveSearch, ReplanTrigger, map_entropy, mission_map
from planner.replanning.problem import frame_objective_on_map, rejoin_piece
from planner.replanning.receding import (
    JoinLayout,
    Replan,
    ReplanError,
    ReplanRecord,
    ReplanSettings,
    fit_fixed,
    replan,
)
from planner.replanning.searchmap import UndetectedMap
from planner.replanning.window import replan_segment_s

__all__ = ["AdaptiveSearch", "JoinLayout", "Replan", "ReplanError", "ReplanRecord", "ReplanSettings", "ReplanTrigger", "UndetectedMap", "fit_fixed", "frame_objective_on_map", "map_entropy", "mission_map", "rejoin_piece", "replan", "replan_segment_s"]
