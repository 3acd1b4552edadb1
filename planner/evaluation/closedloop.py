"""Closed loop against open loop against the search pattern: one search, three ways of flying it.

Every run draws one hidden target (its start and, for a moving target, its
random walk) and one table of uniform draws ``u (K, N)``, one per camera frame
and grid cell. The three policies fly over the *same* target with the *same*
draws (common random numbers): at frame k a cell j in view reports a
detection when ``u[k, j] < p_D`` at the target's cell, ``u[k, j] < p_F``
elsewhere (thesis figure 4.1). The policies differ only in where the camera
is:

- ``open_loop``: the plan flown as planned;
- ``closed_loop``: the same plan, replanned in flight by
  :class:`planner.replanning.adaptive.AdaptiveSearch` from the run's own scans (by
  default on the map given no detection yet, :mod:`planner.replanning.searchmap`: a
  run is judged by its first true detection, so reports are not chased);
- ``pattern``: the survey a crew would fly: the best certified search
  pattern the planner's guard compares with (:func:`planner.planning.guard_pattern`:
  over the likeliest region of the prior, spacing from the camera, chosen where the
  grid resolves the camera), or, when no pattern can be flown
  in the mission, the lawnmower over the likeliest box with idealised turns
  (:func:`planner.patterns.lawnmower.likely_box_lawnmower`).

Frames are the mission's time samples. A run's randomness comes from
``numpy.random.default_rng([seed, run])``, so a run's outcome does not depend
on how runs are split between worker processes.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from estimator.correction import Footprint, footprints
from estimator.map import Scan
from estimator.measurement import RandomWalk, sample_cells
from estimator.motion import apply, steps_at, transition_matrix
from planner.curves.trajectory import CompositeTrajectory, Trajectory
from planner.formats.mission import Mission, UnknownTarget
from planner.patterns.flight import PatternError
from planner.patterns.lawnmower import likely_box_lawnmower, sample_polyline
from planner.planning.pattern_guard import guard_pattern
from planner.program.context import Context, build_context
from planner.replanning.adaptive import AdaptiveSearch
from planner.replanning.receding import ReplanSettings

POLICIES = ("closed_loop", "open_loop", "pattern")


@dataclass(frozen=True)
class RunOutcome:
    """One run under one policy: first true detection time (NaN: none), false detections, replans."""

    detection_time_s: float
    false_detections: int
    replans_tried: int = 0
    replans_accepted: int = 0
    replan_elapsed_s: tuple[float, ...] = ()
    peak_on_target: bool | None = None
    replans_cut_by_budget: int = 0  # solves the wall-clock budget stopped (the plan is still certified)


@dataclass(frozen=True, kw_only=True)
class CompareSetup:
    """Everything a worker needs (picklable): mission, plan, models, settings."""

    mission: Mission
    plan_pieces: tuple[tuple[np.ndarray, float], ...]  # (control points, duration_s) per segment
    settings: ReplanSettings
    target_xy_m: tuple[float, float] | None
    p_detect: float | None = None
    p_false: float | None = None
    sim_p_detect: float | None = None
    sim_p_false: float | None = None
    seed: int = 0
    # the pattern policy's path: (control points, duration_s) per segment of a certified pattern, or a
    # polyline (k, 2) flown at v_max; filled once by :func:`with_survey` (None: computed on use)
    survey_pieces: tuple[tuple[np.ndarray, float], ...] | None = None
    survey_polyline: np.ndarray | None = None
    survey_label: str = ""


def with_survey(setup: CompareSetup) -> CompareSetup:
    """``setup`` with the pattern policy's path chosen (once, before the runs are shared out)."""
    if setup.survey_pieces is not None or setup.survey_polyline is not None:
        return setup
    ctx = build_context(setup.mission)
    try:
        pp = guard_pattern(setup.mission, ctx)  # the pattern the planner's guard compares with
    except PatternError:
        pp = None
    if pp is not None and pp.feasible:
        return dataclasses.replace(setup, survey_pieces=tuple(pp.pieces), survey_label=f"pattern: {pp.layout.label}")
    lm = likely_box_lawnmower(setup.mission, ctx=ctx)
    label = (f"lawnmower over the likeliest {lm.mass_fraction:.0%} box, {lm.spacing_m:.0f} m, idealised turns "
             "(no certified pattern can be flown here)")
    return dataclasses.replace(setup, survey_polyline=lm.path_m, survey_label=label)


def compare_policies(
    setup: CompareSetup, *, runs: int, workers: int = 1, progress: Callable[[int], None] | None = None,
) -> dict[str, list[RunOutcome]]:
    """Fly ``runs`` runs under every policy; ``progress(done_runs)`` after each chunk. ``workers`` <= 2 is polite."""
    if runs < 1:
        raise ValueError(f"runs must be >= 1, got {runs}")
    setup = with_survey(setup)
    chunk = max(1, min(25, math.ceil(runs / max(1, 4 * workers))))
    ranges = [(a, min(a + chunk, runs)) for a in range(0, runs, chunk)]
    out: dict[str, list[RunOutcome]] = {p: [] for p in POLICIES}
    done = 0
    if workers <= 1:
        results = (_run_chunk(setup, a, b) for a, b in ranges)
        for part in results:
            done = _merge(out, part, done, progress)
        return out
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for part in pool.map(_run_chunk, [setup] * len(ranges), *zip(*ranges, strict=True)):
            done = _merge(out, part, done, progress)
    return out


