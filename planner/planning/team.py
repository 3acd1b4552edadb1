"""Plan a search team jointly (docs/maths.md#teams).

J is the probability that every camera misses (:mod:`planner.program.team_objective`). The plan
is built in four steps, each vehicle planned by the single-vehicle planner
(:func:`planner.planning.ladder.plan_mission`: its degree ladder, composite and windowed plans and
the never-worse-than-the-pattern guard) on a prior of its own:

1. **Split.** The likeliest box is cut into strips, one per vehicle, widths in proportion to
   ``v_max * sweep width`` (:mod:`planner.patterns.team_split`), side by side across the axis the
   starts spread along, in the starts' order (the box's mass fraction that of the best split-area
   lawnmowers on that axis); each vehicle's first plan searches the prior of its strip (the cut lines
   extended over the area).
2. **Separated starts.** Beside the strip plans, two teams separated by construction: the split-area
   lawnmowers flown (:func:`split_pattern_team`: compiled patterns over the strips, cut across either axis,
   every pair certified apart) and, only when no choice among those is certified apart, every vehicle planned
   inside its own region of the area (:func:`planner.patterns.team_split.team_regions`) with the others'
   regions, grown by ``separation_m / 2 - safety_distance_m``, as no-fly zones: two such vehicles stay
   ``separation_m`` apart at every instant. Every vehicle's start plan is the choice, among its
   options, with the fewest pairs too close and then the least team J.
3. **Rounds.** Vehicle by vehicle, the others' plans fixed, the vehicle first tries its other start
   plans, then is replanned (warm-started from its plan) on the weights ``f_j exp(-sum_{u != v} E_u,j)``:
   its own J on those weights is the team's J, so a better plan for it is a better team plan. A plan is
   kept only when the team's J drops and its separation from every other vehicle is certified (or when
   it brings fewer pairs too close: a repair comes first); a replan too close is tried once more
   inside its region. A team that starts certified stays so, never worse than the flown patterns.
4. **Certificate.** Every pair's separation is certified for every instant
   (:mod:`planner.curves.separation`); the team plan is feasible only when every pair and every
   vehicle's own certificate hold. Pairs still too close get a repair (replanned with the prior near
   the other's path removed); a pair that still fails is reported, never returned as feasible.
5. **Judged where the grid resolves the cameras.** When the mission's grid or samples do not, J on them can pay
   for threading samples through the nodes: every choice above (the flown layout, the start plans, a round's
   replan) compares J on a grid that does (:class:`TeamJudge`, ``RESOLVE`` nodes per camera range), and before the
   certificate the team and the flown split patterns are judged once more on one twice as fine (as the
   single-vehicle guard judges), the patterns returned when the team is worse there, a note giving both J.
   The plan file's ``objective`` is J on the mission's grid, as every plan file's.

The time budget (``planner.time_budget_s``) is the whole team's: every single-vehicle call gets
what is left of it shared by the calls still to make, a strip plan ``STRIP_WEIGHT`` shares (the split
and the flown patterns are part of the budget).
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planner.curves import bernstein
from planner.curves.separation import PairSeparation, pair_separation, team_separation
from planner.curves.trajectory import CompositeTrajectory, Trajectory
from planner.errors import PlanCancelled
from planner.formats.mission import CircleObstacle, GridTarget, Mission, PolygonObstacle
from planner.formats.planfile import PlanFile
from planner.formats.teamfile import (
    PairCertificate,
    TeamCertificate,
    TeamPlanFile,
    TeamSolverReport,
    TeamVehiclePlan,
)
from planner.patterns.plans import pieces_candidate
from planner.patterns.team_split import (
    SplitLawnmower,
    SplitLayout,
    node_objectives,
    split_lawnmowers,
    start_axis,
    strip_masks,
    strip_patterns,
    team_regions,
)
from planner.planning.ladder import candidate_plan_file, plan_mission
from planner.planning.pattern_guard import resolved_team_judgement
from planner.program.context import build_context
from planner.program.objective import DetectionObjective
from planner.program.resolved import RESOLVE, resolution, resolved_mission
from planner.program.team_objective import others_weights, pose_exposure, team_miss

Progress = Callable[[float, str], None]

TEAM_ROUNDS = 2  # rounds of one-vehicle-at-a-time replans after the split starts
IMPROVE_RTOL = 1e-6  # a replan is kept when it lowers the team's J by more than this share
CERTIFY_RESERVE = 0.04  # share of the budget kept for the separation certificate and the report
REPAIRS = 2  # replans of a vehicle still too close to another after the rounds
REPAIR_SHARE = 0.1  # share of the budget kept for them (unused when every pair holds)
FENCE_SLACK_M = 0.1  # a fenced vehicle stays this much beyond half the separation from the others' regions
START_ROOM_M = 1.0  # and its start this much beyond its fences' safety distance
SPLIT_PATTERN_TRIES = 6  # the best layouts of the split-area lawnmowers (idealised J) compiled as flyable patterns
# and the best few of each lane spacing: the idealised ranking favours lanes closer than a turn's diameter,
# whose flown turns (loops) cost the most time (1 km², three vehicles: the best idealised layout flew J 0.54,
# one of 1.5 camera half widths 0.48, a tenth better than its idealised J)
SPLIT_PATTERN_PER_SPACING = 2
STRIP_WEIGHT = 2.0  # a vehicle's strip plan gets this many times a later call's share of the budget (measured
# on the 1 km² team of three: the first plans' J counts more than the rounds' small steps)
MIN_CALL_S = 0.5  # the least budget one vehicle's plan gets (a late call still ends with a certified plan)
FENCE_CIRCLES_MAX = 400  # a team replan is fenced off the others' paths by at most this many no-fly circles


@dataclass(frozen=True)
class TeamResult:
    """Result of :func:`plan_team`: ``success`` only for a certified feasible team plan (every vehicle and pair)."""

    success: bool
    message: str
    plan: TeamPlanFile
    objective: float | None
    tried: list[dict[str, Any]] = field(default_factory=list)


def vehicle_names(mission: Mission) -> list[str]:
    return ["vehicle"] if mission.team is None else [v.name for v in mission.team.vehicles]


def separation_m(mission: Mission) -> float:
    """The team's separation distance (the safety distance for a mission without a team)."""
    return mission.team.separation_m if mission.team is not None else max(mission.safety_distance_m, 1e-9)


