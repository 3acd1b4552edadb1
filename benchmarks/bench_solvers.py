"""Solver benchmark: SLSQP (the planner's choice) against trust-constr and COBYQA on the same programs.

Run from the repository root::

    .venv/bin/python -m benchmarks.bench_solvers [--runs 3] [--only SUBSTR] [--start planner|straight]
        [--time-cap 60] [--no-cobyqa] [--blas-threads 1] [--verbose]

For every scenario it builds the planner's final-stage program exactly as
``planner.planning.ladder`` does (``build_context``, ``_layout``, ``_program``)
at the mission's degree, packs ONE start and solves that same program from
that same start with every method. The start is the "straight" guess of
``_initial_guesses``; with ``--start planner`` (the default) a
``detection_first`` mission carries it through the planner's detection-first
stages first (the wide-footprint optimum projected clear of the obstacles,
as ``_solve_degree`` does; from the
raw straight line the camera sees no cell in the detection scenarios, J = 1
is flat there and every method stops at once). The methods:

* ``SLSQP``: ``planner.program.solver.solve`` (what ``plan_mission`` runs), capped at
  the mission's ``planner.max_evaluations``;
* ``trust-constr``: ``scipy.optimize.minimize`` with the same analytic
  objective gradient, the constraint rows as one ``NonlinearConstraint`` with
  its analytic Jacobian (``g >= 0``), ``Bounds`` from ``program.bounds``, the
  default BFGS Hessian approximations, ``maxiter`` 500 and the same
  evaluation cap;
* ``COBYQA``: derivative free (objective values only; the constraint rows come
  from ``program.cons``, whose unused Jacobian is part of its cost), the same
  bounds and ``g >= 0`` constraint, ``maxfev`` at the same evaluation cap.

Every run is also cut at ``--time-cap`` seconds (raised from inside the
objective; the last accepted iterate is then certified). The program and the
start are built once per scenario, outside the timed region (programs keep no
state between solves). BLAS runs single-threaded by default (``--blas-threads``; the module
re-runs itself with the thread variables set): on this shared 2-core machine
threaded OpenBLAS slows trust-constr's small QR factorisations about tenfold.
SciPy's UserWarnings from trust-constr (singular
constraint Jacobian, skipped BFGS updates) are silenced.

How to read the table:

* ``median s``: median wall time of one solve over ``--runs`` runs (solve
  only: no context building, no certification).
* ``evals``: objective evaluations of the last run (SLSQP and trust-constr
  evaluate value and gradient together; COBYQA values only). ``iters`` its
  iterations.
* ``J``: the objective of the result as the planner reports it (``_candidate``:
  miss probability for detection, path length in metres for length, plus the
  duration weight for a free duration). Lower is better.
* ``dJ %``: J relative to the best certified J of the methods on that row's
  scenario (0 = the best; ``-`` when the row is not certified).
* ``viol``: largest violation of the program's constraint rows ``g >= 0``
  at the result (scaled units, the solver's own view).
* ``feas``: the convex-hull certificate of ``planner.curves.certify`` via ``_candidate``
  (the same check ``plan_mission`` uses to accept a plan).
* ``status``: converged (the method's own success flag) or stopped (cap,
  time limit or failure), with the method's message in ``--verbose`` mode.
* ``x SLSQP``: this method's median time divided by SLSQP's on the same
  scenario (above 1 means slower than SLSQP).
* ``load``: 1-minute load average when the scenario finished. The machine
  has 2 cores shared with other engineers' tests; a load above ~2 means the
  times are inflated by contention (ratios within one row are fairer than
  absolute times, since the methods run interleaved run by run).

A method is "better at equal quality" only if it is certified and its dJ is
about 0 (same local minimum); compare its time with SLSQP's in that case.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import Bounds, NonlinearConstraint, minimize

from planner.formats import load_mission
from planner.planning import initial_guesses as _initial_guesses
from planner.planning import layout_for as _layout
from planner.planning import program_for as _program
from planner.planning import project_clear, wide_optimum
from planner.program import Context, Outcome, Program, build_context, solve
from planner.program import candidate as _candidate

SCENARIOS = (
    "obstacle-1-n4",
    "obstacle-1-n8",
    "obstacle-2-n8-de40",
    "detection-1-known",
    "detection-2-beta",
    "detection-3-unknown-tf30-ks41",
)
TRUST_CONSTR_MAXITER = 500
BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


class _Budget(Exception):
    """Raised inside an objective to end a run at its evaluation cap or time limit."""


@dataclass(frozen=True)
class Setup:
    """One scenario's program and start."""

    name: str
    ctx: Context
    degree: int
    guess: str
    program: Program
    z0: np.ndarray
    max_evaluations: int


