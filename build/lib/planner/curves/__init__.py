"""Bernstein curves and their certificates: algebra, trajectories, plane geometry, hull bounds, team separation."""

from __future__ import annotations

from planner.curves import bernstein, separation
from planner.curves.certify import (
    Bounds,
    accel_max,
    bp_max,
    bp_min,
    certify,
    certify_pieces,
    polygon_clearance,
    split_halves,
)
from planner.curves.geometry import polygon_signed_distance
from planner.curves.separation import PairSeparation, pair_separation, team_separation
from planner.curves.trajectory import (
    CompositeTrajectory,
    Kinematics,
    Trajectory,
    compass_heading_deg,
    psi_from_compass,
)

__all__ = ["Bounds", "CompositeTrajectory", "Kinematics", "PairSeparation", "Trajectory", "accel_max", "bernstein", "bp_max", "bp_min", "certify", "certify_pieces", "compass_heading_deg", "pair_separation", "polygon_clearance", "polygon_signed_distance", "psi_from_compass", "separation", "split_halves", "team_separation"]
