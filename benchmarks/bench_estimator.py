"""Timing of the estimator's hot paths: prints a table.

Run from the repository root: ``.venv/bin/python -m benchmarks.bench_estimator``
(``benchmarks`` is used as a namespace package; this file needs no
``__init__``). Scenario figures follow the example mission of docs/formats.md#mission-file-v1 and the
seed's table 5.2: 200 m square, circle obstacle (100, 110) r 30, camera 120 deg,
0-20 m, alpha 3, p_F = 0.1 p_D; 41 poses over 30 s.
"""

from __future__ import annotations

import os
import platform
import statistics
import time

import numpy as np

from estimator import Grid, Obstacles, SensorModel, priors
from estimator.map import ProbabilityMap, Scan
from estimator.montecarlo import run_monte_carlo

OBST = Obstacles(circles=np.array([[100.0, 110.0, 30.0]]))
SENSOR = SensorModel.from_degrees(fov_deg=120, range_min_m=0, range_max_m=20, shape_alpha=3, false_alarm_ratio=0.1)
TIMES = np.linspace(0.0, 30.0, 41)


def _trajectory() -> tuple[np.ndarray, np.ndarray]:
    # a polyline from the start (5, 100) over the Beta centre (165, 165) to (195, 100)
    pts = np.array([[5.0, 100.0], [60.0, 150.0], [165.0, 165.0], [195.0, 100.0]])
    seg = np.diff(pts, axis=0)
    length = np.hypot(seg[:, 0], seg[:, 1])
    cum = np.concatenate([[0.0], np.cumsum(length)])
    s = np.linspace(0.0, cum[-1], TIMES.size)
    idx = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    xy = pts[idx] + ((s - cum[idx]) / length[idx])[:, None] * seg[idx]
    return xy, np.arctan2(seg[idx, 1], seg[idx, 0])


def _median_time(fn, repeats: int) -> float:
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return statistics.median(samples)


def bench_step(n: int, repeats: int = 500) -> float:
    """Median seconds of one correct(scan) + predict(one step) on an n x n map."""
    grid = Grid(0.0, 200.0, 0.0, 200.0, n)
    free = OBST.free_mask(grid)
    m = ProbabilityMap.from_prior(grid, priors.uniform(grid, free), sensor=SENSOR, obstacles=OBST, target_speed_max_m_s=5.0)
    period = min(grid.dx_m, grid.dy_m) / 5.0
    _ = m.operator  # built once per map, like in a mission
    rng = np.random.default_rng(0)
    poses = rng.uniform(0.0, 200.0, (repeats, 2))
    psis = rng.uniform(-np.pi, np.pi, repeats)
    it = iter(range(repeats))

    def step() -> None:
        k = next(it)
        m.correct(Scan(m.time_s, poses[k], psis[k], np.clip(poses[k : k + 1] + 5.0, 0.0, 200.0) if k % 3 == 0 else np.zeros((0, 2))))
        m.predict(period)

    return _median_time(step, repeats)


def bench_rate_grad(n: int, repeats: int = 50) -> float:
    """Median seconds of SensorModel.rate_and_grad for 41 poses x n^2 cells (planner hot path)."""
    grid = Grid(0.0, 200.0, 0.0, 200.0, n)
    xy, psi = _trajectory()
    return _median_time(lambda: SENSOR.rate_and_grad(xy, psi, grid.cells_xy), repeats)


def bench_rate_grid(n: int, *, entries: bool, repeats: int = 50) -> float:
    """Median seconds of the grid-windowed kernels (dense rate_and_grad_on_grid or sparse entries)."""
    grid = Grid(0.0, 200.0, 0.0, 200.0, n)
    xy, psi = _trajectory()
    if entries:
        return _median_time(lambda: SENSOR.rate_entries_on_grid(grid, xy, psi, with_grad=True), repeats)
    return _median_time(lambda: SENSOR.rate_and_grad_on_grid(grid, xy, psi), repeats)


def bench_blocks(n: int, repeats: int = 20) -> float:
    """Median seconds of Obstacles.blocks for 41 poses x n^2 cells."""
    grid = Grid(0.0, 200.0, 0.0, 200.0, n)
    xy, _ = _trajectory()
    return _median_time(lambda: OBST.blocks(xy, grid.cells_xy), repeats)


def bench_monte_carlo(n: int, *, moving: bool, runs: int = 500, repeats: int = 3) -> tuple[float, float]:
    """Median seconds of a runs-run Monte Carlo; also returns the peak-on-target share."""
    grid = Grid(0.0, 200.0, 0.0, 200.0, n)
    free = OBST.free_mask(grid)
    xy, psi = _trajectory()
    if moving:
        prior = priors.uniform(grid, free)
        kw = dict(target_xy_m=[165.0, 165.0], target_speed_max_m_s=5.0, predict=True, target_moves=True)
    else:
        prior = priors.beta(grid, free, center_m=[165, 165], extent_m=[70, 70], alpha=3)
        kw = dict(target_xy_m=[165.0, 165.0])
    shares = []

    def run() -> None:
        res = run_monte_carlo(grid, prior, SENSOR, poses_xy_m=xy, psi_rad=psi, times_s=TIMES, obstacles=OBST, runs=runs, seed=1, **kw)
        shares.append(res.peak_on_target_share)

    return _median_time(run, repeats), shares[-1]


