"""Measurement simulator and hidden true target (thesis figure 4.1, section 4.1.2).

For every cell in view a uniform draw ``m`` decides the measurement: at the
target's cell ``y = 1`` when ``m < p_D``, elsewhere ``y = 1`` when ``m < p_F``
(docs/maths.md#the-map-correction-prediction-fusion). A moving target follows the same random
walk as the prediction operator (:mod:`estimator.motion`). All randomness
comes from the ``numpy.random.Generator`` passed in. Arrays are vectorised
across runs: ``R`` targets, ``v`` cells in view.
"""

from __future__ import annotations

import numpy as np

from estimator.errors import SimulationError
from estimator.grid import Grid
from estimator.motion import neighbour_table


def simulate_measurements(
    target_cells: np.ndarray,
    view_cells: np.ndarray,
    p_d: np.ndarray,
    p_f: np.ndarray,
    rng: np.random.Generator,
) -> np.ndarray:
    """Draw ``y`` ``(R, v)`` bool for targets ``(R,)`` (flat cells) and cells in view ``(v,)``.

    ``y[r, i]`` is 1 with probability ``p_d[i]`` if ``view_cells[i]`` holds
    run r's target, ``p_f[i]`` otherwise. A scalar target gives ``(v,)``.
    """
    if not isinstance(rng, np.random.Generator):
        raise SimulationError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    targets = np.asarray(target_cells)
    cells = np.asarray(view_cells)
    pd_arr = np.asarray(p_d, dtype=float)
    pf_arr = np.asarray(p_f, dtype=float)
    if cells.ndim != 1 or pd_arr.shape != cells.shape or pf_arr.shape != cells.shape:
        raise SimulationError(
            f"view_cells, p_d, p_f must all be (v,), got {cells.shape}, {pd_arr.shape}, {pf_arr.shape}"
        )
    if targets.ndim > 1:
        raise SimulationError(f"target_cells must be a scalar or (R,), got shape {targets.shape}")
    for name, arr in (("p_d", pd_arr), ("p_f", pf_arr)):
        if not (np.all(arr >= 0.0) and np.all(arr <= 1.0)):
            raise SimulationError(f"{name} must be probabilities in [0, 1]")
    at_target = cells == targets[..., None]  # (..., v)
    threshold = np.where(at_target, pd_arr, pf_arr)
    return rng.random(threshold.shape) < threshold


def detections_xy(grid: Grid, view_cells: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Positions ``(k, 2)`` metres of the cells in view with ``y`` ``(v,)`` true: a scan's detections."""
    cells = np.asarray(view_cells)
    flags = np.asarray(y, dtype=bool)
    if flags.shape != cells.shape:
        raise SimulationError(f"y must have the shape of view_cells {cells.shape}, got {flags.shape}")
    return grid.cells_xy[cells[flags]].copy()


class RandomWalk:
    """The target's random walk on the free cells of ``free`` ``(n, n)``.

    Each step the target moves to one of the free cells of its 3x3
    neighbourhood (itself included) with equal probability: the same law as
    column j of the prediction operator.
    """

    def __init__(self, free: np.ndarray) -> None:
        self._nbr, self._count = neighbour_table(free)
        self._free_flat = np.asarray(free).reshape(-1).copy()

    def step(self, cells: np.ndarray, rng: np.random.Generator, *, steps: int = 1) -> np.ndarray:
        """New cells ``(R,)`` after ``steps`` moves of the targets at ``cells`` ``(R,)``."""
        cur = np.asarray(cells, dtype=np.int64)
        if cur.ndim != 1:
            raise SimulationError(f"cells must be (R,), got shape {cur.shape}")
        if np.any((cur < 0) | (cur >= self._free_flat.size)) or not np.all(self._free_flat[cur]):
            raise SimulationError("every target cell must be a free cell of the grid")
        for _ in range(steps):  # loop over time steps; all targets move at once
            pick = np.floor(rng.random(cur.shape) * self._count[cur]).astype(np.int64)
            cur = self._nbr[cur, pick]
        return cur


def sample_cells(prior: np.ndarray, rng: np.random.Generator, *, runs: int) -> np.ndarray:
    """Draw ``runs`` target cells ``(runs,)`` from a normalised prior map ``(n, n)`` or ``(N,)``."""
    p = np.asarray(prior, dtype=float).reshape(-1)
    if not np.isfinite(p).all() or np.any(p < 0.0) or not np.sum(p) > 0.0:
        raise SimulationError("prior must be finite, non-negative and have mass to sample a target")
    if isinstance(runs, bool) or not isinstance(runs, int | np.integer) or runs < 1:
        raise SimulationError(f"runs must be an integer >= 1, got {runs!r}")
    cdf = np.cumsum(p)
    cells = np.searchsorted(cdf, rng.random(int(runs)) * cdf[-1], side="right")
    return np.minimum(cells, p.size - 1)


class HiddenTarget:
    """The true target(s) of a simulation: one flat cell per run, fixed or random-walking.

    ``cells`` ``(R,)`` start cells (free); ``moving`` True makes :meth:`advance`
    move them by :class:`RandomWalk` (the prediction operator's law), False
    keeps them fixed. The object holds its own state; inputs are copied.
    """

    def __init__(self, free: np.ndarray, cells: np.ndarray, *, moving: bool) -> None:
        self._walk = RandomWalk(free)
        self.moving = bool(moving)
        start = np.atleast_1d(np.asarray(cells, dtype=np.int64)).copy()
        self._cells = self._walk.step(start, np.random.default_rng(0), steps=0)  # validates

    @property
    def cells(self) -> np.ndarray:
        """Current cells ``(R,)`` (a copy)."""
        return self._cells.copy()

    def advance(self, rng: np.random.Generator, *, steps: int) -> None:
        """Apply ``steps`` prediction steps' worth of motion (nothing for a fixed target)."""
        if isinstance(steps, bool) or not isinstance(steps, int | np.integer) or steps < 0:
            raise SimulationError(f"steps must be an integer >= 0, got {steps!r}")
        if self.moving and steps:
            self._cells = self._walk.step(self._cells, rng, steps=int(steps))

    def measure(
        self, view_cells: np.ndarray, p_d: np.ndarray, p_f: np.ndarray, rng: np.random.Generator
    ) -> np.ndarray:
        """Measurements ``y`` ``(R, v)`` for the cells in view (see :func:`simulate_measurements`)."""
        return simulate_measurements(self._cells, view_cells, p_d, p_f, rng)
