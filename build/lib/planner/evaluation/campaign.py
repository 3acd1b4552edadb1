"""Search campaigns: missions x planners (or patterns) x seeds, each a Monte Carlo of many searches.

A campaign is a study of how well plans find a target. It has two stages of tasks,
both plain functions of plain data so that any executor can run them (a loop here,
a process pool or a Dask cluster in :mod:`gcs.campaigns`):

1. :func:`plan_task`: one plan per (mission, entry), the mission with the entry's
   ``planner`` keys merged in (an entry may set ``pattern`` to fly a search pattern
   instead of optimising);
2. :func:`simulate_task`: one batch of ``batch_runs`` searches of one (mission, entry,
   seed) along its plan (:func:`estimator.montecarlo.run_monte_carlo`: a hidden target
   drawn from the prior, the simulated camera, the Bayes map).

Reproducibility: the batches of a (mission, seed) are fixed by the spec alone (never by
the number of workers), and batch ``b`` draws from the ``b``-th child of
``numpy.random.SeedSequence([seed, mission_index])`` (``spawn``). Every entry of a
mission sees the same targets and draws in the same batch (common random numbers, so
entries are compared on the same searches). A batch returns integer counts; the table
is computed from the counts in a fixed order, so the result is the same bit for bit on
one core or on many workers, in whatever order the batches finish. The plans are
deterministic when the planner ends by convergence or by ``max_evaluations``; one cut
by its wall-clock ``time_budget_s`` may differ between machines (the result records
each plan's solver message and objective).
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from planner.errors import PlannerError
from planner.evaluation.closedloop import wilson_interval
from planner.formats.mission import Mission, MissionError, UnknownTarget, parse_mission
from planner.formats.planfile import PlanFile, plan_to_dict

CAMPAIGN_VERSION = 1
MAX_RUNS = 1_000_000  # searches in one campaign, all cells together
MAX_CELLS = 10_000
Z95 = 1.959964


class CampaignError(PlannerError, ValueError):
    """A campaign spec that cannot be run; the message names the field and the reason."""


@dataclass(frozen=True)
class CampaignEntry:
    """One way of flying each mission: ``planner`` keys merged into the mission's ``planner``."""

    label: str
    planner: dict[str, Any]


@dataclass(frozen=True)
class CampaignSpec:
    """missions x entries x seeds, ``runs`` searches per cell in batches of ``batch_runs``."""

    name: str
    missions: tuple[dict[str, Any], ...]
    entries: tuple[CampaignEntry, ...]
    seeds: tuple[int, ...]
    runs: int
    batch_runs: int = 50

    def mission_for(self, m: int, e: int) -> dict[str, Any]:
        """Mission ``m`` with entry ``e``'s planner keys (a new dict)."""
        body = copy.deepcopy(self.missions[m])
        body["planner"] = {**(body.get("planner") or {}), **copy.deepcopy(self.entries[e].planner)}
        return body

    def batches(self) -> list[tuple[int, int]]:
        """``(first run, runs)`` of each batch of one cell: fixed by ``runs`` and ``batch_runs``."""
        return [(a, min(self.batch_runs, self.runs - a)) for a in range(0, self.runs, self.batch_runs)]


_SPEC_KEYS = {"version", "name", "missions", "planners", "seeds", "runs", "batch_runs"}