def plan_exposure(obj: DetectionObjective, plan: PlanFile, mission: Mission) -> np.ndarray:
    """Exposure ``(N,)`` of every grid node from one vehicle's plan, on the mission's time samples."""
    times = np.linspace(0.0, plan.duration_s, mission.planner.time_samples)
    traj = plan.trajectory()
    poses, psi = traj.position(times), traj.heading_psi(times)
    if mission.start_psi_rad is not None and not np.hypot(*traj.velocity(times[:1])[0]) > 1e-9:
        psi[0] = mission.start_psi_rad  # a vehicle standing at the start looks along its start heading
    return pose_exposure(obj, poses, psi, plan.duration_s)


@dataclass(frozen=True)
class TeamJudge:
    """Where a team's plans are compared: every vehicle's camera on a grid, its prior, and what that grid is.

    On the mission's own grid when it resolves the cameras; else on the mission resolved to ``RESOLVE`` nodes
    (and samples' travel) per camera range, where threading samples through the nodes earns nothing: on the 1 km²
    wide mission's 20 m grid a team of two flying the split patterns has J 0.530 and its optimised strips 0.536,
    but 0.555 and 0.548 resolved, so the grid would start the rounds from the worse of the two."""

    objectives: tuple[DetectionObjective, ...]
    members: tuple[Mission, ...]
    prior: np.ndarray
    where: str  # "" on the mission's own grid

    def exposure(self, v: int, plan: PlanFile) -> np.ndarray:
        """Exposure ``(N,)`` of this grid's nodes from vehicle ``v``'s ``plan``."""
        return plan_exposure(self.objectives[v], plan, self.members[v])

    def miss(self, exposures: list[np.ndarray] | tuple[np.ndarray, ...]) -> float:
        """The team's J on this grid: every camera misses."""
        return team_miss(self.prior, exposures)


def team_judge(mission: Mission, objs: list[DetectionObjective] | None = None) -> TeamJudge:
    """The :class:`TeamJudge` of ``mission``'s team plans (``objs``: the cameras on the mission's grid, when built)."""
    members = mission.members()
    res = resolution(mission, per_range=RESOLVE)
    if res.resolved:
        own = objs if objs is not None else node_objectives([build_context(m) for m in members])
        return TeamJudge(tuple(own), tuple(members), own[0].weights, "")
    fine = resolved_mission(mission, res).members()
    fine_objs = node_objectives([build_context(m) for m in fine])
    return TeamJudge(tuple(fine_objs), tuple(fine), fine_objs[0].weights,
                 f"on a grid that resolves the cameras ({res.cell_m:.3g} m nodes, {res.step_m:.3g} m between samples)")


def _on_prior(member: Mission, values: np.ndarray, budget_s: float) -> Mission:
    """``member`` searching the grid prior ``values`` ``(N,)`` within ``budget_s``."""
    if not float(values.max(initial=0.0)) > 0.0:
        values = np.ones_like(values)
    target = GridTarget(kind="grid", values=[float(v) for v in values])
    opts = member.planner.model_copy(update={"time_budget_s": budget_s})
    return member.model_copy(update={"target": target, "planner": opts})


def _near_path(cells_xy: np.ndarray, poses_xy: np.ndarray, radius_m: float) -> np.ndarray:
    """Bool ``(N,)``: nodes within ``radius_m`` of any of the sampled positions ``(K, 2)``."""
    near = np.zeros(len(cells_xy), dtype=bool)
    for p in poses_xy:  # a loop over the path's samples, each a vectorised test of every node
        near |= np.hypot(cells_xy[:, 0] - p[0], cells_xy[:, 1] - p[1]) <= radius_m
    return near


def _fenced(member: Mission, fences: list[PolygonObstacle]) -> Mission:
    """``member`` with the other vehicles' regions (grown) as no-fly zones besides its own obstacles."""
    return member.model_copy(update={"obstacles": [*member.obstacles, *fences]})


