"""The one exception hierarchy of the ``estimator`` package.

Every error raised on bad input is an :class:`EstimatorError`. It subclasses
``ValueError`` so callers validating user input (the mission loader, the API)
can catch either; the subclasses say which part of the input was wrong::

    EstimatorError(ValueError)
    +-- GridError        grid bounds or node count
    +-- ObstacleError    circle or polygon description
    +-- SensorError      sensor-model parameters or pose arrays
    +-- PriorError       prior map (target position, Beta parameters, values)
    +-- ScanError        a scan handed to ProbabilityMap.correct
    +-- MapError         map construction, snapshots, fusion, prediction
    +-- SimulationError  measurement simulator and Monte Carlo inputs
"""

from __future__ import annotations


class EstimatorError(ValueError):
    """Base class of every error the estimator raises on bad input."""


class GridError(EstimatorError):
    """Invalid grid: bounds not increasing, too few nodes, wrong array shapes."""


class ObstacleError(EstimatorError):
    """Invalid obstacle: non-positive radius, non-convex or degenerate polygon."""


class SensorError(EstimatorError):
    """Invalid sensor parameters or vehicle pose arrays."""


class PriorError(EstimatorError):
    """Invalid prior: target outside the area or in an obstacle, bad values."""


class ScanError(EstimatorError):
    """Invalid scan: wrong shapes, non-finite pose, detection outside the grid."""


class MapError(EstimatorError):
    """Invalid map operation: incompatible maps, bad snapshot, bad time step."""


class SimulationError(EstimatorError):
    """Invalid simulation input: trajectory shapes, target, run count."""