def parse_campaign(data: Any) -> CampaignSpec:
    """A :class:`CampaignSpec` from a campaign file's JSON; :class:`CampaignError` naming the field.

    ``missions``: mission file objects; ``planners``: objects with a ``label`` and the
    ``planner`` keys to use (``{}`` for the mission's own); ``seeds``: integers; ``runs``:
    searches per (mission, planner, seed); ``batch_runs``: searches per task (50)."""
    if not isinstance(data, dict):
        raise CampaignError(f"a campaign is a JSON object, got {type(data).__name__}")
    unknown = sorted(set(data) - _SPEC_KEYS)
    if unknown:
        raise CampaignError(f"{unknown[0]}: unknown key (a campaign has {', '.join(sorted(_SPEC_KEYS))})")
    version = data.get("version", CAMPAIGN_VERSION)
    if version != CAMPAIGN_VERSION:
        raise CampaignError(f"version: this reader knows campaign version {CAMPAIGN_VERSION}, the file is {version!r}")
    name = data.get("name", "campaign")
    if not isinstance(name, str) or not name.strip() or len(name) > 200:
        raise CampaignError("name: a non-empty string of at most 200 characters")
    missions = data.get("missions")
    if not isinstance(missions, list) or not missions:
        raise CampaignError("missions: a non-empty list of mission objects")
    for i, mission in enumerate(missions):
        if not isinstance(mission, dict):
            raise CampaignError(f"missions[{i}]: a mission object, got {type(mission).__name__}")
        if not isinstance(mission.get("planner", {}), dict):
            raise CampaignError(f"missions[{i}].planner: an object of planner keys")
    entries_raw = data.get("planners", [{"label": "mission's planner", "planner": {}}])
    if not isinstance(entries_raw, list) or not entries_raw:
        raise CampaignError("planners: a non-empty list of {label, planner} objects")
    entries = []
    for i, raw in enumerate(entries_raw):
        if not isinstance(raw, dict) or set(raw) - {"label", "planner"}:
            raise CampaignError(f"planners[{i}]: an object with 'label' and 'planner' only")
        label, planner = raw.get("label", f"planner {i}"), raw.get("planner", {})
        if not isinstance(label, str) or not label or len(label) > 200:
            raise CampaignError(f"planners[{i}].label: a non-empty string of at most 200 characters")
        if not isinstance(planner, dict):
            raise CampaignError(f"planners[{i}].planner: an object of mission planner keys")
        entries.append(CampaignEntry(label, copy.deepcopy(planner)))
    if len({e.label for e in entries}) != len(entries):
        raise CampaignError("planners: labels must be distinct")
    seeds = data.get("seeds", [0])
    if (not isinstance(seeds, list) or not seeds
            or not all(isinstance(s, int) and not isinstance(s, bool) and 0 <= s < 2**63 for s in seeds)):
        raise CampaignError("seeds: a non-empty list of integers in [0, 2^63)")
    if len(set(seeds)) != len(seeds):
        raise CampaignError("seeds: each seed once")
    runs, batch = data.get("runs", 100), data.get("batch_runs", 50)
    for key, value in (("runs", runs), ("batch_runs", batch)):
        if not isinstance(value, int) or isinstance(value, bool) or not 1 <= value <= MAX_RUNS:
            raise CampaignError(f"{key}: an integer in [1, {MAX_RUNS}], got {value!r}")
    cells = len(missions) * len(entries) * len(seeds)
    if cells > MAX_CELLS:
        raise CampaignError(f"missions x planners x seeds = {cells} cells, more than {MAX_CELLS}")
    if cells * runs > MAX_RUNS:
        raise CampaignError(f"{cells} cells x {runs} runs = {cells * runs} searches, more than {MAX_RUNS}")
    spec = CampaignSpec(str(name), tuple(copy.deepcopy(missions)), tuple(entries), tuple(seeds), runs, batch)
    for m in range(len(missions)):
        for e in range(len(entries)):
            try:
                mission = parse_mission(spec.mission_for(m, e))
            except MissionError as exc:
                where = f"missions[{m}]" + (f" with planners[{e}]" if entries[e].planner else "")
                raise CampaignError(f"{where}: {exc}") from None
            if mission.target is None:
                raise CampaignError(f"missions[{m}]: the mission has no target to search for")
    return spec


# ---------------------------------------------------------------------------------------------
# the tasks (plain data in, plain data out: they cross process and machine boundaries)


def plan_task(mission_dict: dict[str, Any]) -> dict[str, Any]:
    """Plan one (mission, entry): ``{"plan": plan file dict | None, "objective", "feasible", "message"}``."""
    from threadpoolctl import threadpool_limits

    from planner.planning.ladder import plan_mission

    with threadpool_limits(limits=1):
        result = plan_mission(parse_mission(mission_dict))
    plan = result.plan
    return {"plan": plan_to_dict(plan) if plan is not None else None,
            "objective": None if result.objective is None else float(result.objective),
            "feasible": bool(plan is not None and plan.feasible), "message": str(result.message),
            "success": bool(result.success)}


def batch_seed(seed: int, mission_index: int, batch: int, batches: int) -> int:
    """The integer seed of batch ``batch`` (of ``batches``) of mission ``mission_index`` under ``seed``."""
    child = np.random.SeedSequence([seed, mission_index]).spawn(batches)[batch]
    hi, lo = (int(v) for v in child.generate_state(2, dtype=np.uint32))
    return (hi << 32) | lo


_CONTEXTS: dict[str, Any] = {}


def _context(mission_dict: dict[str, Any]) -> tuple[Mission, Any]:
    """The mission and its context, kept per process (a worker runs many batches of one mission)."""
    import json

    from planner.program.context import build_context

    key = json.dumps(mission_dict, sort_keys=True)
    if key not in _CONTEXTS:
        if len(_CONTEXTS) > 16:
            _CONTEXTS.clear()
        mission = parse_mission(mission_dict)
        _CONTEXTS[key] = (mission, build_context(mission))
    found: tuple[Mission, Any] = _CONTEXTS[key]
    return found


