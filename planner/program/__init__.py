"""One nonlinear program from a mission: context, decision variables, objectives, constraints, solver, starts."""

from __future__ import annotations

from planner.program import guesses, solver
from planner.program.assemble import candidate, objective_for
from planner.program.constraints import Clearance, Dynamics
from planner.program.context import Context, build_context
from planner.program.frame_objective import FrameMissObjective
from planner.program.objective import DetectionObjective, LengthObjective
from planner.program.recheck import PlanCheck, recheck_plan
from planner.program.resolved import Flight, Resolution, resolution, resolved_miss, resolved_mission
from planner.program.solver import STALL_RTOL, Outcome, Program, solve
from planner.program.team_objective import others_weights, pose_exposure, team_miss
from planner.program.variables import Layout

__all__ = ["Clearance", "Context", "DetectionObjective", "Dynamics", "Flight", "FrameMissObjective", "Layout", "LengthObjective", "Outcome", "PlanCheck", "Program", "Resolution", "STALL_RTOL", "build_context", "candidate", "guesses", "objective_for", "others_weights", "pose_exposure", "recheck_plan", "resolution", "resolved_miss", "resolved_mission", "solve", "solver", "team_miss"]
