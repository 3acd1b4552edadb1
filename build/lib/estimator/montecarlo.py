"""Monte Carlo of the thesis's detection experiments (thesis section 5.3.2, figures 5.9-5.11).

Each run flies the same sampled trajectory over its own hidden target and
measurement noise. All runs are one ``(runs, N)`` array: a pose's measurement
draw, eq. 4.6 correction and normalisation, and a prediction step act on
every run at once. The loop is over the trajectory samples (a recursive
filter is sequential in time); within a sample nothing loops over runs or
cells.

The trajectory is given as sampled poses with their times: the sensor takes
one frame at each sample (e.g. the plan's ``time_samples``; pass a denser
sampling for a faster camera). Prediction steps due between samples are
applied before each frame.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from estimator import motion
from estimator.correction import bayes_update, check_probability, footprints
from estimator.errors import EstimatorError, SimulationError
from estimator.grid import Grid
from estimator.map import MAX_PREDICTION_STEPS
from estimator.measurement import RandomWalk, sample_cells, simulate_measurements
from estimator.obstacles import Obstacles
from estimator.sensor import SensorModel

ProgressCallback = Callable[[int, int], None]


@dataclass(frozen=True)
class MonteCarloResult:
    """Outcome of :func:`run_monte_carlo`.

    Shapes: ``R = runs``, ``K`` trajectory samples, ``S`` snapshots. A run's
    peak is the most probable cell of its final map (first on ties); "on
    target" compares it with the run's true target cell at the end,
    "within one cell" allows the 8 neighbours too.
    """

    runs: int
    peak_on_target_share: float
    peak_within_one_cell_share: float
    peak_probability_median: float
    peak_cells: np.ndarray  # (R,) int
    peak_positions_m: np.ndarray  # (R, 2)
    peak_probabilities: np.ndarray  # (R,)
    target_cells: np.ndarray  # (R,) int, true cell at the end
    times_s: np.ndarray  # (K,)
    detection_curve: np.ndarray  # (K,) share of runs with a true detection by times_s[k]
    snapshot_times_s: np.ndarray  # (S,)
    mean_maps: np.ndarray  # (S, n, n) mean over runs of the map at each snapshot time
    degenerate_corrections: int  # corrections that would have removed all mass (row kept)
    elapsed_s: float

    def __post_init__(self) -> None:
        for value in self.__dict__.values():
            if isinstance(value, np.ndarray):
                value.setflags(write=False)

    def summary(self) -> dict[str, float | int]:
        """The scalar figures, JSON-ready (for a CLI table or a report)."""
        return {
            "runs": self.runs,
            "peak_on_target_share": self.peak_on_target_share,
            "peak_within_one_cell_share": self.peak_within_one_cell_share,
            "peak_probability_median": self.peak_probability_median,
            "detected_by_end_share": float(self.detection_curve[-1]),
            "degenerate_corrections": self.degenerate_corrections,
            "elapsed_s": self.elapsed_s,
        }


def run_monte_carlo(
    grid: Grid,
    prior: np.ndarray,
    sensor: SensorModel,
    *,
    poses_xy_m: np.ndarray,
    psi_rad: np.ndarray,
    times_s: np.ndarray,
    obstacles: Obstacles | None = None,
    target_xy_m: Sequence[float] | None = None,
    runs: int = 500,
    seed: int = 0,
    sim_p_detect: float | None = None,
    sim_p_false: float | None = None,
    p_detect: float | None = None,
    p_false: float | None = None,
    target_speed_max_m_s: float | None = None,
    predict: bool = False,
    target_moves: bool = False,
    snapshot_times_s: Sequence[float] = (),
    progress: ProgressCallback | None = None,
) -> MonteCarloResult:
    """Simulate ``runs`` searches along poses ``(K, 2)``, headings ``(K,)``, times ``(K,)``.

    ``prior`` ``(n, n)``: the filter's initial map (``estimator.priors``).
    ``target_xy_m``: the true target's start (nearest node; must be free and
    in the area); None draws each run's start from the prior. Simulation model:
    ``sim_p_detect`` / ``sim_p_false`` constants, or None for p_D = r,
    p_F = ratio * p_D. Correction model: ``p_detect`` / ``p_false`` likewise
    (set both pairs differently for the thesis's mismatched figure 5.10).
    ``predict``: the filter applies eq. 4.11 (one step per
    ``min(dx, dy) / target_speed_max_m_s``); ``target_moves``: the true target
    random-walks with the same law; both need ``target_speed_max_m_s``.
    ``snapshot_times_s``: the mean map after the last frame at or before each
    time (before any frame: the prior). ``progress(done, total)`` is called
    after each frame. Deterministic for a given ``seed``.
    """
    started = time.perf_counter()
    obstacles = Obstacles.none() if obstacles is None else obstacles
    _check_types(grid, sensor, obstacles)
    free = obstacles.free_mask(grid)
    maps0 = _check_prior(grid, free, prior)
    poses, headings, times = _check_trajectory(poses_xy_m, psi_rad, times_s)
    runs = _check_runs(runs)
    sim_pd = check_probability(sim_p_detect, "sim_p_detect", error=SimulationError)
    sim_pf = check_probability(sim_p_false, "sim_p_false", error=SimulationError)
    cor_pd = check_probability(p_detect, "p_detect", error=SimulationError)
    cor_pf = check_probability(p_false, "p_false", error=SimulationError)
    if (predict or target_moves) and target_speed_max_m_s is None:
        raise SimulationError("predict and target_moves need target_speed_max_m_s")
    if progress is not None and not callable(progress):
        raise SimulationError(f"progress must be a callable(done, total) or None, got {type(progress).__name__}")
    snaps = np.asarray(snapshot_times_s, dtype=float).reshape(-1)
    if not np.isfinite(snaps).all():
        raise SimulationError("snapshot_times_s must be finite")

    rng = np.random.default_rng(seed)
    if target_xy_m is None:
        targets = sample_cells(maps0, rng, runs=runs)
    else:
        targets = np.full(runs, _target_cell(grid, free, target_xy_m))
    if target_speed_max_m_s is not None:
        steps = motion.steps_at(times, dx_m=min(grid.dx_m, grid.dy_m), speed_max_m_s=target_speed_max_m_s)
    else:
        steps = np.zeros(times.size, dtype=np.int64)
    if (predict or target_moves) and int(np.sum(steps)) > MAX_PREDICTION_STEPS:
        raise SimulationError(
            f"the trajectory needs {int(np.sum(steps))} prediction steps, more than {MAX_PREDICTION_STEPS}"
        )
    operator = motion.transition_matrix(free) if predict else None
    walk = RandomWalk(free) if target_moves else None

    prints = footprints(sensor, obstacles, grid, poses, headings)
    ratio = sensor.false_alarm_ratio
    # internal layout (N, R), cells by runs: a frame gathers whole rows, prediction is A @ maps
    maps = np.repeat(maps0[:, None], runs, axis=1)
    detected = np.zeros(runs, dtype=bool)
    curve = np.zeros(times.size)
    snap_frame = np.searchsorted(times, snaps, side="right") - 1  # frame index per snapshot, -1: prior
    mean_maps = np.zeros((snaps.size, grid.n, grid.n))
    mean_maps[snap_frame < 0] = maps0.reshape(grid.shape)
    degenerate_total = 0
    for k, fp in enumerate(prints):  # sequential filter over the frames; vectorised over runs and cells
        if steps[k]:
            if operator is not None:
                maps = motion.apply_columns(operator, maps, steps=int(steps[k]))
                maps /= np.sum(maps, axis=0)
            if walk is not None:
                targets = walk.step(targets, rng, steps=int(steps[k]))
        if fp.cells.size:
            sim = fp.with_model(false_alarm_ratio=ratio, p_detect=sim_pd, p_false=sim_pf)
            cor = fp.with_model(false_alarm_ratio=ratio, p_detect=cor_pd, p_false=cor_pf)
            y = simulate_measurements(targets, fp.cells, sim.p_d, sim.p_f, rng)  # (R, v)
            detected |= np.any(y & (fp.cells[None, :] == targets[:, None]), axis=1)
            degenerate_total += correct_columns(maps, fp.cells, y.T, cor.p_d, cor.p_f)
        curve[k] = np.count_nonzero(detected) / runs
        hits = snap_frame == k
        if np.any(hits):
            mean_maps[hits] = np.mean(maps, axis=1).reshape(grid.shape)
        if progress is not None:
            progress(k + 1, len(prints))

    peak_cells = np.argmax(maps, axis=0)
    peak_prob = maps[peak_cells, np.arange(runs)]
    n = grid.n
    dist = np.maximum(np.abs(peak_cells // n - targets // n), np.abs(peak_cells % n - targets % n))
    return MonteCarloResult(
        runs=runs,
        peak_on_target_share=float(np.mean(peak_cells == targets)),
        peak_within_one_cell_share=float(np.mean(dist <= 1)),
        peak_probability_median=float(np.median(peak_prob)),
        peak_cells=peak_cells,
        peak_positions_m=grid.cells_xy[peak_cells].copy(),
        peak_probabilities=peak_prob,
        target_cells=targets,
        times_s=times,
        detection_curve=curve,
        snapshot_times_s=snaps,
        mean_maps=mean_maps,
        degenerate_corrections=degenerate_total,
        elapsed_s=time.perf_counter() - started,
    )


def correct_columns(
    maps: np.ndarray, cells: np.ndarray, y: np.ndarray, p_d: np.ndarray, p_f: np.ndarray
) -> int:
    """Eq. 4.6 and normalisation, in place, on a batch ``maps`` ``(N, R)`` (one map per column).

    ``cells (v,)`` in view, ``y (v, R)`` bool, ``p_d, p_f (v,)``. A column the
    correction would empty keeps its previous values (see
    ``correction.normalise_rows``). Returns the number of such columns. The
    sum is recomputed over all cells after the update, so tiny remaining mass
    is normalised without cancellation error.
    """
    old = maps[cells]  # (v, R) copy
    maps[cells] = bayes_update(old, y, p_d[:, None], p_f[:, None])
    total = np.sum(maps, axis=0)
    degenerate = ~(total > 0.0) | ~np.isfinite(total)
    if np.any(degenerate):
        cols = np.flatnonzero(degenerate)
        maps[np.ix_(cells, cols)] = old[:, cols]
        total[cols] = np.sum(maps[:, cols], axis=0)
    maps /= total
    return int(np.count_nonzero(degenerate))


def _check_types(grid: Grid, sensor: SensorModel, obstacles: Obstacles) -> None:
    for value, kind, name in ((grid, Grid, "grid"), (sensor, SensorModel, "sensor"), (obstacles, Obstacles, "obstacles")):
        if not isinstance(value, kind):
            raise SimulationError(f"{name} must be a {kind.__name__}, got {type(value).__name__}")


def _check_prior(grid: Grid, free: np.ndarray, prior: np.ndarray) -> np.ndarray:
    try:
        p = np.array(prior, dtype=float)
    except (TypeError, ValueError):
        raise SimulationError("prior must be an (n, n) array of numbers") from None
    if p.shape not in (grid.shape, (grid.size,)):
        raise SimulationError(f"prior must have shape {grid.shape}, got {p.shape}")
    p = p.reshape(-1)
    if not np.isfinite(p).all() or np.any(p < 0.0):
        raise SimulationError("prior must be finite and non-negative")
    if np.any(p[~free.reshape(-1)] > 0.0):
        raise SimulationError("prior must be zero on obstacle cells")
    total = float(np.sum(p))
    if abs(total - 1.0) > 1e-9:
        raise SimulationError(f"prior must sum to 1 (within 1e-9), got {total}")
    return p / total


def _check_trajectory(
    poses_xy_m: np.ndarray, psi_rad: np.ndarray, times_s: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    try:
        poses = np.array(poses_xy_m, dtype=float)
        psi = np.array(psi_rad, dtype=float)
        times = np.array(times_s, dtype=float)
    except (TypeError, ValueError):
        raise SimulationError("poses_xy_m, psi_rad and times_s must be numeric arrays") from None
    if poses.ndim != 2 or poses.shape[1] != 2 or poses.shape[0] < 1:
        raise SimulationError(f"poses_xy_m must have shape (K, 2) with K >= 1, got {poses.shape}")
    k = poses.shape[0]
    if psi.shape != (k,) or times.shape != (k,):
        raise SimulationError(
            f"psi_rad and times_s must have shape ({k},) like poses_xy_m, got {psi.shape} and {times.shape}"
        )
    if not (np.isfinite(poses).all() and np.isfinite(psi).all() and np.isfinite(times).all()):
        raise SimulationError("poses_xy_m, psi_rad and times_s must be finite")
    if np.any(np.diff(times) < 0.0):
        raise SimulationError("times_s must be non-decreasing")
    return poses, psi, times


def _check_runs(runs: int) -> int:
    if isinstance(runs, bool) or not isinstance(runs, int | np.integer) or runs < 1:
        raise SimulationError(f"runs must be an integer >= 1, got {runs!r}")
    return int(runs)


def _target_cell(grid: Grid, free: np.ndarray, target_xy_m: Sequence[float]) -> int:
    try:
        xy = np.array(target_xy_m, dtype=float)
    except (TypeError, ValueError):
        raise SimulationError(f"target_xy_m must be two numbers [x, y], got {target_xy_m!r}") from None
    if xy.shape != (2,) or not np.isfinite(xy).all():
        raise SimulationError(f"target_xy_m must be two finite numbers [x, y], got {xy.tolist()}")
    try:
        j = int(grid.cell_index(xy))
    except EstimatorError as exc:
        raise SimulationError(str(exc)) from None
    if j < 0:
        raise SimulationError(f"target_xy_m {xy.tolist()} is outside the area")
    if not free.reshape(-1)[j]:
        raise SimulationError(f"target_xy_m {xy.tolist()} is inside an obstacle")
    return j