def simulate_task(mission_dict: dict[str, Any], plan_dict: dict[str, Any], runs: int, seed: int) -> dict[str, Any]:
    """``runs`` searches along one plan, from integer ``seed``: counts only (and the task's compute time).

    ``first_detection_by_frame[k]``: runs whose first true detection is at frame ``k``;
    ``peak_on_target`` / ``peak_within_one_cell``: runs whose final map peaks there."""
    from threadpoolctl import threadpool_limits

    from estimator.montecarlo import run_monte_carlo

    started, cpu = time.perf_counter(), time.thread_time()
    mission, ctx = _context(mission_dict)
    plan = PlanFile.model_validate(plan_dict)
    times = np.linspace(0.0, plan.duration_s, mission.planner.time_samples)
    traj = plan.trajectory()
    psi = traj.heading_psi(times)
    if mission.start_psi_rad is not None:
        psi[0] = mission.start_psi_rad
    t = mission.target
    moving = isinstance(t, UnknownTarget)
    with threadpool_limits(limits=1):
        res = run_monte_carlo(
            ctx.grid, ctx.target_prior(), ctx.sensor, poses_xy_m=traj.position(times), psi_rad=psi, times_s=times,
            obstacles=ctx.obstacles, runs=runs, seed=seed,
            target_speed_max_m_s=t.speed_max_m_s if isinstance(t, UnknownTarget) else None,
            predict=moving, target_moves=moving)
    cumulative = np.rint(res.detection_curve * runs).astype(np.int64)
    first = np.diff(np.concatenate([[0], cumulative]))
    return {"runs": runs, "first_detection_by_frame": [int(v) for v in first],
            "peak_on_target": int(round(res.peak_on_target_share * runs)),
            "peak_within_one_cell": int(round(res.peak_within_one_cell_share * runs)),
            "times_s": [float(v) for v in times], "compute_s": time.perf_counter() - started,
            "cpu_s": time.thread_time() - cpu}


# ---------------------------------------------------------------------------------------------
# running a campaign on any executor


class Mapper(Protocol):
    """Runs ``fn(*args)`` for every args tuple; yields ``(index, result)`` as each finishes."""

    def __call__(self, fn: Callable[..., Any], calls: Sequence[tuple[Any, ...]], /) -> Iterable[tuple[int, Any]]: ...


def in_process(fn: Callable[..., Any], calls: Sequence[tuple[Any, ...]]) -> Iterator[tuple[int, Any]]:
    """The one-core :class:`Mapper`: every call here, in order."""
    for i, args in enumerate(calls):
        yield i, fn(*args)


Progress = Callable[[str, int, int], None]  # (stage, done, total)


def run_campaign(spec: CampaignSpec, *, mapper: Mapper = in_process, progress: Progress | None = None,
                 plans: dict[tuple[int, int], dict[str, Any]] | None = None) -> dict[str, Any]:
    """Plan, then simulate every batch of every cell through ``mapper``; the result (JSON-ready).

    ``plans`` (from :func:`plan_all`) skips the planning stage."""
    started = time.perf_counter()
    if plans is None:
        plans = plan_all(spec, mapper=mapper, progress=progress)
    planned = time.perf_counter()
    calls, where = simulate_calls(spec, plans)
    parts: dict[int, dict[str, Any]] = {}
    for i, out in mapper(simulate_task, calls):
        parts[i] = out
        if progress is not None:
            progress("simulating", len(parts), len(calls))
    result = _result(spec, plans, [(where[i], parts[i]) for i in range(len(calls))])
    result["timing"].update({"planning_s": planned - started, "simulating_s": time.perf_counter() - planned})
    return result


def plan_all(spec: CampaignSpec, *, mapper: Mapper = in_process,
             progress: Progress | None = None) -> dict[tuple[int, int], dict[str, Any]]:
    """The plan of every (mission, entry), through ``mapper``."""
    pairs = [(m, e) for m in range(len(spec.missions)) for e in range(len(spec.entries))]
    plans: dict[tuple[int, int], dict[str, Any]] = {}
    for i, out in mapper(plan_task, [(spec.mission_for(m, e),) for m, e in pairs]):
        plans[pairs[i]] = out
        if progress is not None:
            progress("planning", len(plans), len(pairs))
    return plans


def simulate_calls(spec: CampaignSpec, plans: dict[tuple[int, int], dict[str, Any]]
                   ) -> tuple[list[tuple[Any, ...]], list[tuple[int, int, int, int]]]:
    """The arguments of every :func:`simulate_task` and its ``(mission, entry, seed index, batch)``."""
    batches = spec.batches()
    calls: list[tuple[Any, ...]] = []
    where: list[tuple[int, int, int, int]] = []
    for (m, e), found in sorted(plans.items()):
        if found["plan"] is None:
            continue  # no plan, no searches: the row says so
        body = spec.mission_for(m, e)
        for s, seed in enumerate(spec.seeds):
            for b, (_, runs) in enumerate(batches):
                calls.append((body, found["plan"], runs, batch_seed(seed, m, b, len(batches))))
                where.append((m, e, s, b))
    return calls, where


