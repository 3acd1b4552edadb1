"""A team plan judged by detection: the team, one vehicle flying as long, and split-area lawnmowers.

Every run draws one hidden target from the prior (a moving target random-walks, as in
:mod:`planner.evaluation.closedloop`) and one table of uniform draws ``u (K, V)``, one per camera
frame and vehicle. The three policies fly over the *same* target with the *same* draws (common
random numbers): vehicle ``v`` detects the target at frame ``k`` when ``u[k, v] < p_D`` of its camera
at the target's cell (thesis figure 4.1). The policies:

- ``team``: every vehicle flies its plan of the team plan file;
- ``single``: the first vehicle alone flies a plan of the whole mission for the same duration;
- ``split_lawnmowers``: every vehicle flies a lawnmower over its strip of the likeliest box at its
  v_max, idealised turns (:func:`planner.patterns.team_split.split_lawnmowers`).

A run is judged by its first true detection; the shares carry Wilson 95 % intervals and the team's
margin over each other policy a paired interval (:func:`planner.evaluation.closedloop.paired_margin`).
For a fixed target the exact shares by t_f (``1 - J``, no sampling noise) are given too.

:func:`team_effort_bound` is Koopman's lower bound on the team's J: J depends on the plans only through
every cell's total exposure ``S_j = sum_v E_v,j``, the exposures summed over the cells are at most
``sum_v K dt R_v`` (``R_v`` the most rate vehicle ``v``'s camera sums over the grid's lattice at any one
pose, :func:`planner.evaluation.bounds.lattice_rate_sum_max`), and ``sum_j f_j exp(-S_j)`` under that
total is least for ``S_j = max(0, ln(f_j / lambda))`` (the water level ``lambda`` bisected). No team plan,
flyable or not, separated or not, can do better.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from estimator.correction import footprints
from estimator.measurement import RandomWalk, sample_cells
from estimator.motion import steps_at
from estimator.sensor import SensorModel
from planner.curves.trajectory import CompositeTrajectory, Trajectory
from planner.evaluation.bounds import lattice_rate_sum_max
from planner.evaluation.closedloop import RunOutcome, paired_margin, summarise
from planner.formats.mission import Mission, UnknownTarget
from planner.formats.planfile import PlanFile
from planner.formats.teamfile import TeamPlanFile
from planner.patterns.lawnmower import sample_polyline
from planner.patterns.team_split import split_lawnmowers
from planner.program.context import Context, build_context

TEAM_POLICIES = ("team", "single", "split_lawnmowers")
WATER_STEPS = 200  # bisections of ln(lambda) in the bound's water filling


@dataclass(frozen=True)
class TeamBound:
    """Koopman's lower bound on a team's J (module docstring): ``j_lower`` and every vehicle's effort ``K dt R_v``."""

    j_lower: float
    efforts: tuple[float, ...]  # (V,) the most exposure, summed over the grid's cells, each vehicle's camera gives


def water_filling(weights: np.ndarray, effort: float) -> np.ndarray:
    """The spread ``S (N,)``, summing to ``effort``, of least ``sum_j f_j exp(-S_j)``: ``max(0, ln(f_j / lambda))``."""
    f = np.asarray(weights, dtype=float)
    if effort < 0 or not math.isfinite(effort):
        raise ValueError(f"effort must be a finite number >= 0, got {effort}")
    pos = f > 0
    out = np.zeros_like(f)
    if not pos.any() or effort == 0:
        return out
    logf = np.log(f[pos])
    lo, hi = float(logf.max()) - effort - 1.0, float(logf.max())  # at lo every cell gets more than effort in total
    for _ in range(WATER_STEPS):  # bisect ln(lambda): the spread's total decreases in it
        mid = 0.5 * (lo + hi)
        if np.maximum(logf - mid, 0.0).sum() > effort:
            lo = mid
        else:
            hi = mid
    out[pos] = np.maximum(logf - hi, 0.0)
    return out


@functools.lru_cache(maxsize=16)
def _rate_sum_upper(sensor: SensorModel, dx_m: float, dy_m: float) -> float:
    """``R``: the most rate one pose of ``sensor`` sums over the lattice (once per camera and grid: team mates share it)."""
    return lattice_rate_sum_max(sensor, dx_m, dy_m).upper


def team_effort_bound(mission: Mission) -> TeamBound:
    """Koopman's lower bound on the J of any plan of ``mission``'s team (a mission without a team: one vehicle)."""
    members = mission.members()
    contexts = [build_context(m) for m in members]
    if contexts[0].prior is None:
        raise ValueError("a bound on J needs a mission with a target prior (target.kind 'beta', 'beta_area', 'grid' ...)")
    if mission.target is not None and mission.target.kind == "unknown":
        raise ValueError("the bound holds for a target that stays put (J = sum f_j exp(-S_j)); target.kind 'unknown' "
                         "moves between frames, its J has a prediction step the bound does not cover")
    efforts = []
    for m, c in zip(members, contexts, strict=True):  # a loop over the vehicles
        k = m.planner.time_samples
        rate = _rate_sum_upper(c.sensor, c.grid.dx_m, c.grid.dy_m)
        efforts.append(k * (m.nominal_duration_s / (k - 1)) * rate)
    f = contexts[0].target_prior().ravel()
    spread = water_filling(f, float(sum(efforts)))
    return TeamBound(float(f @ np.exp(-spread)), tuple(float(e) for e in efforts))


