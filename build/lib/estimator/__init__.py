"""Bayesian target-probability maps for search missions.

Array convention, kept everywhere in this package:

- grid values ``(ny, nx)`` with y rows from ``y_min`` and x columns from
  ``x_min``; ``ny == nx == n == grid_points``;
- flat cell index ``j = iy * n + ix`` (row-major, the same order as the mission
  file's ``grid.values``); flat maps are ``(n * n,)`` and batches of maps
  ``(runs, n * n)``;
- cell positions ``(c, 2)`` as ``[x, y]`` metres (mission frame, x east,
  y north);
- vehicle positions ``(m, 2)`` metres, headings psi ``(m,)`` radians
  counter-clockwise from +x;
- free masks ``(n, n)`` bool, True where a node is not inside an obstacle.

``estimator`` imports nothing else of ours (docs/architecture.md#packages). Errors on
bad input are :class:`estimator.errors.EstimatorError` subclasses.
"""

from estimator.errors import (
    EstimatorError,
    GridError,
    MapError,
    ObstacleError,
    PriorError,
    ScanError,
    SensorError,
    SimulationError,
)
from estimator.grid import Grid
from estimator.map import CorrectionReport, Peak, ProbabilityMap, Scan, fuse
from estimator.montecarlo import MonteCarloResult, run_monte_carlo
from estimator.obstacles import Obstacles
from estimator.sensor import SensorModel

__all__ = [
    "CorrectionReport",
    "EstimatorError",
    "Grid",
    "GridError",
    "MapError",
    "MonteCarloResult",
    "ObstacleError",
    "Obstacles",
    "Peak",
    "PriorError",
    "ProbabilityMap",
    "Scan",
    "ScanError",
    "SensorError",
    "SensorModel",
    "SimulationError",
    "fuse",
    "run_monte_carlo",
]