def _reachable(fenced: Mission, values: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """``values`` ``(N,)`` on the nodes ``fenced`` may fly over (its fences and obstacles out), or ``fallback`` there when
    none of ``values``' mass is left (a region whose likely nodes all lie under its fences)."""
    free = build_context(_on_prior(fenced, np.ones_like(values), fenced.planner.time_budget_s)).free.ravel()
    kept = values * free
    return kept if float(kept.max(initial=0.0)) > 0.0 else fallback * free


Option = tuple[str, PlanFile, np.ndarray, np.ndarray]  # label, plan, exposure on the mission's grid and the judge's


def _best_choice(options: list[list[Option]], judge: TeamJudge, sep: float) -> tuple[list[int], int]:
    """The plan of every vehicle among its ``options`` with the fewest faults (pairs closer than ``sep`` and plans
    failing their own certificate), the lowest team J by ``judge`` among those; and how many pairs are too close.
    Every pair of options is certified once."""
    holds: dict[tuple[int, int, int, int], bool] = {}

    def apart(u: int, a: int, v: int, b: int) -> bool:
        if (u, a, v, b) not in holds:
            holds[(u, a, v, b)] = pair_separation(options[u][a][1].pieces(), options[v][b][1].pieces(),
                                                  separation_m=sep).holds
        return holds[(u, a, v, b)]
    best: tuple[int, float, list[int], int] | None = None
    for combo in itertools.product(*[range(len(o)) for o in options]):  # at most 3^V choices (strip, pattern, region)
        bad = sum(not apart(u, combo[u], v, combo[v]) for u in range(len(combo)) for v in range(u + 1, len(combo)))
        unfit = sum(not options[v][k][1].feasible for v, k in enumerate(combo))
        value = judge.miss([options[v][k][3] for v, k in enumerate(combo)])
        if best is None or (bad + unfit, value) < best[:2]:
            best = (bad + unfit, value, list(combo), bad)
    assert best is not None
    return best[2], best[3]


@dataclass(frozen=True)
class SplitPatternTeam:
    """The split-area lawnmowers flown: every vehicle's certified pattern plan over its strip, and the team's J
    (``objective`` on the mission's grid; ``judged`` the exposures and ``judged_objective`` the J by the
    :class:`TeamJudge` that chose it)."""

    plans: tuple[PlanFile, ...]
    exposures: tuple[np.ndarray, ...]
    objective: float
    label: str
    judged: tuple[np.ndarray, ...]
    judged_objective: float


def split_pattern_team(mission: Mission, reference: SplitLawnmower, *, tries: int = SPLIT_PATTERN_TRIES,
                       should_stop: Callable[[], bool] | None = None, judge: TeamJudge | None = None) -> SplitPatternTeam | None:
    """The best by ``judge`` (default :func:`team_judge`) of the ``tries`` best split-area lawnmower layouts (by
    idealised J) compiled as every vehicle's ``planner.pattern`` plan (real turns, the transit from its start)
    whose vehicles are all certified and every pair certified ``separation_m`` apart; None when none is (a strip
    too narrow for the turns, say)."""
    members = mission.members()
    objs = node_objectives([build_context(m) for m in members])
    prior = objs[0].weights
    judge = judge if judge is not None else team_judge(mission, objs)
    sep = separation_m(mission)
    best: SplitPatternTeam | None = None
    for layout in _pattern_layouts(reference.ranked, tries):  # a loop over a dozen layouts
        if should_stop is not None and should_stop():
            raise PlanCancelled("team planning was cancelled")
        plans: list[PlanFile] = []
        try:
            for m, spec in zip(members, strip_patterns(mission, layout), strict=True):
                res = plan_mission(m.model_copy(update={"planner": m.planner.model_copy(update={"pattern": spec})}))
                if not res.success:
                    break
                plans.append(res.plan)
        except PlanCancelled:
            raise
        except ValueError:  # the pattern cannot be flown over this strip (no track fits between its turns)
            continue
        if len(plans) < len(members) or not all(p.holds for p in team_separation([p.pieces() for p in plans],
                                                                                separation_m=sep)):
            continue
        judged = tuple(judge.exposure(v, p) for v, p in enumerate(plans))
        value = judge.miss(judged)
        if best is None or value < best.judged_objective:
            label = (f"the likeliest {layout.mass_fraction:.0%} box across {'xy'[layout.split.axis]}, tracks "
                     f"{layout.track_deg:g} deg, {layout.spacing_factor:g} camera half widths apart")
            exposures = tuple(plan_exposure(o, p, m) for o, p, m in zip(objs, plans, members, strict=True))
            best = SplitPatternTeam(tuple(plans), exposures, team_miss(prior, exposures), label, judged, value)
    return best


def _pattern_layouts(ranked: tuple[SplitLayout, ...], tries: int) -> list[SplitLayout]:
    """The layouts to fly as patterns: the ``tries`` best by idealised J, then the
    :data:`SPLIT_PATTERN_PER_SPACING` best of every other lane spacing (best first within each)."""
    chosen = list(ranked[:tries])
    for factor in sorted({lay.spacing_factor for lay in ranked}):
        chosen += [lay for lay in ranked if lay.spacing_factor == factor and lay not in chosen][:SPLIT_PATTERN_PER_SPACING]
    return chosen


def _resolved_guard(mission: Mission, plans: list[PlanFile], flown: SplitPatternTeam) -> tuple[bool, str] | None:
    """Where the mission's grid or samples do not resolve the cameras, the optimised team and the flown split-area
    lawnmowers judged on a grid that does (:func:`resolved_team_judgement`, as the single-vehicle guard judges):
    whether the patterns are better there, and a note naming both J; None on a resolved mission.
    The team's rounds compare J on the mission's grid, where threading samples through the nodes pays (a team of
    four on the 1 km² wide mission: 0.327 on its 20 m grid, 0.373 resolved, against the flown patterns' 0.360)."""
    judged = resolved_team_judgement(mission, [p.pieces() for p in plans], [p.pieces() for p in flown.plans])
    if judged is None:
        return None
    if judged.pattern < judged.plan:
        return True, (f"the split-area lawnmowers flown are returned: J {judged.pattern:.6f} {judged.where}, the "
                      f"optimised team's {judged.plan:.6f}")
    return False, f"J {judged.where}: the team {judged.plan:.6f}, the split-area lawnmowers flown {judged.pattern:.6f}"


def _too_close(plans: list[PlanFile], v: int, plan: PlanFile, sep: float) -> list[int]:
    """The other vehicles whose plans ``plan`` (vehicle ``v``'s) is not certified ``sep`` apart from."""
    return [u for u in range(len(plans)) if u != v
            and not pair_separation(plans[u].pieces(), plan.pieces(), separation_m=sep).holds]


def plan_team(mission: Mission, *, progress: Progress | None = None, should_stop: Callable[[], bool] | None = None,
              rounds: int = TEAM_ROUNDS) -> TeamResult:
    """Plan every vehicle of ``mission.team`` jointly (module docstring); a mission without a team is a team of one."""
    t0 = time.perf_counter()
    report = progress or (lambda fraction, message: None)
    members = mission.members()
    names = vehicle_names(mission)
    count = len(members)
    sep = separation_m(mission)
    contexts = [build_context(m) for m in members]
    objs = node_objectives(contexts)
    prior = objs[0].weights
    judge = team_judge(mission, objs)
    budget = mission.planner.time_budget_s
    deadline = t0 + (1.0 - CERTIFY_RESERVE - REPAIR_SHARE) * budget
    repair_deadline = t0 + (1.0 - CERTIFY_RESERVE) * budget
    tried: list[dict[str, Any]] = []
    notes: list[str] = []
    # strips side by side across the axis the starts spread along (no vehicle crosses another to its strip);
    # the box's mass fraction from the best split-area lawnmowers on that axis
    axis = start_axis(np.array([c.start for c in contexts]))
    # every split layout across either axis once: the flown patterns may take any (below), the strips the best
    # across the starts' axis
    every = split_lawnmowers(mission) if count > 1 else None
    reference = (None if every is None else
                 next(lay for lay in every.ranked if axis is None or lay.split.axis == axis))
    if reference is not None:
        masks = strip_masks(contexts[0], reference.split)
        notes.append(f"split: the likeliest {reference.mass_fraction:.0%} box in strips across "
                     f"{'xy'[reference.split.axis]}; split-area lawnmowers on that split J {reference.objective:.6f}")
    else:
        masks = np.ones((1, len(prior)), dtype=bool)
    # regions: the area cut between the vehicles so that each holds its start and its strip; a vehicle kept
    # inside its own region, fenced off the others' grown by what separation needs, is separated by construction
    regions = None
    grow = [sep / 2 - m.safety_distance_m + FENCE_SLACK_M for m in members]
    if reference is not None:
        clearance = max(max(g, 0.0) + 2 * m.safety_distance_m for g, m in zip(grow, members, strict=True)) + START_ROOM_M
        regions = team_regions(mission, reference.split, clearance_m=clearance)
        notes.append("regions: none of the strips' orders gives every start room inside its own region"
                     if regions is None else
                     "regions: the area cut between the vehicles (strips in the order "
                     + ", ".join(names[v] for v in regions.split.order) + f"), each fenced {sep / 2:g} m off the others")
    region_masks = regions.masks(contexts[0].grid.cells_xy) if regions is not None else masks
    calls = count * (1 + (rounds if count > 1 else 0))  # V more when the region plans are needed

    def per_call(done: int) -> float:  # what is left of the budget, shared by the calls still to make
        strips_left = max(count - done, 0)
        weight = strips_left * STRIP_WEIGHT + max(calls - max(done, count), 0)
        share = (STRIP_WEIGHT if done < count else 1.0) / max(weight, 1.0)
        return max((deadline - time.perf_counter()) * share, MIN_CALL_S)
    # the split-area lawnmowers flown as patterns first (a second or two): the strip plans share what is left
    # over strips cut across either axis: a flown layout is kept only with every pair certified apart, so the
    # strips need not follow the starts (1 km², two vehicles: the best flown across the other axis, J 0.540
    # resolved, against 0.555 across the starts' axis)
    flown = split_pattern_team(mission, every, should_stop=should_stop, judge=judge) if every is not None else None
    options: list[list[Option]] = []
    done = 0
    for v in range(count):
        if should_stop is not None and should_stop():
            raise PlanCancelled("team planning was cancelled")
        report(done / calls, f"{names[v]}: its strip")
        res = plan_mission(_on_prior(members[v], prior * masks[v], per_call(done)), should_stop=should_stop)
        done += 1
        tried.append({"vehicle": names[v], "stage": "strip", "objective": res.objective, "feasible": res.success})
        options.append([("strip", res.plan, plan_exposure(objs[v], res.plan, members[v]), judge.exposure(v, res.plan))])
    if flown is not None:  # a certified, separated team of its own: the team plan is never worse than it
        notes.append(f"split-area lawnmowers flown as patterns ({flown.label}): J {flown.objective:.6f}")
        for v in range(count):
            options[v].append(("split pattern", flown.plans[v], flown.exposures[v], flown.judged[v]))
    pick, bad = _best_choice(options, judge, sep)
    # no certified team among those (no flown patterns, strip plans too close): the regions' plans
    if regions is not None and (bad or not all(options[v][k][1].feasible for v, k in enumerate(pick))):
        calls += count
        for v in range(count):
            if should_stop is not None and should_stop():
                raise PlanCancelled("team planning was cancelled")
            report(done / calls, f"{names[v]}: its region")
            fenced = _fenced(members[v], regions.fences(v, grow[v]))
            values = _reachable(fenced, prior * region_masks[v], prior)
            again = plan_mission(_on_prior(fenced, values, per_call(done)), should_stop=should_stop)
            done += 1
            tried.append({"vehicle": names[v], "stage": "region", "objective": again.objective,
                          "feasible": again.success})
            if again.success:
                options[v].append(("region", again.plan, plan_exposure(objs[v], again.plan, members[v]),
                                   judge.exposure(v, again.plan)))
        # an uncertified strip plan is only kept when its region gave no certified plan either
        options = [[o for o in opts if o[1].feasible] or opts[:1] for opts in options]
    pick, bad = _best_choice(options, judge, sep)
    plans = [options[v][k][1] for v, k in enumerate(pick)]
    exposures = [options[v][k][2] for v, k in enumerate(pick)]
    judged = [options[v][k][3] for v, k in enumerate(pick)]
    notes.append("starts: " + ", ".join(f"{names[v]} its {options[v][k][0]} plan" for v, k in enumerate(pick))
                 + (f" ({bad} pair{'s' if bad != 1 else ''} too close)" if bad else " (every pair certified apart)"))
    value = judge.miss(judged)
    j_after = [value]
    accepted = 0
    for r in range(rounds if count > 1 else 0):
        for v in range(count):
            if time.perf_counter() > deadline or (should_stop is not None and should_stop()):
                break
            report(done / calls, f"{names[v]}: round {r + 1}")
            bad_old = _too_close(plans, v, plans[v], sep)
            for label, plan, e_opt, j_opt in options[v]:  # its other start plans first: one may now fit beside the others
                if plan is plans[v]:
                    continue
                bad_opt = _too_close(plans, v, plan, sep)
                opt_value = judge.miss([j_opt if u == v else e for u, e in enumerate(judged)])
                if len(bad_opt) < len(bad_old) or (len(bad_opt) == len(bad_old)
                                                   and opt_value < value * (1 - IMPROVE_RTOL)):
                    tried.append({"vehicle": names[v], "stage": f"round {r + 1}, its {label} plan",
                                  "objective": opt_value, "feasible": not bad_opt, "accepted": True})
                    plans[v], exposures[v], judged[v], value, bad_old = plan, e_opt, j_opt, opt_value, bad_opt
                    accepted += 1
            weights = others_weights(prior, exposures, v)
            tries = [(f"round {r + 1}", members[v], weights)]
            if regions is not None:  # a replan too close to the others is tried again inside the vehicle's region
                fenced = _fenced(members[v], regions.fences(v, grow[v]))
                tries.append((f"round {r + 1}, in its region", fenced,
                              _reachable(fenced, weights * region_masks[v], weights)))
            for stage, member, w in tries:  # a loop over at most two tries
                if stage != tries[0][0] and time.perf_counter() > deadline:
                    break
                res = plan_mission(_on_prior(member, w, per_call(done)), should_stop=should_stop,
                                   warm_start=plans[v].pieces())
                done += 1
                if not res.success:
                    tried.append({"vehicle": names[v], "stage": stage, "objective": None, "feasible": False})
                    continue
                e_new, j_new = plan_exposure(objs[v], res.plan, members[v]), judge.exposure(v, res.plan)
                new_value = judge.miss([j_new if u == v else e for u, e in enumerate(judged)])
                bad_new = _too_close(plans, v, res.plan, sep)
                # a replan that brings fewer pairs too close is kept (repair first); else one as clear with a lower J
                keep = len(bad_new) < len(bad_old) or (len(bad_new) == len(bad_old)
                                                       and new_value < value * (1 - IMPROVE_RTOL))
                tried.append({"vehicle": names[v], "stage": stage, "objective": new_value,
                              "feasible": not bad_new, "accepted": keep})
                if keep:
                    plans[v], exposures[v], judged[v], value = res.plan, e_new, j_new, new_value
                    accepted += 1
                if keep or len(bad_new) <= len(bad_old):  # kept, or no closer than before: no second try
                    break
        j_after.append(value)
    for _ in range(REPAIRS if count > 1 else 0):  # pairs still too close: replan one of each away from the other
        close = [(u, v) for v in range(count) for u in _too_close(plans, v, plans[v], sep) if u < v]
        if not close or (should_stop is not None and should_stop()):
            break
        u, v = close[0]
        times = np.linspace(0.0, mission.nominal_duration_s, mission.planner.time_samples)
        radius = sep + max(c.sensor.range_max_m for c in contexts)
        near = _near_path(contexts[0].grid.cells_xy, plans[u].trajectory().position(times), radius)
        weights = others_weights(prior, exposures, v) * region_masks[v] * ~near
        res = plan_mission(_on_prior(members[v], weights, max(repair_deadline - time.perf_counter(), MIN_CALL_S)),
                           should_stop=should_stop)
        before, after = _too_close(plans, v, plans[v], sep), _too_close(plans, v, res.plan, sep)
        keep = res.success and len(after) < len(before)
        tried.append({"vehicle": names[v], "stage": f"repair, away from {names[u]}", "feasible": not after,
                      "accepted": keep})
        if not keep:
            break
        plans[v], exposures[v], judged[v] = res.plan, plan_exposure(objs[v], res.plan, members[v]), judge.exposure(v, res.plan)
        value = judge.miss(judged)
        notes.append(f"{names[v]}: replanned away from {names[u]}'s path to keep {sep:g} m apart")
    if flown is not None and any(a is not b for a, b in zip(plans, flown.plans, strict=True)):
        report(1.0, "judging the team against the split-area lawnmowers flown, on a grid that resolves the cameras")
        verdict = _resolved_guard(mission, plans, flown)
        if verdict is not None:
            patterns_better, note = verdict
            notes.append(note)
            if patterns_better:
                plans, exposures, judged = list(flown.plans), list(flown.exposures), list(flown.judged)
                value = flown.judged_objective
    report(1.0, "certifying separation")
    pairs = team_separation([p.pieces() for p in plans], separation_m=sep)
    elapsed = time.perf_counter() - t0
    notes.append(f"team J{' ' + judge.where if judge.where else ''} after the starts and each round: "
                 + ", ".join(f"{j:.6f}" for j in j_after) + (f"; returned {value:.6f}" if judge.where else ""))
    objective = team_miss(prior, exposures)  # on the mission's grid, as every plan file's J
    team_plan = team_plan_file(mission, plans, pairs, objective=objective, exposures=exposures, prior=prior,
                               time_s=elapsed, rounds=rounds if count > 1 else 0, accepted=accepted, notes=notes)
    return TeamResult(team_plan.feasible, team_plan.message, team_plan, objective, tried)


def _team_certificate(names: list[str], plans: list[PlanFile], pairs: tuple[PairSeparation, ...], sep: float, *,
                     at_s: float = 0.0) -> TeamCertificate:
    """The team certificate of ``plans`` (named ``names``): every pair's separation and the violations,
    a plan failing its own certificate or a pair closer than ``sep`` (instants named in team plan time,
    the plans starting at the team's ``at_s``)."""
    where = " of the team plan" if at_s else ""
    violations = [f"{names[v]}: " + "; ".join(p.certificate.violations or [p.message]) for v, p in enumerate(plans)
                  if not p.feasible]
    violations += [f"{names[p.first]} and {names[p.second]} may come {p.lower_bound_m:.3f} m apart (closest found "
                   f"{p.sampled_min_m:.3f} m at {at_s + p.at_time_s:.3f} s{where}), closer than separation_m {sep:g}"
                   for p in pairs if not p.holds]
    return TeamCertificate(separation_m=sep, violations=violations, pairs=[
        PairCertificate(first=names[p.first], second=names[p.second], min_separation_lower_bound_m=p.lower_bound_m,
                        min_separation_sampled_m=p.sampled_min_m, at_time_s=p.at_time_s, holds=p.holds)
        for p in pairs])


def team_plan_file(mission: Mission, plans: list[PlanFile], pairs: tuple[PairSeparation, ...], *, objective: float,
                   exposures: list[np.ndarray], prior: np.ndarray, time_s: float, rounds: int, accepted: int,
                   notes: list[str]) -> TeamPlanFile:
    """The team plan file: every plan (its ``objective`` the vehicle's J alone on the prior) and the certificate."""
    names = vehicle_names(mission)
    cert = _team_certificate(names, plans, pairs, separation_m(mission))
    feasible = not cert.violations
    alone = [p.model_copy(update={"objective": team_miss(prior, [e])}) for p, e in zip(plans, exposures, strict=True)]
    least = min((p.lower_bound_m for p in pairs), default=None)
    message = ("certified feasible" + (f": every pair at least {least:.3f} m apart" if least is not None else "")
               if feasible else "infeasible: " + "; ".join(cert.violations))
    return TeamPlanFile(
        mission=mission.name, duration_s=plans[0].duration_s, objective=objective, feasible=feasible,
        vehicles=[TeamVehiclePlan(name=n, plan=p) for n, p in zip(names, alone, strict=True)], certificate=cert,
        solver=TeamSolverReport(status="certified" if feasible else "infeasible", time_s=round(time_s, 6),
                                rounds=rounds, accepted=accepted, notes=notes),
        message=message,
    )


def splice_member_replan(team: TeamPlanFile, member: str, replan: PlanFile, *, at_s: float,
                         origin_s: float = 0.0) -> TeamPlanFile:
    """The rest of ``team`` from team plan time ``at_s``, with ``member``'s plan replaced by ``replan``
    (planned from where that vehicle is at ``at_s``, for the rest of the team's duration), every
    pair certified again for every instant of the rest: a member's replan is certified against the
    plans the others are committed to before it is flown.

    The others' plans are their remainders from ``at_s`` (:meth:`PlanFile.remainder`: their
    certificates hold on every sub-interval); the result's plan time 0 is the team's ``at_s``. It is
    ``feasible`` only when ``replan`` and every pair hold; :class:`ValueError` names a member not in
    the team, an ``at_s`` outside the plan, or a replan whose duration is not the rest's. ``origin_s``:
    the team plan time of ``team``'s time 0 (a team plan spliced before), for the messages' instants.
    """
    names = [v.name for v in team.vehicles]
    if member not in names:
        raise ValueError(f"no vehicle {member!r} in the team plan; it has {names}")
    if not (0.0 <= at_s < team.duration_s):
        raise ValueError(f"at_s must be within the team plan's [0, {team.duration_s:g}) s, got {at_s:g}")
    rest = team.duration_s - at_s
    if abs(replan.duration_s - rest) > 1e-6 * max(1.0, rest):
        raise ValueError(f"a team replan must last the rest of the team plan, {rest:.3f} s from {at_s:.3f} s; "
                         f"it lasts {replan.duration_s:.3f} s")
    plans = [replan if v.name == member else v.plan.remainder(at_s) for v in team.vehicles]
    sep = float(team.certificate.separation_m)
    pairs = team_separation([p.pieces() for p in plans], separation_m=sep)
    cert = _team_certificate(names, plans, pairs, sep, at_s=origin_s + at_s)
    violations = cert.violations
    feasible = not violations
    what = f"{member} replanned from team plan time {origin_s + at_s:.3f} s"
    least = min((p.lower_bound_m for p in pairs), default=None)
    message = (f"{what}: certified feasible" + (f", every pair at least {least:.3f} m apart" if least is not None else "")
               if feasible else f"{what}: infeasible: " + "; ".join(violations))
    return TeamPlanFile(
        mission=team.mission, duration_s=replan.duration_s, objective=None, feasible=feasible,
        vehicles=[TeamVehiclePlan(name=n, plan=p) for n, p in zip(names, plans, strict=True)], certificate=cert,
        solver=TeamSolverReport(status="certified" if feasible else "infeasible",
                                notes=[f"{what}; the others fly their committed plans from there",
                                       *team.solver.notes]),
        message=message,
    )


def member_curve_plan(mission: Mission, curve: Trajectory | CompositeTrajectory, *, note: str = "") -> PlanFile:
    """``curve`` (a member's replan, its time 0 the team plan time it switches at) as a plan file of
    ``mission`` (the member's own mission), certified for every instant against that mission's limits,
    area and obstacles by the same certificate as every plan (none of the replanner's own checks is
    trusted); ``feasible`` only when it holds. Its pieces of lower degree (a rejoined tail of the
    committed plan) are elevated to the highest, the same curves."""
    segments = curve.segments if isinstance(curve, CompositeTrajectory) else (curve,)
    degree = max(s.degree for s in segments)
    pieces = [(bernstein.elevate(np.asarray(s.cpts, dtype=float), degree) if s.degree < degree
               else np.asarray(s.cpts, dtype=float), float(s.duration_s)) for s in segments]
    t0 = time.perf_counter()
    cand = pieces_candidate(build_context(mission), pieces, name="a team member's replan", label="the replan",
                            status="replan", t0=t0)
    return candidate_plan_file(mission, cand, evaluations=0, time_s=time.perf_counter() - t0,
                               notes=[note] if note else [])


def exposure_objectives(missions: Mapping[str, Mission]) -> dict[str, DetectionObjective]:
    """Every member's camera on the grid nodes (by team vehicle name, from its own mission), to
    measure what its plan exposes (:func:`member_search_map`); build once per team."""
    return {name: node_objectives([build_context(m)])[0] for name, m in missions.items()}


def member_search_map(team: TeamPlanFile, member: str, missions: Mapping[str, Mission],
                      objectives: Mapping[str, DetectionObjective], values: np.ndarray, *, at_s: float) -> np.ndarray:
    """The map ``values`` (flat, the mission's grid) a member's in-flight replan from ``team``'s plan
    time ``at_s`` searches: times ``exp(-E)``, ``E`` the exposure of the others' committed plans over
    their rest (each with its own camera, ``objectives``, on its own mission's time samples, ``missions``),
    normalised to sum to 1. Its J there is
    the team's up to a constant factor: a member replans for what the others leave."""
    flat = np.asarray(values, dtype=float).ravel()
    exposure = np.zeros_like(flat)
    for v in team.vehicles:
        if v.name == member or at_s >= v.plan.duration_s:
            continue
        obj = objectives[v.name]
        if len(obj.weights) != flat.size:
            raise ValueError(f"the map has {flat.size} nodes, {v.name}'s camera objective {len(obj.weights)}")
        exposure += plan_exposure(obj, v.plan.remainder(at_s), missions[v.name])
    out = flat * np.exp(-exposure)
    total = float(out.sum())
    return flat / float(flat.sum()) if not total > 0.0 else out / total


def fence_off_team(team: TeamPlanFile, member: str, mission: Mission, *, at_s: float) -> Mission:
    """``mission`` (``member``'s replan: its own single-vehicle mission from where it is at team plan
    time ``at_s``) with no-fly circles along every other vehicle's rest of plan, so that a plan kept
    ``safety_distance_m`` off them stays the team's ``separation_m`` from every point the others will
    fly: separated for every instant whatever the timing (the spliced plan is certified again by
    :func:`splice_member_replan`).

    Circles of radius ``R = sep - safety + d / 2`` at arc-length spacing ``d = sep`` along each path:
    a point ``R + safety`` from every centre is at least ``sep`` from the path between two of them.
    :class:`ValueError` when the vehicle is already closer to another's path than that.
    """
    names = [v.name for v in team.vehicles]
    if member not in names:
        raise ValueError(f"no vehicle {member!r} in the team plan; it has {names}")
    sep = float(team.certificate.separation_m)
    spacing = sep
    radius = sep - float(mission.safety_distance_m) + spacing / 2.0
    if radius <= 0.0:
        raise ValueError(f"safety_distance_m {mission.safety_distance_m:g} is above 1.5 x separation_m {sep:g}: "
                         "the obstacle margin alone keeps the vehicle apart, no fence is drawn")
    start = np.asarray(mission.start.position_m, dtype=float)
    circles: list[CircleObstacle] = []
    for v in team.vehicles:
        if v.name == member:
            continue
        traj = v.plan.trajectory()
        t = np.linspace(at_s, v.plan.duration_s, max(2, int(np.ceil((v.plan.duration_s - at_s) * 20.0)) + 1))
        xy = traj.position(t)
        arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
        marks = np.arange(0.0, float(arc[-1]) + spacing, spacing)
        centres = np.column_stack([np.interp(marks, arc, xy[:, 0]), np.interp(marks, arc, xy[:, 1])])
        centres = np.vstack([centres, xy[-1]])  # and where it hovers at its end
        gap = float(np.hypot(*(centres - start).T).min())
        if gap < radius + float(mission.safety_distance_m):
            raise ValueError(f"{member} at ({start[0]:.1f}, {start[1]:.1f}) m is {gap:.1f} m from where {v.name} will "
                             f"fly, within the {radius + float(mission.safety_distance_m):.1f} m its fence needs for "
                             f"separation_m {sep:g}: no replan of {member} can be certified apart from it from here")
        circles += [CircleObstacle(kind="circle", center_m=(float(x), float(y)), radius_m=radius) for x, y in centres]
        if len(circles) > FENCE_CIRCLES_MAX:
            raise ValueError(f"the others' paths need more than {FENCE_CIRCLES_MAX} fence circles of {radius:.1f} m "
                             "(each a clearance constraint of every segment): too long to fence")
    return mission.model_copy(update={"obstacles": [*mission.obstacles, *circles]})


def team_replan_mission(mission: Mission, team: TeamPlanFile, member: str, replan: Mission, *,
                        at_s: float) -> tuple[Mission, str]:
    """What to plan for ``member``'s replan from team plan time ``at_s``: ``replan`` (its own mission
    from where it is, for the rest of the team plan, its prior the live map) searching what the
    others leave (the map times ``exp(-sum E_u)``, the others' exposure over the rest of their
    plans, each with its own camera: its J there is the team's) and fenced off the others' paths
    (:func:`fence_off_team`) when it is far enough from them to be. Returns the mission and a note
    saying which; the plan is certified against the others by :func:`splice_member_replan`."""
    names = vehicle_names(mission)
    if member not in names:
        raise ValueError(f"no vehicle {member!r} in the team; it has {names}")
    members = mission.members()
    ctx = build_context(replan)
    weights = ctx.target_prior().ravel()
    exposures = []
    for u, name in enumerate(names):
        if name == member:
            continue
        other = members[u]
        obj = node_objectives([build_context(other)])[0]
        if len(obj.weights) != len(weights):
            raise ValueError(f"the replan's grid has {len(weights)} nodes, the team mission's {len(obj.weights)}: "
                             "a team replan keeps the mission's planner.grid_points")
        exposures.append(plan_exposure(obj, team.plan_of(name).remainder(at_s), other))
    values = weights * np.exp(-np.sum(np.stack(exposures), axis=0)) if exposures else weights
    searching = _on_prior(replan, values, replan.planner.time_budget_s)
    others = ", ".join(n for n in names if n != member)
    try:
        fenced = fence_off_team(team, member, searching, at_s=at_s)
    except ValueError as exc:
        return searching, f"searching what the others ({others}) leave; not fenced off their paths ({exc})"
    return fenced, f"searching what the others ({others}) leave, fenced off their paths ({separation_m(mission):g} m)"
