"""Endurance: does a plan, and the way home after it, fit in the vehicle's battery (mission file v2)?

The way home is the straight line from the plan's end to its start (where the vehicle took
off), flown at the vehicle's ``v_max_m_s``; the plan's own duration is its certified
``duration_s``. Both are held against ``vehicle.endurance_s`` less ``vehicle.reserve_s``.
"""

from __future__ import annotations

import math

import numpy as np

from planner.formats.mission import Mission
from planner.formats.planfile import PlanFile


def endurance_refusal(mission: Mission, plan: PlanFile) -> str | None:
    """Why ``plan`` cannot be flown within the vehicle's endurance (every number named), or None.

    None as well when the mission gives no ``vehicle.endurance_s``.
    """
    usable = mission.usable_endurance_s
    if usable is None:
        return None
    traj = plan.trajectory()
    duration_s = float(traj.duration_s)
    end = traj.position(np.array([duration_s]))[0]
    home = mission.start.position_m
    distance_m = math.hypot(float(end[0]) - home[0], float(end[1]) - home[1])
    speed = mission.limits.v_max_m_s
    home_s = distance_m / speed
    need_s = duration_s + home_s
    if need_s <= usable:
        return None
    v = mission.vehicle
    return (f"the plan needs {need_s:.1f} s ({duration_s:.1f} s of plan + {home_s:.1f} s home: "
            f"{distance_m:.0f} m at {speed:g} m/s) but the vehicle has {usable:.1f} s "
            f"(vehicle.endurance_s {v.endurance_s:g} s less vehicle.reserve_s {v.reserve_s:g} s)")
