"""Judging plans: lower bounds, detection over time, closed-loop comparison, pictures."""

from __future__ import annotations

from planner.evaluation.bounds import (
    box_upper,
    detection_bound,
    lattice_rate_sum_max,
    seen_cells_max,
)
from planner.evaluation.campaign import (
    CampaignError,
    CampaignSpec,
    campaign_table,
    parse_campaign,
    plan_all,
    run_campaign,
)
from planner.evaluation.closedloop import (
    POLICIES,
    CompareSetup,
    RunOutcome,
    compare_policies,
    expected_shares,
    paired_margin,
    summarise,
    wilson_interval,
    with_survey,
)
from planner.evaluation.detection import exposure_by_time
from planner.evaluation.render import plan_figure, render_plan_png
from planner.evaluation.resolved import Polyline, ReachBound, reach_bound
from planner.evaluation.team import (
    TEAM_POLICIES,
    TeamBound,
    TeamCompare,
    compare_team,
    team_effort_bound,
    water_filling,
)

__all__ = ["CampaignError", "CampaignSpec", "CompareSetup", "POLICIES", "Polyline", "ReachBound", "RunOutcome", "TEAM_POLICIES", "TeamBound", "TeamCompare", "box_upper", "campaign_table", "compare_policies", "compare_team", "detection_bound", "expected_shares", "exposure_by_time", "lattice_rate_sum_max", "paired_margin", "parse_campaign", "plan_all", "plan_figure", "reach_bound", "render_plan_png", "run_campaign", "seen_cells_max", "summarise", "team_effort_bound", "water_filling", "wilson_interval", "with_survey"]
