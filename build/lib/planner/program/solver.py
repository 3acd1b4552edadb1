"""One nonlinear program per (degree, initial guess), solved with SciPy's SLSQP.

SLSQP is the same family as the thesis's fmincon SQP; with analytic gradients
of the objective and of every constraint row it needs few evaluations on these
small problems (2(n + 1) variables at most). ``benchmarks`` compares it with
``trust-constr``.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Protocol

import numpy as np
from threadpoolctl import ThreadpoolController

from planner.program.constraints import Clearance, Dynamics, DynamicsInZ, FixedDurationRows
from planner.program.objective import Objective
from planner.program.variables import Layout

STALL_ITERATIONS = 10
STALL_RTOL = 1e-6
STALL_VIOLATION = 1e-6  # scaled rows: 1e-6 of v_max^2, 10 um of clearance
GRADIENT_FLOOR = 1e-3  # objective gradient (per unit of z) SLSQP sees at the start, at least


class _Stop(Exception):
    """Raised inside a callback to end SLSQP early (budget spent or cancelled)."""


@dataclass
class Program:
    """The pieces of one nonlinear program: variables, objective, constraint rows."""

    layout: Layout
    objective: Objective  # DetectionObjective | LengthObjective | NoObjective
    dynamics: Dynamics | None  # None: no speed or turn-rate rows (a stage that only clears obstacles)
    clearance: Clearance | None
    fixed_duration_s: float
    duration_weight: float = 0.0
    objective_scale: float = 1.0  # the solver sees cost * scale, of order 1 like the constraint rows
    bounds: list[tuple[float | None, float | None]] | None = None
    _dynamics_z: DynamicsInZ | FixedDurationRows | None = field(default=None, init=False, repr=False)  # built on first use

    def with_objective(
        self, objective: Objective, *, objective_scale: float = 1.0, clearance: bool = True, dynamics: bool = True,
    ) -> Program:
        """The same variables and constraints (sharing their precomputed forms) with another objective.

        ``clearance=False`` drops the obstacle rows, ``dynamics=False`` the speed and turn-rate rows.
        """
        out = dataclasses.replace(
            self, objective=objective, objective_scale=objective_scale,
            clearance=self.clearance if clearance else None, dynamics=self.dynamics if dynamics else None,
        )
        if dynamics and self.dynamics is not None:
            out._dynamics_z = self._dynamics_rows(self.dynamics)
        return out

    def _dynamics_rows(self, dynamics: Dynamics) -> DynamicsInZ | FixedDurationRows:
        """``dynamics`` (this program's) in the variables: with the duration free, or at the fixed one."""
        if self._dynamics_z is None:
            rows = dynamics.in_variables(self.layout.A, self.layout.b)
            self._dynamics_z = rows if self.layout.free_duration else rows.at_duration(self.fixed_duration_s)
        return self._dynamics_z

    def split(self, z: np.ndarray) -> tuple[np.ndarray, float]:
        return self.layout.control_points(z), self.layout.duration(z, self.fixed_duration_s)

    def fun(self, z: np.ndarray) -> tuple[float, np.ndarray]:
        cpts, tf = self.split(z)
        ov = self.objective.evaluate(cpts, tf)
        grad = self.layout.grad_to_z(ov.grad_cpts)
        if self.layout.free_duration:
            grad = np.append(grad, ov.grad_duration + self.duration_weight)
        value = ov.value + self.duration_weight * tf * self.layout.free_duration
        return value * self.objective_scale, grad * self.objective_scale

    def cons(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every constraint row ``g >= 0`` and its Jacobian in ``z``."""
        zp = z[: self.layout.n_points_vars]
        if self.dynamics is None:
            g, jac = np.zeros(0), np.zeros((0, self.layout.size))
        else:
            rows = self._dynamics_rows(self.dynamics)
            if isinstance(rows, DynamicsInZ):  # the duration is the last variable
                g, jac, dg_dt = rows.rows(zp, float(z[-1]))
                jac = np.concatenate([jac, dg_dt[:, None]], axis=1)
            else:
                g, jac = rows.rows(zp)
        if self.clearance is not None and self.clearance.count:
            gc, dgc = self.clearance.rows(self.layout.control_points(z))
            jc = self.layout.grad_to_z(dgc)
            if self.layout.free_duration:
                jc = np.concatenate([jc, np.zeros((len(gc), 1))], axis=1)
            g = np.concatenate([g, gc])
            jac = np.concatenate([jac, jc], axis=0)
        return g, jac


class Solvable(Protocol):
    """What :func:`solve` needs of a program: :class:`Program` and the composite ones."""

    @property
    def bounds(self) -> list[tuple[float | None, float | None]] | None:
        """Variable bounds ``(lo, hi)`` per variable, or None for none; read only, so a program may narrow it."""

    def fun(self, z: np.ndarray) -> tuple[float, np.ndarray]: ...

    def cons(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass(frozen=True)
class Outcome:
    z: np.ndarray
    status: str
    message: str
    iterations: int
    evaluations: int
    time_s: float
    max_violation: float


def solve(
    program: Solvable,
    z0: np.ndarray,
    *,
    max_evaluations: int,
    deadline: float | None = None,
    should_stop: Callable[[], bool] | None = None,
    ftol: float = 1e-9,
    stall_iterations: int = STALL_ITERATIONS,
    stall_rtol: float | None = None,
    restarts: int = 1,
) -> Outcome:
    """Run SLSQP from ``z0``; stops at ``max_evaluations``, the ``deadline`` (perf_counter) or on cancel.

    With ``stall_rtol`` (``STALL_RTOL`` is the planner's choice for path
    length) it also stops when the objective has not changed by that much
    (relative) over ``stall_iterations`` iterations and the iterate meets the
    constraints (to ``STALL_VIOLATION``, well inside the
    margins the rows keep from the limits): on a flat valley (path length is
    blind to how the curve is parametrised) SLSQP otherwise spends most of its
    iterations on the last 0.01 %. A stall is often a plateau of SLSQP's
    quasi-Newton model, so the first ``restarts`` stalls restart it from there.
    ``iterations`` and ``evaluations`` count every restart.
    """
    t0 = time.perf_counter()
    start = np.array(z0, dtype=float)
    counter = {"f": 0, "it": 0}
    cons_cache: dict[str, tuple[bytes, tuple[np.ndarray, np.ndarray]]] = {}
    fun_cache: dict[str, tuple[bytes, tuple[float, np.ndarray]]] = {}
    last = {"z": start}
    history: list[float] = []

    def cons_cached(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        key = z.tobytes()
        hit = cons_cache.get("c")
        if hit is None or hit[0] != key:
            cons_cache["c"] = (key, program.cons(z))
        return cons_cache["c"][1]

    # SLSQP's first step is the negative gradient and its ftol is absolute: with J in [0, 1] and
    # metres as variables the gradient of a warm start is ~1e-5, the first step changes J by less
    # than ftol and SLSQP stops at once. Scale the objective so its gradient at the start is at least
    # GRADIENT_FLOOR (never down, at most 1e4 up).
    f0, g0 = program.fun(start)
    counter["f"] += 1
    g_inf = float(np.abs(g0).max()) if g0.size else 0.0
    scale = min(max(1.0, GRADIENT_FLOOR / g_inf), 1e4) if g_inf > 0.0 else 1.0
    fun_cache["f"] = (start.tobytes(), (f0 * scale, g0 * scale))

    def fun(z: np.ndarray) -> tuple[float, np.ndarray]:
        hit = fun_cache.get("f")
        if hit is not None and hit[0] == z.tobytes():
            return hit[1]
        counter["f"] += 1
        if counter["f"] > max_evaluations:
            raise _Stop("max_evaluations reached")
        if deadline is not None and time.perf_counter() > deadline:
            raise _Stop("time budget reached")
        if should_stop is not None and should_stop():
            raise _Stop("cancelled")
        f, g = program.fun(z)
        out = (f * scale, g * scale)
        fun_cache["f"] = (z.tobytes(), out)
        return out

    def callback(xk: np.ndarray) -> None:
        counter["it"] += 1
        last["z"] = np.array(xk, dtype=float)
        if stall_rtol is None:
            return
        f = fun(xk)[0]  # cached: SLSQP has just evaluated this iterate
        g = cons_cached(xk)[0]
        history.append(f)
        if len(history) > stall_iterations and (not g.size or float(g.min()) >= -STALL_VIOLATION):
            if abs(history[-1 - stall_iterations] - f) <= stall_rtol * max(abs(f), 1e-12):
                raise _Stop("converged: no progress over the last iterations")

    # imported here: what only reads or certifies plans never loads SciPy's optimiser
    from scipy.optimize import minimize

    constraints = [{"type": "ineq", "fun": lambda z: cons_cached(z)[0], "jac": lambda z: cons_cached(z)[1]}]
    for _ in range(1 + restarts):
        try:
            # scipy-stubs types a constraint's fun as scalar-valued; SLSQP takes a vector of rows
            res = minimize(  # type: ignore[call-overload]
                fun, start, jac=True, method="SLSQP", bounds=program.bounds,
                constraints=constraints, callback=callback,
                options={"maxiter": max(10, max_evaluations), "ftol": ftol},
            )
            z = res.x
            status = "converged" if res.success else "stopped"
            message = str(res.message)
            break
        except _Stop as stop:
            message = str(stop)
            z = last["z"]
            status = "converged" if message.startswith("converged") else "stopped"
            if status != "converged":
                break
            start = z
            history.clear()
    g, _ = program.cons(z)
    violation = float(max(0.0, -g.min())) if g.size else 0.0
    return Outcome(z, status, message, counter["it"], counter["f"], time.perf_counter() - t0, violation)



def one_blas_thread() -> AbstractContextManager[object]:
    """BLAS single-threaded for the block, every BLAS library the process has loaded (SciPy's own
    among them): the planner's matrices are small, and BLAS threads only add scheduling noise
    (measured: up to 2x on the median planning time, 10-20x on a replan, on 2 cores) and compete
    with the service's other work. The limit is the process's, for the block."""
    return _blas_controller().limit(limits=1, user_api="blas")


@lru_cache(maxsize=1)
def _blas_controller() -> ThreadpoolController:
    import scipy.optimize  # noqa: F401 - loaded first, so that its BLAS is one of those limited

    return ThreadpoolController()
