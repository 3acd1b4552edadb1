"""Bayes correction of a target map (thesis eq. 4.6) and the camera footprint it uses.

The footprint of one pose is the list of cells in view: ``r > 0`` from the
sensor model and a clear line of sight (docs/maths.md#sensor-model, docs/maths.md#the-map-correction-prediction-fusion).
Each cell in view gets ``p_D = r`` and ``p_F = false_alarm_ratio * p_D``,
unless constant overrides replace them (the thesis's figure 5.10 runs a
mismatched constant model). Eq. 4.6 then updates every cell in view from its
own measurement y (1 detected, 0 not detected); cells out of view keep their
value (``y`` empty); finally the map is normalised.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estimator.errors import EstimatorError, MapError
from estimator.grid import Grid
from estimator.obstacles import Obstacles
from estimator.sensor import SensorModel


@dataclass(frozen=True, eq=False)
class Footprint:
    """Cells in view of one pose: flat indices ``cells (v,)``, sensor rate ``rate (v,)`` (> 0)
    and the model's ``p_d (v,)``, ``p_f (v,)``."""

    cells: np.ndarray
    rate: np.ndarray
    p_d: np.ndarray
    p_f: np.ndarray

    def with_model(
        self, *, false_alarm_ratio: float, p_detect: float | None = None, p_false: float | None = None
    ) -> Footprint:
        """The same cells under another detection model (see :func:`detection_model`)."""
        p_d, p_f = detection_model(
            self.rate, false_alarm_ratio=false_alarm_ratio, p_detect=p_detect, p_false=p_false
        )
        return Footprint(cells=self.cells, rate=self.rate, p_d=p_d, p_f=p_f)


def detection_model(
    rate: np.ndarray, *, false_alarm_ratio: float, p_detect: float | None = None, p_false: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """``(p_d, p_f)`` ``(v,)`` for cells in view with sensor rate ``rate (v,)``.

    ``p_D = r`` unless the constant ``p_detect`` is given; ``p_F`` is the
    constant ``p_false`` if given, else ``false_alarm_ratio * p_D`` (thesis 4.1.1).
    """
    p_detect = check_probability(p_detect, "p_detect")
    p_false = check_probability(p_false, "p_false")
    p_d = np.full(rate.shape, p_detect) if p_detect is not None else rate
    p_f = np.full(rate.shape, p_false) if p_false is not None else false_alarm_ratio * p_d
    return p_d, p_f


def check_probability(
    value: float | None, name: str, *, error: type[EstimatorError] = MapError
) -> float | None:
    """Validate an optional constant probability override in ``[0, 1]``; raise ``error`` if not."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise error(f"{name} must be a number in [0, 1] or None, got {value!r}")
    if not 0.0 <= float(value) <= 1.0:
        raise error(f"{name} must be in [0, 1], got {value}")
    return float(value)


def footprints(
    sensor: SensorModel,
    obstacles: Obstacles,
    grid: Grid,
    vehicle_xy: np.ndarray,
    psi: np.ndarray,
    *,
    p_detect: float | None = None,
    p_false: float | None = None,
) -> list[Footprint]:
    """Footprints of the poses ``vehicle_xy (m, 2)``, ``psi (m,)`` over the nodes of ``grid``.

    A cell is in view when the sensor rate is positive and the segment to it
    is not blocked. ``p_detect`` / ``p_false`` (constants, optional) replace
    ``p_D = r`` / ``p_F = false_alarm_ratio * p_D`` on the cells in view. The
    rate and occlusion kernels run once over all poses; the split into
    per-pose lists is one ``np.split``.
    """
    p_detect = check_probability(p_detect, "p_detect")
    p_false = check_probability(p_false, "p_false")
    try:
        i, j, r = sensor.rate_entries_on_grid(grid, vehicle_xy, psi)
    except EstimatorError as exc:
        raise MapError(str(exc)) from None
    u = np.asarray(vehicle_xy, dtype=float).reshape(-1, 2)
    keep = r > 0.0
    if not obstacles.empty and np.any(keep):
        keep[keep] = ~obstacles.blocks_pairs(u[i[keep]], grid.cells_xy[j[keep]])
    i, j, r = i[keep], j[keep], r[keep]
    p_d, p_f = detection_model(
        r, false_alarm_ratio=sensor.false_alarm_ratio, p_detect=p_detect, p_false=p_false
    )
    bounds = np.searchsorted(i, np.arange(1, u.shape[0]))  # i is sorted (row-major nonzero)
    parts = (np.split(a, bounds) for a in (j, r, p_d, p_f))
    return [Footprint(cells=c, rate=q, p_d=d, p_f=f) for c, q, d, f in zip(*parts, strict=True)]


def bayes_update(prior: np.ndarray, y: np.ndarray, p_d: np.ndarray, p_f: np.ndarray) -> np.ndarray:
    """Eq. 4.6 on the cells in view: ``prior (..., v)``, ``y (..., v)`` bool, ``p_d, p_f (v,)``.

    ``y = 1``: ``p_D P / (p_D P + p_F (1 - P))``; ``y = 0``:
    ``(1 - p_D) P / ((1 - p_D) P + (1 - p_F) (1 - P))``. Where a denominator
    is 0 the numerator is 0 too (P = 0 with p_F = 0, or P = 1 with p_D = 1 and
    y = 0); the cell then gets 0, which the caller's normalisation handles.
    Returns a new array in ``[0, 1]``.
    """
    like_t = np.where(y, p_d, 1.0 - p_d)  # P(y | target here)
    like_n = np.where(y, p_f, 1.0 - p_f)  # P(y | target elsewhere)
    num = like_t * prior
    den = num + like_n * (1.0 - prior)
    return np.divide(num, den, out=np.zeros(np.broadcast(num, den).shape), where=den > 0.0)


def normalise_rows(updated: np.ndarray, fallback: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalise maps ``(..., N)`` to sum 1; rows with no mass left take ``fallback``'s row.

    A correction can zero every cell that held mass (p_D = 1 wherever the mass
    is and nothing detected): such a measurement contradicts the model, and
    the row keeps its pre-correction values instead of dividing by zero.
    Returns ``(maps, degenerate)`` with ``degenerate (...)`` bool.
    """
    total = np.sum(updated, axis=-1, keepdims=True)
    degenerate = ~(total[..., 0] > 0.0) | ~np.isfinite(total[..., 0])
    safe = np.where(degenerate[..., None], 1.0, total)
    out = np.where(degenerate[..., None], fallback, updated / safe)
    return out, degenerate
