"""Judging plans: lower bounds, detection over time, closed-loop comparison, pictures."""

from __future__ import annotations

from planner.evaluation.bounds import (
    box_upper,
    detection_bound,
    lattice_rate_sum_max,
    seen_cells_max,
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
from planner.evaluation.team import TEAM_POLICIES, TeamCompare, compare_team

__all__ = ["CompareSetup", "POLICIES", "RunOutcome", "TEAM_POLICIES", "TeamCompare", "box_upper", "compare_policies", "compare_team", "detection_bound", "expected_shares", "exposure_by_time", "lattice_rate_sum_max", "paired_margin", "plan_figure", "render_plan_png", "seen_cells_max", "summarise", "wilson_interval", "with_survey"]
