"""Certified Bernstein-polynomial search trajectories.

Array conventions, kept everywhere in this package:

- control points ``cpts``: ``(n + 1, dim)`` for a degree-``n`` curve (``dim`` is
  2 for a planar path, 1 for a scalar polynomial such as V^2);
- normalised times ``s`` in ``[0, 1]``: ``(m,)``; physical times ``t = s * t_f``;
- sampled values: ``(m, dim)``;
- grid values: ``(ny, nx)`` with y rows from ``y_min`` (see ``estimator``).

The package is layered; each layer imports only the ones above it:

- ``planner.curves``: Bernstein algebra, trajectories, plane geometry, certificates;
- ``planner.formats``: mission files (input) and plan files (output);
- ``planner.program``: one nonlinear program from a mission (context, variables,
  objectives, constraints, solver, initial guesses);
- ``planner.patterns``: the search patterns a crew would fly;
- ``planner.planning``: offline planning (degree ladder, composite plans);
- ``planner.replanning``: receding-horizon replanning on a live map, adaptive search;
- ``planner.evaluation``: bounds, detection over time, closed-loop comparison, pictures.

This module is the face other packages import (``from planner import plan_mission``).
Its names load on first use, so importing one layer does not import them all.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from planner.errors import PlanCancelled, PlanFileError, PlannerError, ReplanError, WarmStartError

if TYPE_CHECKING:
    from planner.curves import CompositeTrajectory, Trajectory, psi_from_compass
    from planner.evaluation import (
        POLICIES,
        CampaignError,
        CampaignSpec,
        CompareSetup,
        TeamCompare,
        campaign_table,
        compare_policies,
        compare_team,
        expected_shares,
        exposure_by_time,
        paired_margin,
        parse_campaign,
        plan_all,
        render_plan_png,
        run_campaign,
        summarise,
        with_survey,
    )
    from planner.formats import (
        MISSION_VERSION,
        BetaAreaTarget,
        BetaTarget,
        Certificate,
        GridTarget,
        KnownTarget,
        Mission,
        MissionError,
        PlanFile,
        PlannerOptions,
        TeamPlanFile,
        UnknownTarget,
        endurance_refusal,
        is_team_plan,
        load_mission,
        load_plan,
        load_team_plan,
        parse_mission,
        plan_to_dict,
        save_plan,
        save_team_plan,
        team_plan_to_dict,
    )
    from planner.planning import (
        TeamResult,
        Transit,
        TransitError,
        exposure_objectives,
        fence_off_team,
        member_curve_plan,
        member_search_map,
        plan_mission,
        plan_team,
        plan_transit,
        splice_member_replan,
        team_replan_mission,
    )
    from planner.program import (
        Context,
        PlanCheck,
        build_context,
        recheck_plan,
        resolution,
        resolved_miss,
    )
    from planner.replanning import (
        AdaptiveSearch,
        Replan,
        ReplanSettings,
        ReplanTrigger,
        map_entropy,
        mission_map,
        replan,
        replan_segment_s,
    )

_LAYER_OF = {
    "AdaptiveSearch": "planner.replanning",
    "CampaignError": "planner.evaluation",
    "CampaignSpec": "planner.evaluation",
    "campaign_table": "planner.evaluation",
    "parse_campaign": "planner.evaluation",
    "plan_all": "planner.evaluation",
    "run_campaign": "planner.evaluation",
    "BetaAreaTarget": "planner.formats",
    "BetaTarget": "planner.formats",
    "Certificate": "planner.formats",
    "CompareSetup": "planner.evaluation",
    "CompositeTrajectory": "planner.curves",
    "Context": "planner.program",
    "GridTarget": "planner.formats",
    "KnownTarget": "planner.formats",
    "MISSION_VERSION": "planner.formats",
    "Mission": "planner.formats",
    "MissionError": "planner.formats",
    "POLICIES": "planner.evaluation",
    "PlanCheck": "planner.program",
    "PlanFile": "planner.formats",
    "PlannerOptions": "planner.formats",
    "Replan": "planner.replanning",
    "ReplanSettings": "planner.replanning",
    "ReplanTrigger": "planner.replanning",
    "TeamCompare": "planner.evaluation",
    "TeamPlanFile": "planner.formats",
    "TeamResult": "planner.planning",
    "Trajectory": "planner.curves",
    "UnknownTarget": "planner.formats",
    "build_context": "planner.program",
    "compare_policies": "planner.evaluation",
    "compare_team": "planner.evaluation",
    "is_team_plan": "planner.formats",
    "load_team_plan": "planner.formats",
    "plan_team": "planner.planning",
    "fence_off_team": "planner.planning",
    "exposure_objectives": "planner.planning",
    "member_curve_plan": "planner.planning",
    "member_search_map": "planner.planning",
    "splice_member_replan": "planner.planning",
    "team_replan_mission": "planner.planning",
    "save_team_plan": "planner.formats",
    "team_plan_to_dict": "planner.formats",
    "endurance_refusal": "planner.formats",
    "expected_shares": "planner.evaluation",
    "exposure_by_time": "planner.evaluation",
    "load_mission": "planner.formats",
    "load_plan": "planner.formats",
    "map_entropy": "planner.replanning",
    "mission_map": "planner.replanning",
    "paired_margin": "planner.evaluation",
    "parse_mission": "planner.formats",
    "plan_mission": "planner.planning",
    "resolution": "planner.program",
    "resolved_miss": "planner.program",
    "plan_transit": "planner.planning",
    "Transit": "planner.planning",
    "TransitError": "planner.planning",
    "plan_to_dict": "planner.formats",
    "psi_from_compass": "planner.curves",
    "render_plan_png": "planner.evaluation",
    "recheck_plan": "planner.program",
    "replan": "planner.replanning",
    "replan_segment_s": "planner.replanning",
    "save_plan": "planner.formats",
    "summarise": "planner.evaluation",
    "with_survey": "planner.evaluation",
}

__all__ = [
    "AdaptiveSearch",
    "BetaAreaTarget",
    "BetaTarget",
    "CampaignError",
    "CampaignSpec",
    "Certificate",
    "CompareSetup",
    "CompositeTrajectory",
    "Context",
    "GridTarget",
    "KnownTarget",
    "MISSION_VERSION",
    "Mission",
    "MissionError",
    "POLICIES",
    "PlanCancelled",
    "PlanCheck",
    "PlanFile",
    "PlanFileError",
    "PlannerError",
    "PlannerOptions",
    "Replan",
    "ReplanError",
    "ReplanSettings",
    "ReplanTrigger",
    "TeamCompare",
    "TeamPlanFile",
    "TeamResult",
    "Trajectory",
    "Transit",
    "TransitError",
    "UnknownTarget",
    "WarmStartError",
    "build_context",
    "campaign_table",
    "compare_policies",
    "compare_team",
    "endurance_refusal",
    "expected_shares",
    "exposure_by_time",
    "load_mission",
    "is_team_plan",
    "load_plan",
    "load_team_plan",
    "map_entropy",
    "mission_map",
    "paired_margin",
    "parse_campaign",
    "parse_mission",
    "plan_all",
    "plan_mission",
    "plan_team",
    "fence_off_team",
    "exposure_objectives",
    "member_curve_plan",
    "member_search_map",
    "splice_member_replan",
    "team_replan_mission",
    "plan_to_dict",
    "plan_transit",
    "psi_from_compass",
    "recheck_plan",
    "render_plan_png",
    "replan",
    "replan_segment_s",
    "resolution",
    "resolved_miss",
    "run_campaign",
    "save_plan",
    "save_team_plan",
    "summarise",
    "team_plan_to_dict",
    "with_survey",
]


def __getattr__(name: str) -> Any:
    layer = _LAYER_OF.get(name)
    if layer is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(layer), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
