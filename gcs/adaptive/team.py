"""A team flying adaptively: the one place a member's replan is spliced into the team's plans.

Every member of an adaptive team flight replans in its own vehicle process, as a single
adaptive flight does (:class:`gcs.adaptive.live.LiveReplanner`), on the mission's one map as
the others leave it (:meth:`TeamSplices.search_map`: the map times ``exp(-E)`` of the others'
committed plans over their rest, so that a member's J is the team's). Its replan is flown only
when :class:`TeamSplices` has certified it, for every instant from its switch time on:

- against the member's own mission (limits, area, obstacles) by the plan certificate
  (:func:`planner.member_curve_plan`: none of the replanner's own checks is trusted);
- against the plans every other member is committed to, pair by pair
  (:func:`planner.splice_member_replan`), the others' replans accepted before it included.

One proposal is decided at a time (a lock), so two members never splice on the strength of
each other's old plans. A certified replan is committed only once its vehicle has spliced it
(``apply``: the member's plan clock must still be before the switch time); a refused one leaves
the member on its committed plan, and the record of the replan says why. Once a member stops
flying its plan (held, lost, ended), the team's plans no longer say where it is: every later
proposal is refused and the others fly on their committed plans.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner import (
    CompositeTrajectory,
    Mission,
    TeamPlanFile,
    Trajectory,
    exposure_objectives,
    member_curve_plan,
    member_search_map,
    splice_member_replan,
)

SWITCH_TOL_S = 1e-9


@dataclass(frozen=True)
class Splice:
    """One accepted replan: ``member`` from team plan time ``switch_s``, and the team certificate's message."""

    member: str
    switch_s: float
    message: str


class TeamSplices:
    """The committed plans of a team flight (``team``, played on one clock from team plan time 0)
    and the members' own missions (``missions``, by team vehicle name)."""

    def __init__(self, team: TeamPlanFile, missions: dict[str, Mission]) -> None:
        names = [v.name for v in team.vehicles]
        if sorted(names) != sorted(missions):
            raise ValueError(f"the team plan's vehicles {names} are not the missions' {sorted(missions)}")
        self._lock = threading.Lock()
        self._committed = team
        self._origin_s = 0.0  # the team plan time of the committed plans' time 0
        self._missions = dict(missions)
        self._objectives = exposure_objectives(self._missions)  # every member's camera on the grid
        self._stopped: dict[str, str] = {}
        self.splices: list[Splice] = []

    def committed(self) -> tuple[float, TeamPlanFile]:
        """The team plan time the committed plans start at, and those plans."""
        with self._lock:
            return self._origin_s, self._committed

    def search_map(self, member: str, values: Any, *, at_s: float) -> np.ndarray:
        """The map ``member``'s replanner searches at team plan time ``at_s``: ``values`` (the mission's
        map) times what the others' committed plans leave of it over their rest
        (:func:`planner.member_search_map`), so that its J is the team's."""
        with self._lock:
            origin, committed = self._origin_s, self._committed
        return member_search_map(committed, member, self._missions, self._objectives, np.asarray(values, dtype=float),
                                 at_s=max(0.0, at_s - origin))

    def stop(self, member: str, why: str) -> None:
        """``member`` no longer flies its committed plan: no proposal is accepted from now on."""
        with self._lock:
            self._stopped.setdefault(member, why)

    def propose(self, member: str, switch_s: float, curve: Trajectory | CompositeTrajectory,
                apply: Callable[[str], bool]) -> tuple[bool, str]:
        """Certify ``member``'s ``curve`` (flown from team plan time ``switch_s`` to the plan's end)
        against its mission and the others' committed plans; when certified, ``apply(message)`` has
        the vehicle splice it (True when it did), and only then is it committed. Returns
        ``(spliced, message)``, the message naming what refused it."""
        with self._lock:
            if member not in self._missions:
                return False, f"no team vehicle {member!r}; the team has {sorted(self._missions)}"
            if self._stopped:
                who = "; ".join(f"{n} {why}" for n, why in self._stopped.items())
                return False, f"refused: a teammate no longer flies its committed plan ({who}), so no replan " \
                              "can be certified apart from it"
            if switch_s < self._origin_s - SWITCH_TOL_S:
                return False, (f"refused: it switches at team plan time {switch_s:.2f} s, before the last splice "
                               f"at {self._origin_s:.2f} s it was not certified against")
            plan = member_curve_plan(self._missions[member], curve,
                                     note=f"{member}'s replan from team plan time {switch_s:.3f} s")
            if not plan.feasible:
                return False, f"refused: {member}'s replan is not certified: {plan.message}"
            at_s = max(0.0, switch_s - self._origin_s)
            try:
                spliced = splice_member_replan(self._committed, member, plan, at_s=at_s, origin_s=self._origin_s)
            except ValueError as exc:
                return False, f"refused: {exc}"
            if not spliced.feasible:
                return False, f"refused: {spliced.message}"
            if not apply(spliced.message):
                return False, f"certified ({spliced.message}), but not spliced: the plan clock passed the switch"
            self._committed, self._origin_s = spliced, switch_s
            self.splices.append(Splice(member, switch_s, spliced.message))
            return True, spliced.message

