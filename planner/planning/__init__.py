"""Offline planning: the degree ladder, one curve, the detection-first continuation, composite plans, teams."""

from __future__ import annotations

from planner.planning import composite_plan, ladder, long_starts, one_curve, windowed
from planner.planning.composite import CompositeLayout
from planner.planning.composite_plan import (
    auto_composite_count,
    composite_program,
    make_layout,
    split_curve,
)
from planner.planning.composite_times import MIN_SHARE, free_join_program, join_derivatives
from planner.planning.detection_first import project_clear, wide_optimum
from planner.planning.ladder import plan_mission
from planner.planning.one_curve import initial_guesses, layout_for, program_for
from planner.planning.pattern_guard import (
    JUDGE_PER_RANGE,
    Judgement,
    guard_pattern,
    resolved_judgement,
    resolved_team_judgement,
)
from planner.planning.team import (
    SplitPatternTeam,
    TeamJudge,
    TeamResult,
    exposure_objectives,
    fence_off_team,
    member_curve_plan,
    member_search_map,
    plan_team,
    splice_member_replan,
    split_pattern_team,
    team_judge,
    team_replan_mission,
)
from planner.planning.transit import WAY_OUT_TOL_M, Transit, TransitError, plan_transit
from planner.planning.windowed import fit_sparse, long_plan, optimise, plan_windowed

__all__ = ["CompositeLayout", "JUDGE_PER_RANGE", "Judgement", "MIN_SHARE", "SplitPatternTeam", "TeamJudge", "TeamResult", "Transit", "TransitError", "WAY_OUT_TOL_M", "auto_composite_count", "composite_plan", "composite_program", "exposure_objectives", "fence_off_team", "fit_sparse", "free_join_program", "guard_pattern", "initial_guesses", "join_derivatives", "ladder", "layout_for", "long_plan", "long_starts", "make_layout", "member_curve_plan", "member_search_map", "one_curve", "optimise", "plan_mission", "plan_team", "plan_transit", "plan_windowed", "program_for", "project_clear", "resolved_judgement", "resolved_team_judgement", "splice_member_replan", "split_curve", "split_pattern_team", "team_judge", "team_replan_mission", "wide_optimum", "windowed"]
