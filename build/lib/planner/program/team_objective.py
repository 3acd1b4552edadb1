"""J of a team (docs/maths.md#teams): the probability that every camera misses, over one prior.

Each vehicle's camera gives every cell an exposure ``E_v,j = dt sum_k r_v(x_v(t_k), psi_v(t_k), cell_j)``
on the mission's time samples (docs/maths.md#objective); the miss rates add across vehicles, so
``J = sum_j f_j exp(-sum_v E_v,j)``. For one vehicle ``v`` with the others fixed, J is that vehicle's
own J on the weights ``f_j exp(-sum_{u != v} E_u,j)``: the planner's single-vehicle objective on
another prior, which is how a team plan is improved one vehicle at a time.

Shapes: cells ``(c, 2)``, weights and exposures ``(c,)``, poses ``(K, 2)``, headings ``(K,)``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from planner.program.objective import DetectionObjective


def pose_exposure(objective: DetectionObjective, poses_xy: np.ndarray, psi: np.ndarray, duration_s: float) -> np.ndarray:
    """Exposure ``(c,)`` of the objective's cells from one vehicle's sampled poses (its camera, occlusion applied)."""
    _i, j, r = objective.pose_rates(np.asarray(poses_xy, dtype=float), np.asarray(psi, dtype=float))
    dt = duration_s / (len(poses_xy) - 1)
    return dt * np.bincount(j, weights=r, minlength=len(objective.weights))


def team_miss(weights: np.ndarray, exposures: Sequence[np.ndarray]) -> float:
    """``J = sum_j f_j exp(-sum_v E_v,j)`` for the vehicles' exposures ``(c,)`` each."""
    total = np.zeros(len(weights)) if not exposures else np.sum(np.stack(list(exposures)), axis=0)
    return float(np.asarray(weights, dtype=float) @ np.exp(-total))


def others_weights(weights: np.ndarray, exposures: Sequence[np.ndarray], vehicle: int) -> np.ndarray:
    """``f_j exp(-sum_{u != v} E_u,j)`` ``(c,)``: the prior vehicle ``v`` searches while the others fly their plans."""
    rest = [e for u, e in enumerate(exposures) if u != vehicle]
    total = np.sum(np.stack(rest), axis=0) if rest else np.zeros(len(weights))
    return np.asarray(weights, dtype=float) * np.exp(-total)
