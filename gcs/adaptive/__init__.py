"""Adaptive flights: the live map replans the plan being flown (docs/operator.md#adaptive-flights).

- ``controller``  ``SplicedPlan`` (the curve the streamer plays, rewritten in flight), the scan
                  file and ``AdaptiveController`` (``gcs fly --adaptive``, on
                  :class:`planner.AdaptiveSearch`);
- ``live``        ``LiveReplanner``, the service's replanner fed map snapshots and the measured state;
- ``worker``      ``ReplanWorker``: the replans in a process of their own beside the flight;
- ``team``        ``TeamSplices``: an adaptive team's committed plans, where a member's replan is
                  certified against the others before it is spliced in.

Both controllers decide when a replan is due by the planner's one rule
(:class:`planner.ReplanTrigger`). This module is the face other packages import; its names
load on first use.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from gcs.faces import lazy_face

if TYPE_CHECKING:
    from gcs.adaptive.controller import AdaptiveController, ScanFile, SplicedPlan
    from gcs.adaptive.live import (
        Gate,
        JoinTolerance,
        LiveReplanner,
        MeasuredState,
        check_request,
        live_replanner,
        measured_state,
    )
    from gcs.adaptive.team import Splice, TeamSplices
    from gcs.adaptive.worker import ReplanWorker

_MODULE_OF = {
    "AdaptiveController": "gcs.adaptive.controller",
    "ScanFile": "gcs.adaptive.controller",
    "SplicedPlan": "gcs.adaptive.controller",
    "Gate": "gcs.adaptive.live",
    "JoinTolerance": "gcs.adaptive.live",
    "LiveReplanner": "gcs.adaptive.live",
    "MeasuredState": "gcs.adaptive.live",
    "check_request": "gcs.adaptive.live",
    "live_replanner": "gcs.adaptive.live",
    "measured_state": "gcs.adaptive.live",
    "Splice": "gcs.adaptive.team",
    "TeamSplices": "gcs.adaptive.team",
    "ReplanWorker": "gcs.adaptive.worker",
}

__all__ = [
    "AdaptiveController",
    "Gate",
    "JoinTolerance",
    "LiveReplanner",
    "MeasuredState",
    "ReplanWorker",
    "ScanFile",
    "Splice",
    "SplicedPlan",
    "TeamSplices",
    "check_request",
    "live_replanner",
    "measured_state",
]


__getattr__ = lazy_face(__name__, _MODULE_OF)