@dataclass(frozen=True)
class Row:
    scenario: str
    method: str
    times_s: list[float]
    evaluations: int
    iterations: int
    objective: float
    max_violation: float
    feasible: bool
    status: str
    message: str


def scenario_folder() -> Path:
    return Path(__file__).resolve().parent.parent / "gcs" / "scenarios"


def build_setup(path: Path, *, start: str) -> Setup:
    """The final-stage program of ``plan_mission`` at the mission's degree, and one start.

    ``start="straight"``: the straight guess (the first guess when there is
    none). ``start="planner"``: what ``plan_mission`` feeds the final program
    from that guess: for a detection mission with ``initial_guess:
    "detection_first"``, the straight guess carried through the
    detection-first stages (``wide_optimum`` then ``project_clear``, as in
    ``_solve_degree``; not timed); otherwise the straight guess itself.
    """
    mission = load_mission(path)
    degree = mission.planner.degree
    if degree == "auto":
        raise SystemExit(f"{path.name}: degree 'auto' is not supported here; expected an integer degree")
    n = int(degree)
    ctx = build_context(mission)
    layout = _layout(ctx, n)
    program = _program(ctx, n, layout)
    starts = dict(_initial_guesses(ctx, n, layout))
    guess = "straight" if "straight" in starts else next(iter(starts))
    z0 = layout.pack(starts[guess], mission.nominal_duration_s)
    kind, seed = mission.planner.objective, mission.planner.initial_guess
    if start == "planner" and kind == "detection" and seed == "detection_first":
        z0 = project_clear(program, wide_optimum(ctx, n, program, starts[guess]))
        guess = f"detection_first({guess})"
    return Setup(mission.name, ctx, n, guess, program, z0, mission.planner.max_evaluations)


def _violation(program: Program, z: np.ndarray) -> float:
    g, _ = program.cons(z)
    return float(max(0.0, -g.min())) if g.size else 0.0


def _value_only(program: Program) -> Callable[[np.ndarray], float]:
    """Objective value as ``Program.fun`` computes it, without the gradient (for derivative-free methods)."""

    def value(z: np.ndarray) -> float:
        cpts, tf = program.split(z)
        v = program.objective.value(cpts, tf) + program.duration_weight * tf * program.layout.free_duration
        return float(v) * program.objective_scale

    return value


def _bounds(program: Program, size: int) -> Bounds:
    pairs = program.bounds or [(None, None)] * size
    lb = np.array([-np.inf if lo is None else lo for lo, _ in pairs], dtype=float)
    ub = np.array([np.inf if hi is None else hi for _, hi in pairs], dtype=float)
    return Bounds(lb, ub)