QUALITY = [
    # (label, sim p_D, sim p_F, correction p_D, correction p_F, false_alarm_ratio for the r model)
    ("p_D 1, p_F 0 (ideal)", 1.0, 0.0, 1.0, 0.0, None),
    ("p_D 0.9, p_F 0.1", 0.9, 0.1, 0.9, 0.1, None),
    ("p_D 0.9, p_F 0.3", 0.9, 0.3, 0.9, 0.3, None),
    ("p_D 0.7, p_F 0.1", 0.7, 0.1, 0.7, 0.1, None),
    ("p_D 0.7, p_F 0.3", 0.7, 0.3, 0.7, 0.3, None),
    ("sim 0.7/0.3, correction 0.9/0.1 (fig. 5.10a)", 0.7, 0.3, 0.9, 0.1, None),
    ("sim 0.7/0.3, correction 0.6/0.4 (fig. 5.10b)", 0.7, 0.3, 0.6, 0.4, None),
    ("p_D = r, p_F = 0.1 r (fig. 5.11a)", None, None, None, None, 0.1),
    ("p_D = r, p_F = 0.3 r (fig. 5.11b)", None, None, None, None, 0.3),
]


def quality_table() -> list[tuple[str, float, float, float]]:
    """Scenario 2 (Beta at (165, 165), 41x41, 41 frames over the benchmark polyline), 500 runs each."""
    grid = Grid(0.0, 200.0, 0.0, 200.0, 41)
    free = OBST.free_mask(grid)
    prior = priors.beta(grid, free, center_m=[165, 165], extent_m=[70, 70], alpha=3)
    xy, psi = _trajectory()
    rows = []
    for label, spd, spf, cpd, cpf, ratio in QUALITY:
        sensor = SENSOR if ratio is None else SensorModel.from_degrees(
            fov_deg=120, range_min_m=0, range_max_m=20, shape_alpha=3, false_alarm_ratio=ratio
        )
        res = run_monte_carlo(
            grid, prior, sensor, poses_xy_m=xy, psi_rad=psi, times_s=TIMES, obstacles=OBST,
            target_xy_m=[165.0, 165.0], runs=500, seed=1, sim_p_detect=spd, sim_p_false=spf,
            p_detect=cpd, p_false=cpf,
        )
        rows.append((label, res.peak_on_target_share, res.peak_within_one_cell_share, res.peak_probability_median))
    return rows


def main() -> None:
    print(f"estimator benchmarks  python {platform.python_version()}  numpy {np.__version__}  cpus {os.cpu_count()}")
    rows = []
    for n in (41, 81):
        rows.append((f"correct + predict (1 step), 1 map, {n}x{n}", bench_step(n) * 1e3, "ms", "median of 500"))
    for n in (41, 81):
        rows.append((f"rate_and_grad, 41 poses x {n}x{n} cells", bench_rate_grad(n) * 1e3, "ms", "median of 50"))
    for n in (41, 81):
        rows.append((f"rate_and_grad_on_grid, 41 poses x {n}x{n}", bench_rate_grid(n, entries=False) * 1e3, "ms", "median of 50"))
    for n in (41, 81):
        rows.append((f"rate_entries_on_grid + grad, 41 poses x {n}x{n}", bench_rate_grid(n, entries=True) * 1e3, "ms", "median of 50"))
    for n in (41, 81):
        rows.append((f"blocks, 41 poses x {n}x{n} cells, 1 circle", bench_blocks(n) * 1e3, "ms", "median of 20"))
    t, share = bench_monte_carlo(41, moving=False)
    rows.append(("Monte Carlo 500 runs, scenario 2, 41x41, 41 frames", t, "s", f"on target {share:.3f}"))
    t, share = bench_monte_carlo(41, moving=True)
    rows.append(("Monte Carlo 500 runs, moving target + prediction, 41x41", t, "s", f"on target {share:.3f}"))
    t, share = bench_monte_carlo(81, moving=True)
    rows.append(("Monte Carlo 500 runs, moving target + prediction, 81x81", t, "s", f"on target {share:.3f}"))
    width = max(len(r[0]) for r in rows)
    print(f"{'case':<{width}}  {'time':>10}  unit  note")
    print("-" * (width + 34))
    for name, value, unit, note in rows:
        print(f"{name:<{width}}  {value:>10.3f}  {unit:<4}  {note}")
    print()
    grid = Grid(0.0, 200.0, 0.0, 200.0, 41)
    prior_max = priors.beta(grid, OBST.free_mask(grid), center_m=[165, 165], extent_m=[70, 70], alpha=3).max()
    print(f"scenario 2 quality, 500 runs each, target at (165, 165), prior max {prior_max:.4f}")
    quality = quality_table()
    width = max(len(r[0]) for r in quality)
    print(f"{'setting':<{width}}  on target  within 1 cell  median peak p")
    print("-" * (width + 40))
    for label, on, near, med in quality:
        print(f"{label:<{width}}  {on:>9.3f}  {near:>13.3f}  {med:>13.3f}")


if __name__ == "__main__":
    main()