@dataclass(frozen=True)
class TeamCompare:
    """Outcomes of every policy on the same runs, and what each policy flew."""

    runs: int
    duration_s: float
    outcomes: dict[str, list[RunOutcome]]
    # the share the runs estimate, exact for a fixed target (None: a moving one): 1 - prod(1 - p_D) over the frames,
    # the simulation's camera, not the planner's rate model 1 - J (docs/maths.md, "Which J")
    expected_shares: dict[str, float | None]
    labels: dict[str, str]

    def summary(self) -> dict[str, Any]:
        """The operator's figures: per policy the detected share (Wilson 95 %), times to detection, and the
        team's paired margin over each other policy."""
        out: dict[str, Any] = {"runs": self.runs}
        for name in TEAM_POLICIES:
            out[name] = {**summarise(self.outcomes[name], duration_s=self.duration_s),
                         "expected_share": self.expected_shares[name], "flown": self.labels[name]}
        out["team_minus_single"] = paired_margin(self.outcomes["team"], self.outcomes["single"])
        out["team_minus_split_lawnmowers"] = paired_margin(self.outcomes["team"], self.outcomes["split_lawnmowers"])
        return out


def _poses(traj: Trajectory | CompositeTrajectory, times: np.ndarray, psi0: float | None) -> tuple[np.ndarray, np.ndarray]:
    poses, psi = traj.position(times), traj.heading_psi(times)
    if psi0 is not None and not np.hypot(*traj.velocity(times[:1])[0]) > 1e-9:
        psi[0] = psi0
    return poses, psi


def _p_detect(ctx: Context, poses: np.ndarray, psi: np.ndarray, p_detect: float | None) -> np.ndarray:
    """``p_D`` of one camera at every frame and grid node ``(K, N)`` (0 out of view or behind an obstacle)."""
    out = np.zeros((len(poses), ctx.grid.size))
    for k, fp in enumerate(footprints(ctx.sensor, ctx.obstacles, ctx.grid, poses, psi, p_detect=p_detect)):
        out[k, fp.cells] = fp.p_d  # a loop over the frames; each frame's cells at once
    return out


def compare_team(mission: Mission, team_plan: TeamPlanFile, *, single_plan: PlanFile, runs: int, seed: int = 0,
                 p_detect: float | None = None) -> TeamCompare:
    """Fly the three policies (module docstring) ``runs`` times over the same targets and draws."""
    if runs < 1:
        raise ValueError(f"runs must be >= 1, got {runs}")
    members = mission.members()
    if len(team_plan.vehicles) != len(members):
        raise ValueError(f"the team plan has {len(team_plan.vehicles)} vehicles, the mission {len(members)}")
    contexts = [build_context(m) for m in members]
    ctx0 = contexts[0]
    tf = mission.nominal_duration_s
    times = np.linspace(0.0, tf, mission.planner.time_samples)
    team = [_p_detect(c, *_poses(v.plan.trajectory(), times, m.start_psi_rad), p_detect)
            for c, m, v in zip(contexts, members, team_plan.vehicles, strict=True)]
    single = [_p_detect(ctx0, *_poses(single_plan.trajectory(), times, members[0].start_psi_rad), p_detect)]
    lm = split_lawnmowers(mission)
    split = [_p_detect(c, *sample_polyline(path, m.limits.v_max_m_s, times), p_detect)
             for c, m, path in zip(contexts, members, lm.paths_m, strict=True)]
    policies = {"team": team, "single": single, "split_lawnmowers": split}
    t = mission.target
    moving = isinstance(t, UnknownTarget)
    steps = (steps_at(times, dx_m=min(ctx0.grid.dx_m, ctx0.grid.dy_m), speed_max_m_s=t.speed_max_m_s)
             if isinstance(t, UnknownTarget) else np.zeros(times.size, dtype=np.int64))
    walk = RandomWalk(ctx0.free)
    prior = ctx0.target_prior()
    outcomes: dict[str, list[RunOutcome]] = {p: [] for p in TEAM_POLICIES}
    for run in range(runs):  # a run's randomness from default_rng([seed, run]): independent of the run count
        rng = np.random.default_rng([seed, run])
        cur = sample_cells(prior, rng, runs=1)
        cells = np.empty(times.size, dtype=np.int64)
        for k, s in enumerate(steps):
            if moving and s:
                cur = walk.step(cur, rng, steps=int(s))
            cells[k] = cur[0]
        u = rng.random((times.size, len(members)))
        frames = np.arange(times.size)
        for name, cams in policies.items():
            p = np.stack([cam[frames, cells] for cam in cams], axis=1)  # (K, V of the policy)
            hit = (u[:, : len(cams)] < p).any(axis=1)
            first = float(times[int(np.argmax(hit))]) if hit.any() else math.nan
            outcomes[name].append(RunOutcome(first, 0))
    expected: dict[str, float | None] = {}
    for name, cams in policies.items():
        expected[name] = None if moving else float(
            1.0 - prior.ravel() @ np.prod(np.stack([np.prod(1.0 - cam, axis=0) for cam in cams]), axis=0))
    labels = {"team": f"the team plan ({len(members)} vehicles)",
              "single": f"{team_plan.vehicles[0].name} alone, a plan of the whole mission ({single_plan.message})",
              "split_lawnmowers": f"lawnmowers over strips of the likeliest {lm.mass_fraction:.0%} box, "
                                  f"{lm.spacing_factor:g} camera half widths apart, idealised turns"}
    return TeamCompare(runs, tf, outcomes, expected, labels)
