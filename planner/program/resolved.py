"""J where the grid resolves the camera: the check a coarse grid's J cannot give itself.

docs/maths.md#a-grid-that-resolves-the-camera: the objective samples the prior
at the grid's nodes and the flight at its time samples. When a node is a
large share of the camera's footprint (a 20 m grid under a 40 m camera), the
rate one pose sums over the nodes swings with where the pose sits between
them (from 0.51 to 1.22 of its mean on the wide scenarios), and an optimiser
can earn J by threading its samples through the nodes, which detects no more
of a target that can be anywhere in a cell. The same J on a grid and time
step that resolve the footprint (a node and a sample's travel at most
``range_max_m / RESOLVE`` apart: 10 m under a 40 m camera) depends far less
on such placement: the summed rate varies by 5 % there (by 1 % at twice that
resolution), and J agrees with grids twice and three times as fine to about
1e-3 on the wide scenarios.

- :func:`resolved_mission` is the mission on such a grid (a grid prior
  interpolated onto it), :func:`resolved_miss` the J of one flight per team
  member there;
- ``planner.evaluation.reach_bound`` bounds from below the J of every
  flight of a mission on such a grid.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from planner.formats.mission import GridTarget, Mission, parse_mission
from planner.program.assemble import objective_for
from planner.program.context import build_context
from planner.program.objective import DetectionObjective
from planner.program.team_objective import pose_exposure, team_miss

RESOLVE = 4  # nodes (and samples' travel) per camera range: every range_max_m / RESOLVE metres at most
GRID_POINTS_MAX = 401  # the mission format's limits
TIME_SAMPLES_MAX = 2001


class Flight(Protocol):
    """What a flight gives the evaluation: its positions ``(m, 2)`` and headings ``(m,)`` at times ``(m,)``."""

    def position(self, t_s: np.ndarray) -> np.ndarray: ...

    def heading_psi(self, t_s: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class Resolution:
    """How much finer the resolved model is than the mission's: ``grid`` and ``time`` factors (1: as it is)."""

    grid: int
    time: int
    cell_m: float  # the resolved grid's larger spacing
    step_m: float  # the most a vehicle travels between two resolved time samples

    @property
    def resolved(self) -> bool:
        """True when the mission's own grid and samples already resolve the camera (factors 1)."""
        return self.grid == 1 and self.time == 1


def resolution(mission: Mission, *, per_range: int = RESOLVE) -> Resolution:
    """The least grid and time factors that put nodes and samples ``range_max_m / per_range`` apart at most.

    Capped by the mission format's limits (401 grid points, 2001 time samples):
    a mission at a cap is as resolved as its format allows.
    """
    members = mission.members()
    reach = min(m.sensor.range_max_m for m in members)
    speed = max(m.limits.v_max_m_s for m in members)
    a, p = mission.area, mission.planner
    n = p.grid_points - 1
    cell = max(a.x_max_m - a.x_min_m, a.y_max_m - a.y_min_m) / n
    step = speed * mission.nominal_duration_s / (p.time_samples - 1)
    if per_range < 1:
        raise ValueError(f"per_range must be >= 1, got {per_range}")
    target = reach / per_range
    kg = max(1, min(math.ceil(cell / target - 1e-9), (GRID_POINTS_MAX - 1) // n))
    kt = max(1, min(math.ceil(step / target - 1e-9), (TIME_SAMPLES_MAX - 1) // (p.time_samples - 1)))
    return Resolution(kg, kt, cell / kg, step / kt)


def resolved_mission(mission: Mission, res: Resolution | None = None) -> Mission:
    """``mission`` with ``grid_points`` and ``time_samples`` refined by ``res`` (default :func:`resolution`).

    Node ``i`` of the mission's grid is node ``i * grid`` of the resolved one; a
    grid prior is interpolated bilinearly between its nodes (its mass then
    normalised as every prior is). Every other field is the mission's.
    """
    res = res or resolution(mission)
    if res.resolved:
        return mission
    p = mission.planner
    data = mission.model_dump(mode="json", exclude_none=True)
    n = p.grid_points
    fine = (n - 1) * res.grid + 1
    data["planner"]["grid_points"] = fine
    data["planner"]["time_samples"] = (p.time_samples - 1) * res.time + 1
    if isinstance(mission.target, GridTarget):
        values = np.asarray(mission.target.values, dtype=float).reshape(n, n)
        along = np.linspace(0.0, n - 1.0, fine)
        yy, xx = np.meshgrid(along, along, indexing="ij")
        # imported on use: with the scipy.optimize it pulls in, 0.27 s at the service's start
        from scipy.interpolate import RegularGridInterpolator

        interp = RegularGridInterpolator((np.arange(n), np.arange(n)), values)
        data["target"]["values"] = interp(np.stack([yy.ravel(), xx.ravel()], axis=1)).tolist()
    return parse_mission(data)


def _member_objectives(mission: Mission) -> tuple[list[DetectionObjective], np.ndarray]:
    members = mission.members()
    objectives = []
    for m in members:  # a loop over the team's vehicles
        ctx = build_context(m)
        if ctx.prior is None:
            raise ValueError("J needs a mission with a target prior (target.kind 'beta', 'beta_area', 'grid' ...)")
        obj = objective_for(ctx, 1, stage="report")
        if not isinstance(obj, DetectionObjective):
            raise ValueError(f"J needs planner.objective 'detection', got {m.planner.objective!r}")
        objectives.append(obj)
    return objectives, np.asarray(objectives[0].weights, dtype=float)


def resolved_miss(mission: Mission, flights: Sequence[Flight], *, resolved: Mission | None = None) -> float:
    """J of ``flights`` (one per team member, in team order; one for a single vehicle) on the resolved mission.

    ``resolved`` is :func:`resolved_mission` of ``mission`` when the caller has it
    already (several flights judged on one model). A target that moves between
    frames (``unknown``) is refused: its J has a prediction step.
    """
    if mission.target is not None and mission.target.kind == "unknown":
        raise ValueError("the resolved J is for a target that stays put; target.kind 'unknown' moves between frames")
    fine = resolved if resolved is not None else resolved_mission(mission)
    if len(flights) != fine.team_size:
        raise ValueError(f"the mission has {fine.team_size} vehicle(s), got {len(flights)} flight(s)")
    objectives, weights = _member_objectives(fine)
    times = np.linspace(0.0, fine.nominal_duration_s, fine.planner.time_samples)
    exposures = []
    for member, obj, flight in zip(fine.members(), objectives, flights, strict=True):
        poses, psi = flight.position(times), flight.heading_psi(times)
        if member.start_psi_rad is not None and not np.hypot(*(poses[1] - poses[0])) > 1e-9:
            psi[0] = member.start_psi_rad  # a vehicle standing at the start looks along its start heading
        exposures.append(pose_exposure(obj, poses, psi, fine.nominal_duration_s))
    return team_miss(weights, exposures)