def _result(spec: CampaignSpec, plans: dict[tuple[int, int], dict[str, Any]],
            parts: list[tuple[tuple[int, int, int, int], dict[str, Any]]]) -> dict[str, Any]:
    rows = []
    for m in range(len(spec.missions)):
        for e, entry in enumerate(spec.entries):
            mine = [p for (mm, ee, _, _), p in parts if (mm, ee) == (m, e)]
            plan = plans[(m, e)]
            row: dict[str, Any] = {
                "mission": str(spec.missions[m].get("name", f"mission {m}")), "mission_index": m,
                "planner": entry.label, "plan_objective": plan["objective"], "plan_feasible": plan["feasible"],
                "plan_message": plan["message"],
            }
            row.update(_figures(mine))
            row["by_seed"] = [{"seed": seed, **_figures([p for (mm, ee, ss, _), p in parts if (mm, ee, ss) == (m, e, s)],
                                                        curve=False)} for s, seed in enumerate(spec.seeds)]
            rows.append(row)
    compute = [p["compute_s"] for _, p in parts]
    return {"version": CAMPAIGN_VERSION, "name": spec.name, "runs_per_cell": spec.runs, "seeds": list(spec.seeds),
            "batch_runs": spec.batch_runs, "tasks": len(parts), "rows": rows,
            "plans": [{"mission_index": m, "planner": spec.entries[e].label, **plans[(m, e)]}
                      for m, e in sorted(plans)],
            # not part of the reproducible result: wall and compute times of this execution
            "timing": {"task_compute_s_sum": float(sum(compute)),
                       "task_cpu_s_sum": float(sum(p["cpu_s"] for _, p in parts))}}


def _figures(parts: list[dict[str, Any]], *, curve: bool = True) -> dict[str, Any]:
    """The table's figures of a set of batches, from their integer counts (in batch order)."""
    if not parts:
        return {"runs": 0, "detected_share": None, "detected_share_ci95": None, "time_to_detection_mean_s": None,
                "time_to_detection_ci95_s": None, "time_to_detection_median_s": None, "peak_on_target_share": None}
    times = np.asarray(parts[0]["times_s"], dtype=float)
    counts = np.sum([np.asarray(p["first_detection_by_frame"], dtype=np.int64) for p in parts], axis=0)
    n = int(sum(p["runs"] for p in parts))
    k = int(counts.sum())
    out: dict[str, Any] = {"runs": n, "detected": k, "detected_share": k / n,
                           "detected_share_ci95": list(wilson_interval(k, n))}
    if k:
        mean = float(counts @ times) / k
        var = float(counts @ (times - mean) ** 2) / (k - 1) if k > 1 else math.inf
        half = Z95 * math.sqrt(var / k) if k > 1 else math.inf
        cum = np.cumsum(counts)
        out.update({"time_to_detection_mean_s": mean,
                    "time_to_detection_ci95_s": [mean - half, mean + half] if math.isfinite(half) else None,
                    "time_to_detection_median_s": float(times[int(np.searchsorted(cum, (k + 1) // 2))])})
    else:
        out.update({"time_to_detection_mean_s": None, "time_to_detection_ci95_s": None,
                    "time_to_detection_median_s": None})
    out["peak_on_target_share"] = sum(p["peak_on_target"] for p in parts) / n
    if curve:
        out["times_s"] = times.tolist()
        out["detection_share_by_time"] = (np.cumsum(counts) / n).tolist()
    return out


def campaign_table(result: dict[str, Any]) -> str:
    """The result's rows as a fixed-width text table (the CLI prints it)."""
    head = f"{'mission':<22} {'planner':<24} {'runs':>6} {'detected':>9} {'95% CI':>15} {'t_detect mean':>14} {'95% CI':>17} {'1-J':>6}"
    lines = [head, "-" * len(head)]
    for r in result["rows"]:
        share = "-" if r["detected_share"] is None else f"{r['detected_share']:.1%}"
        ci = "-" if r["detected_share_ci95"] is None else "[{:.1%}, {:.1%}]".format(*r["detected_share_ci95"])
        tm = "-" if r["time_to_detection_mean_s"] is None else f"{r['time_to_detection_mean_s']:.2f} s"
        tci = "-" if r["time_to_detection_ci95_s"] is None else "[{:.2f}, {:.2f}]".format(*r["time_to_detection_ci95_s"])
        pj = "-" if r["plan_objective"] is None else f"{1 - r['plan_objective']:.3f}"
        lines.append(f"{r['mission'][:22]:<22} {r['planner'][:24]:<24} {r['runs']:>6} {share:>9} {ci:>15} {tm:>14} {tci:>17} {pj:>6}")
    return "\n".join(lines)