def _cached_cons(program: Program) -> tuple[Callable[[np.ndarray], np.ndarray], Callable[[np.ndarray], np.ndarray]]:
    """Constraint rows and Jacobian from one ``program.cons`` call per distinct ``z``."""
    cache: dict[str, tuple[bytes, tuple[np.ndarray, np.ndarray]]] = {}

    def both(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        key = np.asarray(z, dtype=float).tobytes()
        hit = cache.get("c")
        if hit is None or hit[0] != key:
            cache["c"] = (key, program.cons(np.asarray(z, dtype=float)))
        return cache["c"][1]

    return (lambda z: both(z)[0]), (lambda z: both(z)[1])


def run_scipy(setup: Setup, method: str, *, time_cap_s: float) -> Outcome:
    """One trust-constr or COBYQA solve of ``setup.program`` from ``setup.z0``, bounded in evaluations and time."""
    program = setup.program
    z0 = np.array(setup.z0, dtype=float)
    cap = setup.max_evaluations
    t0 = time.perf_counter()
    deadline = t0 + time_cap_s
    counter = {"f": 0, "it": 0}
    last = {"z": z0}
    gradient = method == "trust-constr"
    inner: Callable = program.fun if gradient else _value_only(program)

    def fun(z: np.ndarray):
        counter["f"] += 1
        if counter["f"] > cap:
            raise _Budget("max_evaluations reached")
        if time.perf_counter() > deadline:
            raise _Budget(f"time cap {time_cap_s:g} s reached")
        return inner(np.asarray(z, dtype=float))

    def callback(intermediate_result) -> None:
        counter["it"] += 1
        last["z"] = np.array(intermediate_result.x, dtype=float)

    g_fun, g_jac = _cached_cons(program)
    bounds = _bounds(program, z0.size)
    if gradient:
        constraint = NonlinearConstraint(g_fun, 0.0, np.inf, jac=g_jac)
        options = {"maxiter": TRUST_CONSTR_MAXITER}
    else:
        constraint = NonlinearConstraint(g_fun, 0.0, np.inf)
        options = {"maxfev": cap, "maxiter": 100 * cap}
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # trust-constr: singular Jacobian, skipped BFGS updates
            res = minimize(fun, z0, jac=gradient or None, method=method, bounds=bounds,
                           constraints=[constraint], callback=callback, options=options)
        z = np.asarray(res.x, dtype=float)
        status = "converged" if res.success else "stopped"
        message = str(res.message)
        iterations = int(getattr(res, "nit", counter["it"]))
    except _Budget as stop:
        z = last["z"]
        status = "stopped"
        message = str(stop)
        iterations = counter["it"]
    elapsed = time.perf_counter() - t0
    return Outcome(z, status, message, iterations, min(counter["f"], cap), elapsed, _violation(program, z))


def run_slsqp(setup: Setup, *, time_cap_s: float) -> Outcome:
    return solve(setup.program, np.array(setup.z0, dtype=float), max_evaluations=setup.max_evaluations,
                 deadline=time.perf_counter() + time_cap_s)


def bench(path: Path, methods: list[str], *, start: str, runs: int, time_cap_s: float) -> list[Row]:
    """Every method on one scenario, interleaved run by run so that load changes hit them alike."""
    setup = build_setup(path, start=start)  # programs hold no state between solves; built once, not timed
    times: dict[str, list[float]] = {m: [] for m in methods}
    last: dict[str, Outcome] = {}
    for _ in range(runs):
        for method in methods:
            t0 = time.perf_counter()
            if method == "SLSQP":
                out = run_slsqp(setup, time_cap_s=time_cap_s)
            else:
                out = run_scipy(setup, method, time_cap_s=time_cap_s)
            times[method].append(time.perf_counter() - t0)
            last[method] = out
    rows = []
    for method in methods:
        out = last[method]
        cand = _candidate(setup.ctx, setup.degree, setup.guess, setup.program, out)
        rows.append(Row(setup.name, method, times[method], out.evaluations, out.iterations, cand.cost,
                        out.max_violation, cand.feasible, out.status, out.message))
    return rows


def _print_rows(rows: list[Row], *, verbose: bool) -> None:
    certified = [r.objective for r in rows if r.feasible]
    best = min(certified) if certified else None
    base = next((statistics.median(r.times_s) for r in rows if r.method == "SLSQP"), None)
    load = os.getloadavg()[0]
    for r in rows:
        med = statistics.median(r.times_s)
        if best is not None and r.feasible:
            gap = f"{100.0 * (r.objective - best) / max(abs(best), 1e-12):7.2f}"
        else:
            gap = f"{'-':>7s}"
        ratio = f"{med / base:7.2f}" if base else f"{'-':>7s}"
        print(f"{r.scenario:30s} {r.method:12s} {med:9.3f} {ratio} {r.evaluations:6d} {r.iterations:6d} "
              f"{r.objective:10.5f} {gap} {r.max_violation:8.1e} {str(r.feasible):>5s} {r.status:>9s} {load:5.2f}")
        if verbose:
            print(f"{'':30s}   {r.message}; times {', '.join(f'{t:.3f}' for t in r.times_s)}")


def _pin_blas_threads(threads: int) -> None:
    """Re-run this module with BLAS limited to ``threads`` threads (0: leave the environment alone).

    The thread count must be set before NumPy loads OpenBLAS. On this shared
    2-core machine a threaded OpenBLAS makes trust-constr's small QR
    factorisations about 10x slower, which would say more about the machine
    than about the method.
    """
    if threads <= 0:
        return
    want = str(threads)
    if all(os.environ.get(var) == want for var in BLAS_THREAD_VARS):
        return
    env = {**os.environ, **dict.fromkeys(BLAS_THREAD_VARS, want)}
    os.execve(sys.executable, [sys.executable, "-m", "benchmarks.bench_solvers", *sys.argv[1:]], env)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--only", default="", help="only scenarios whose name contains this")
    parser.add_argument("--time-cap", type=float, default=60.0, help="seconds per solve before it is cut")
    parser.add_argument("--start", choices=("planner", "straight"), default="planner",
                        help="planner: the start plan_mission gives the final program; straight: the raw straight guess")
    parser.add_argument("--no-cobyqa", action="store_true", help="skip the derivative-free COBYQA rows")
    parser.add_argument("--blas-threads", type=int, default=1,
                        help="BLAS threads (the module re-runs itself with them set); 0 keeps the environment")
    parser.add_argument("--verbose", action="store_true", help="print each result's message and all run times")
    args = parser.parse_args()
    if args.runs < 1:
        raise SystemExit(f"--runs must be at least 1, got {args.runs}")
    if args.time_cap <= 0:
        raise SystemExit(f"--time-cap must be positive seconds, got {args.time_cap}")
    _pin_blas_threads(args.blas_threads)
    folder = scenario_folder()
    paths = [folder / f"{name}.json" for name in SCENARIOS if args.only in name]
    missing = [p.name for p in paths if not p.is_file()]
    if missing:
        raise SystemExit(f"scenario files not found in {folder}: {', '.join(missing)}")
    methods = ["SLSQP", "trust-constr"] + ([] if args.no_cobyqa else ["COBYQA"])
    l1, l5, l15 = os.getloadavg()
    print(f"# solver benchmark on {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load average {l1:.2f} {l5:.2f} {l15:.2f} (1/5/15 min) at start, "
          f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}")
    print(f"# median of {args.runs} runs, start '{args.start}' (same for every method), time cap {args.time_cap:g} s per solve, "
          f"trust-constr maxiter {TRUST_CONSTR_MAXITER}; evaluation cap = mission planner.max_evaluations")
    header = (f"{'scenario':30s} {'method':12s} {'median s':>9s} {'x SLSQP':>7s} {'evals':>6s} {'iters':>6s} "
              f"{'J':>10s} {'dJ %':>7s} {'viol':>8s} {'feas':>5s} {'status':>9s} {'load':>5s}")
    print(header)
    print("-" * len(header))
    for path in paths:
        _print_rows(bench(path, methods, start=args.start, runs=args.runs, time_cap_s=args.time_cap), verbose=args.verbose)
    l1, l5, l15 = os.getloadavg()
    print(f"# load average {l1:.2f} {l5:.2f} {l15:.2f} (1/5/15 min) at end")


if __name__ == "__main__":
    main()