def expected_shares(setup: CompareSetup) -> dict[str, float]:
    """Exact detected share by t_f of the two fixed paths (``open_loop``, ``pattern``): no sampling noise.

    The probability of a first true detection is ``1 - sum(u_K)`` with
    ``u_0`` the prior and, frame by frame, ``u_k = (1 - p_D(k)) * A^{s_k} u_{k-1}``
    (the simulated target's random walk ``A``, none for a fixed target); a
    known start (``target_xy_m``) starts ``u_0`` on its cell.
    """
    setup = with_survey(setup)
    ctx = build_context(setup.mission)
    world = _World(setup, ctx)
    if world.target_cell is None:
        start = np.asarray(ctx.prior, dtype=float).reshape(-1)
    else:
        start = np.zeros(ctx.grid.size)
        start[world.target_cell] = 1.0
    operator = transition_matrix(ctx.free) if world.moving else None
    out = {}
    for name, prints in (("open_loop", world.open_prints), ("pattern", world.survey_prints)):
        u = start.copy()
        for k, fp in enumerate(prints):
            if operator is not None and world.steps[k]:
                u = apply(operator, u, steps=int(world.steps[k]))
            u[fp.cells] *= 1.0 - fp.p_d
        out[name] = float(1.0 - u.sum())
    return out


def _merge(out: dict[str, list[RunOutcome]], part: dict[str, list[RunOutcome]], done: int, progress: Callable[[int], None] | None) -> int:
    for p in POLICIES:
        out[p].extend(part[p])
    done += len(part[POLICIES[0]])
    if progress is not None:
        progress(done)
    return done


def _run_chunk(setup: CompareSetup, first: int, last: int) -> dict[str, list[RunOutcome]]:
    ctx = build_context(setup.mission)
    world = _World(setup, ctx)
    out: dict[str, list[RunOutcome]] = {p: [] for p in POLICIES}
    for run in range(first, last):
        targets, draws = world.draw(run)
        out["open_loop"].append(world.fixed_path(world.open_prints, targets, draws))
        out["pattern"].append(world.fixed_path(world.survey_prints, targets, draws))
        out["closed_loop"].append(world.closed_loop(targets, draws))
    return out


class _World:
    """The shared pieces of a comparison: frames, footprints of the fixed paths, the target's law."""

    def __init__(self, setup: CompareSetup, ctx: Context) -> None:
        m = setup.mission
        self.setup, self.ctx = setup, ctx
        pieces = list(setup.plan_pieces)
        self.plan: Trajectory | CompositeTrajectory = (
            Trajectory(*pieces[0]) if len(pieces) == 1 else CompositeTrajectory.from_pieces(pieces))
        self.times = np.linspace(0.0, m.nominal_duration_s, m.planner.time_samples)
        t = m.target
        self.moving = isinstance(t, UnknownTarget)
        self.speed = t.speed_max_m_s if isinstance(t, UnknownTarget) else None
        self.steps = (steps_at(self.times, dx_m=min(ctx.grid.dx_m, ctx.grid.dy_m), speed_max_m_s=self.speed)
                      if self.speed is not None else np.zeros(self.times.size, dtype=np.int64))
        self.walk = RandomWalk(ctx.free)
        poses = self.plan.position(self.times)
        psi = self.plan.heading_psi(self.times)
        if m.start_psi_rad is not None:
            psi[0] = m.start_psi_rad
        self.open_prints = self._sim_prints(poses, psi)
        survey = with_survey(setup)
        if survey.survey_pieces is not None:
            flown = CompositeTrajectory.from_pieces(list(survey.survey_pieces))
            spos, spsi = flown.position(self.times), flown.heading_psi(self.times)
            if m.start_psi_rad is not None:
                spsi[0] = m.start_psi_rad
        elif survey.survey_polyline is not None:
            spos, spsi = sample_polyline(survey.survey_polyline, m.limits.v_max_m_s, self.times)
        else:
            raise ValueError("the setup's survey has neither survey_pieces nor survey_polyline")
        self.survey_prints = self._sim_prints(spos, spsi)
        self.target_cell = None
        if setup.target_xy_m is not None:
            self.target_cell = int(ctx.grid.cell_index(np.asarray(setup.target_xy_m, dtype=float)))

    def _sim_prints(self, poses: np.ndarray, psi: np.ndarray) -> list[Footprint]:
        s = self.setup
        return footprints(self.ctx.sensor, self.ctx.obstacles, self.ctx.grid, poses, psi,
                          p_detect=s.sim_p_detect, p_false=s.sim_p_false)

    def draw(self, run: int) -> tuple[np.ndarray, np.ndarray]:
        """The run's target cell at every frame ``(K,)`` and its uniform draws ``(K, N)``."""
        rng = np.random.default_rng([self.setup.seed, run])
        if self.target_cell is None:
            start = sample_cells(self.ctx.target_prior(), rng, runs=1)
        else:
            start = np.array([self.target_cell])
        cells = np.empty(self.times.size, dtype=np.int64)
        cur = start
        for k, steps in enumerate(self.steps):  # sequential in time: a walk
            if self.moving and steps:
                cur = self.walk.step(cur, rng, steps=int(steps))
            cells[k] = cur[0]
        return cells, rng.random((self.times.size, self.ctx.grid.size))

    def fixed_path(self, prints: list[Footprint], targets: np.ndarray, draws: np.ndarray) -> RunOutcome:
        first, false = math.nan, 0
        for k, fp in enumerate(prints):
            hit, n_false = _measure(fp, targets[k], draws[k])
            false += n_false
            if hit and math.isnan(first):
                first = float(self.times[k])
        return RunOutcome(first, false)

    def closed_loop(self, targets: np.ndarray, draws: np.ndarray) -> RunOutcome:
        s, ctx = self.setup, self.ctx
        search = AdaptiveSearch(s.mission, self.plan, settings=s.settings, p_detect=s.p_detect,
                                p_false=s.p_false, context=ctx)
        first, false = math.nan, 0
        for k, t in enumerate(self.times):
            tk = np.array([t])
            xy = search.position(tk)[0]
            v = search.velocity(tk)[0]
            psi = math.atan2(v[1], v[0])
            if k == 0 and s.mission.start_psi_rad is not None:
                psi = s.mission.start_psi_rad
            fp = self._sim_prints(xy[None, :], np.array([psi]))[0]
            hit, n_false = _measure(fp, targets[k], draws[k])
            false += n_false
            if hit and math.isnan(first):
                first = float(t)
            y = draws[k, fp.cells] < np.where(fp.cells == targets[k], fp.p_d, fp.p_f)
            scan = Scan(time_s=float(t), vehicle_xy_m=xy, psi_rad=psi,
                        detections_xy_m=ctx.grid.cells_xy[fp.cells[y]])
            search.step(float(t), [scan])
        recs = search.records
        return RunOutcome(first, false, len(recs), sum(r.accepted for r in recs),
                          tuple(r.elapsed_s for r in recs), search.map.peak().cell_index == int(targets[-1]),
                          sum("time budget" in r.message for r in recs))


def _measure(fp: Footprint, target: int, u: np.ndarray) -> tuple[bool, int]:
    """(true detection?, number of false detections) of one frame with draws ``u (N,)``."""
    at = fp.cells == target
    y = u[fp.cells] < np.where(at, fp.p_d, fp.p_f)
    return bool(np.any(y & at)), int(np.count_nonzero(y & ~at))


def summarise(outcomes: list[RunOutcome], *, duration_s: float) -> dict[str, Any]:
    """The operator's figures of one policy (see ``compare`` in the README)."""
    times = np.array([o.detection_time_s for o in outcomes])
    detected = ~np.isnan(times)
    n = len(outcomes)
    k = int(np.count_nonzero(detected))
    out = {
        "runs": n,
        "detected_share": k / n,
        "detected_share_ci95": list(wilson_interval(k, n)),
        # over the runs that detected (None when none did); undetected runs count in detected_share
        "time_to_detection_median_s": float(np.median(times[detected])) if k else None,
        "time_to_detection_p90_s": float(np.quantile(times[detected], 0.9)) if k else None,
        "false_detections_mean": float(np.mean([o.false_detections for o in outcomes])),
    }
    elapsed = [e for o in outcomes for e in o.replan_elapsed_s]
    if elapsed:
        out["replans_per_run_mean"] = float(np.mean([o.replans_tried for o in outcomes]))
        out["replans_accepted_per_run_mean"] = float(np.mean([o.replans_accepted for o in outcomes]))
        out["replan_time_p95_s"] = float(np.quantile(elapsed, 0.95))
        out["peak_on_target_share"] = float(np.mean([bool(o.peak_on_target) for o in outcomes]))
    return out


def paired_margin(a: list[RunOutcome], b: list[RunOutcome]) -> dict[str, Any]:
    """Detected share of ``a`` minus ``b`` on the same runs, with a normal 95 % interval of the paired mean."""
    da = np.array([not math.isnan(o.detection_time_s) for o in a], dtype=float)
    db = np.array([not math.isnan(o.detection_time_s) for o in b], dtype=float)
    d = da - db
    mean = float(np.mean(d))
    half = 1.959964 * float(np.std(d, ddof=1)) / math.sqrt(d.size) if d.size > 1 else math.inf
    return {"detected_share_difference": mean, "ci95": [mean - half, mean + half],
            "runs_only_first": int(np.count_nonzero(d > 0)), "runs_only_second": int(np.count_nonzero(d < 0))}


def wilson_interval(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score 95 % interval of a proportion ``k / n``."""
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)
