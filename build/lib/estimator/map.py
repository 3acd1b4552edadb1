"""The target probability map: Bayes correction, prediction, fusion, snapshots.

docs/maths.md#the-map-correction-prediction-fusion; thesis eq. 4.6, 4.8, 4.11. A map owns
its state and changes it in place through ``correct`` / ``predict``; inputs
are never mutated. After every operation the map sums to 1 (to 1e-12), is
zero on obstacle cells, non-negative and finite. A failing call raises before
anything changes.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import scipy.sparse as sp

from estimator import motion
from estimator.correction import bayes_update, check_probability, footprints, normalise_rows
from estimator.errors import EstimatorError, MapError, ScanError
from estimator.grid import Grid
from estimator.obstacles import Obstacles
from estimator.scan import CorrectionReport, Peak, Scan, float_array, is_number
from estimator.sensor import SensorModel

__all__ = ["MAX_PREDICTION_STEPS", "CorrectionReport", "Peak", "ProbabilityMap", "Scan", "fuse"]

SNAPSHOT_FORMAT = "estimator.probability-map/v1"
# A clock jump needing more steps than this is refused (MapError) rather than run for minutes:
# it almost always means a map created at time_s = 0 fed with absolute (epoch) scan times.
MAX_PREDICTION_STEPS = 100_000
_SUM_TOL = 1e-9


class ProbabilityMap:
    """Probability that the (single) target is at each grid node, ``(n, n)`` summing to 1.

    ``target_speed_max_m_s`` set means a moving target: ``predict`` diffuses the
    map one step every ``min(dx, dy) / speed`` seconds. ``None`` means a fixed
    target: ``predict`` only advances the clock. ``p_detect`` / ``p_false``
    optionally replace the sensor's p_D = r and p_F = ratio * p_D by constants
    in the correction (a mismatched model, the thesis's figure 5.10).
    """

    def __init__(
        self,
        grid: Grid,
        prior: np.ndarray,
        *,
        sensor: SensorModel,
        obstacles: Obstacles | None = None,
        target_speed_max_m_s: float | None = None,
        p_detect: float | None = None,
        p_false: float | None = None,
        time_s: float = 0.0,
    ) -> None:
        if not isinstance(grid, Grid):
            raise MapError(f"grid must be a Grid, got {type(grid).__name__}")
        if not isinstance(sensor, SensorModel):
            raise MapError(f"sensor must be a SensorModel, got {type(sensor).__name__}")
        obstacles = Obstacles.none() if obstacles is None else obstacles
        if not isinstance(obstacles, Obstacles):
            raise MapError(f"obstacles must be Obstacles or None, got {type(obstacles).__name__}")
        if target_speed_max_m_s is not None:
            motion.step_period_s(dx_m=min(grid.dx_m, grid.dy_m), speed_max_m_s=target_speed_max_m_s)
        if not is_number(time_s) or not math.isfinite(time_s):
            raise MapError(f"time_s must be a finite number, got {time_s!r}")
        self.grid = grid
        self.sensor = sensor
        self.obstacles = obstacles
        self.free = obstacles.free_mask(grid)
        self.free.setflags(write=False)
        self.target_speed_max_m_s = None if target_speed_max_m_s is None else float(target_speed_max_m_s)
        self.p_detect = check_probability(p_detect, "p_detect")
        self.p_false = check_probability(p_false, "p_false")
        self.time_s = float(time_s)
        self._flat = _check_prior(grid, self.free, prior)
        self._operator: sp.csr_matrix | None = None

    @classmethod
    def from_prior(
        cls,
        grid: Grid,
        prior: np.ndarray,
        *,
        sensor: SensorModel,
        obstacles: Obstacles | None = None,
        target_speed_max_m_s: float | None = None,
        p_detect: float | None = None,
        p_false: float | None = None,
        time_s: float = 0.0,
    ) -> ProbabilityMap:
        """Map from a prior ``(n, n)`` or ``(n * n,)`` (e.g. from ``estimator.priors``).

        The prior must be finite, non-negative, zero on obstacle nodes and sum
        to 1 within 1e-9 (it is then renormalised exactly); MapError otherwise.
        """
        return cls(
            grid,
            prior,
            sensor=sensor,
            obstacles=obstacles,
            target_speed_max_m_s=target_speed_max_m_s,
            p_detect=p_detect,
            p_false=p_false,
            time_s=time_s,
        )

    # state ------------------------------------------------------------------

    @property
    def values(self) -> np.ndarray:
        """The map ``(n, n)`` (y rows), a read-only copy."""
        out = self._flat.reshape(self.grid.shape).copy()
        out.setflags(write=False)
        return out

    @property
    def flat(self) -> np.ndarray:
        """The map ``(n * n,)`` in flat-index order, a read-only copy."""
        out = self._flat.copy()
        out.setflags(write=False)
        return out

    @property
    def operator(self) -> sp.csr_matrix:
        """The prediction operator ``A`` (built on first use); MapError for a fixed target."""
        if self.target_speed_max_m_s is None:
            raise MapError("fixed-target map (target_speed_max_m_s is None) has no prediction operator")
        if self._operator is None:
            self._operator = motion.transition_matrix(self.free)
        return self._operator

    def copy(self) -> ProbabilityMap:
        """An independent copy (same grid, sensor, options, time and values)."""
        twin = ProbabilityMap.__new__(ProbabilityMap)
        twin.__dict__.update(self.__dict__)
        twin._flat = self._flat.copy()
        return twin

    # operations ---------------------------------------------------------------

    def correct(self, scan: Scan) -> CorrectionReport:
        """Apply eq. 4.6 for one scan, then normalise (docs/maths.md#the-map-correction-prediction-fusion).

        Cells in view (positive sensor rate, clear line of sight) get y = 1 if
        a detection's nearest node is that cell and y = 0 otherwise; other
        cells are unchanged before the normalisation. A detection outside the
        grid raises ScanError and leaves the map untouched. Detections whose
        cell is not in view are ignored and counted. If the update would leave
        no mass (p_D = 1 wherever the mass is and nothing detected) the map is
        kept as it was and the report says so. The scan time is not used: see
        :meth:`assimilate` to predict up to it first.
        """
        if not isinstance(scan, Scan):
            raise ScanError(f"correct needs a Scan, got {type(scan).__name__}")
        det_cells = self.grid.cell_index(scan.detections_xy_m)
        outside = np.flatnonzero(det_cells < 0)
        if outside.size:
            k = int(outside[0])
            g = self.grid
            raise ScanError(
                f"detection {k} at {scan.detections_xy_m[k].tolist()} m is outside the grid "
                f"[{g.x_min_m}, {g.x_max_m}] x [{g.y_min_m}, {g.y_max_m}]"
            )
        fp = footprints(
            self.sensor,
            self.obstacles,
            self.grid,
            scan.vehicle_xy_m[None, :],
            np.array([scan.psi_rad]),
            p_detect=self.p_detect,
            p_false=self.p_false,
        )[0]
        detected = np.zeros(self.grid.size, dtype=bool)
        detected[det_cells] = True
        in_view = np.zeros(self.grid.size, dtype=bool)
        in_view[fp.cells] = True
        y = detected[fp.cells]
        used = in_view[det_cells]
        updated = self._flat.copy()
        updated[fp.cells] = bayes_update(self._flat[fp.cells], y, fp.p_d, fp.p_f)
        new, degenerate = normalise_rows(updated, self._flat)
        self._flat = new
        message = (
            "measurement would remove all probability mass (p_D = 1 where the mass is, no "
            "detection): map kept unchanged"
            if degenerate
            else "ok"
        )
        return CorrectionReport(
            cells_in_view=int(fp.cells.size),
            detections_used=int(np.count_nonzero(used)),
            detections_ignored=int(np.count_nonzero(~used)),
            degenerate=bool(degenerate),
            message=message,
        )

    def predict(self, dt_s: float) -> int:
        """Advance the clock by ``dt_s >= 0`` seconds; returns the prediction steps applied.

        Moving target: one step (eq. 4.11) per ``min(dx, dy) / speed`` seconds,
        counted on absolute step instants so the remainder carries over to the
        next call. Fixed target: no step, the clock still advances. More than
        ``MAX_PREDICTION_STEPS`` steps in one call raise MapError (map unchanged).
        """
        if not is_number(dt_s) or not math.isfinite(dt_s) or dt_s < 0.0:
            raise MapError(f"predict needs a finite dt_s >= 0 s, got {dt_s!r}")
        t1 = self.time_s + float(dt_s)
        steps = 0
        if self.target_speed_max_m_s is not None:
            steps = motion.steps_between(
                self.time_s,
                t1,
                dx_m=min(self.grid.dx_m, self.grid.dy_m),
                speed_max_m_s=self.target_speed_max_m_s,
            )
            if steps > MAX_PREDICTION_STEPS:
                raise MapError(
                    f"advancing {dt_s} s from t = {self.time_s} s needs {steps} prediction steps, "
                    f"more than {MAX_PREDICTION_STEPS}; are scan times relative to the map's start?"
                )
            if steps:
                stepped = motion.apply(self.operator, self._flat, steps=steps)
                self._flat = stepped / np.sum(stepped)  # conserve to rounding, then exactly
        self.time_s = t1
        return steps

    def advance_to(self, time_s: float) -> int:
        """Predict up to the absolute ``time_s`` (not earlier than the map's clock)."""
        if not is_number(time_s) or not math.isfinite(time_s) or time_s < self.time_s:
            raise MapError(f"cannot advance a map at t = {self.time_s} s back to {time_s!r} s")
        return self.predict(float(time_s) - self.time_s)

    def assimilate(self, scan: Scan) -> CorrectionReport:
        """Predict up to ``scan.time_s``, then correct with it. Nothing changes if the scan is bad."""
        if not isinstance(scan, Scan):
            raise ScanError(f"assimilate needs a Scan, got {type(scan).__name__}")
        if scan.time_s < self.time_s:
            raise ScanError(f"scan at t = {scan.time_s} s is older than the map (t = {self.time_s} s)")
        if np.any(self.grid.cell_index(scan.detections_xy_m) < 0):
            return self.correct(scan)  # raises ScanError before the clock moves
        self.advance_to(scan.time_s)
        return self.correct(scan)

    def peak(self) -> Peak:
        """Most probable node (the first one on ties)."""
        j = int(np.argmax(self._flat))
        x, y = self.grid.cells_xy[j]
        return Peak(position_m=(float(x), float(y)), cell_index=j, probability=float(self._flat[j]))

    @staticmethod
    def fuse(maps: Sequence[ProbabilityMap | np.ndarray]) -> np.ndarray:
        """Eq. 4.8: probability ``(n, n)`` that a cell holds at least one of the targets.

        Each map is one target's ``(n, n)`` map; ``1 - prod_i (1 - P_i)``
        assuming independent targets. Not a distribution (it does not sum to 1).
        """
        return fuse(maps)

    # snapshots ----------------------------------------------------------------

    def to_json(self) -> str:
        """Snapshot of the whole state as JSON text; :meth:`from_json` restores it exactly."""
        g, s = self.grid, self.sensor
        doc: dict[str, Any] = {
            "format": SNAPSHOT_FORMAT,
            "grid": {"x_min_m": g.x_min_m, "x_max_m": g.x_max_m, "y_min_m": g.y_min_m,
                     "y_max_m": g.y_max_m, "n": g.n},
            "sensor": {"fov_rad": s.fov_rad, "range_min_m": s.range_min_m,
                       "range_max_m": s.range_max_m, "shape_alpha": s.shape_alpha,
                       "false_alarm_ratio": s.false_alarm_ratio},
            "obstacles": {"circles": self.obstacles.circles.tolist(),
                          "polygons": [p.tolist() for p in self.obstacles.polygons]},
            "target_speed_max_m_s": self.target_speed_max_m_s,
            "p_detect": self.p_detect,
            "p_false": self.p_false,
            "time_s": self.time_s,
            "values": self._flat.tolist(),  # json writes repr(float): exact round trip
        }
        return json.dumps(doc)

    @classmethod
    def from_json(cls, text: str) -> ProbabilityMap:
        """Restore a snapshot from :meth:`to_json`; MapError naming the problem if it is invalid."""
        try:
            doc = json.loads(text)
        except (TypeError, ValueError) as exc:
            raise MapError(f"map snapshot is not valid JSON: {exc}") from None
        if not isinstance(doc, dict) or doc.get("format") != SNAPSHOT_FORMAT:
            raise MapError(f"map snapshot must be a JSON object with format {SNAPSHOT_FORMAT!r}")
        expected = {"format", "grid", "sensor", "obstacles", "target_speed_max_m_s", "p_detect",
                    "p_false", "time_s", "values"}
        if set(doc) != expected:
            raise MapError(
                f"map snapshot keys must be {sorted(expected)}; missing {sorted(expected - set(doc))}, "
                f"unknown {sorted(set(doc) - expected)}"
            )
        try:
            grid = Grid(**doc["grid"])
            sensor = SensorModel(**doc["sensor"])
            obs = doc["obstacles"]
            obstacles = Obstacles(
                circles=np.array(obs["circles"], dtype=float),
                polygons=tuple(np.array(p, dtype=float) for p in obs["polygons"]),
            )
            return cls._restore(grid, sensor, obstacles, doc)
        except EstimatorError as exc:
            raise MapError(f"invalid map snapshot: {exc}") from None
        except (TypeError, KeyError, ValueError) as exc:
            raise MapError(f"invalid map snapshot: {exc!r}") from None

    @classmethod
    def _restore(
        cls, grid: Grid, sensor: SensorModel, obstacles: Obstacles, doc: dict[str, Any]
    ) -> ProbabilityMap:
        values = np.array(doc["values"], dtype=float)
        out = cls(
            grid,
            values,
            sensor=sensor,
            obstacles=obstacles,
            target_speed_max_m_s=doc["target_speed_max_m_s"],
            p_detect=doc["p_detect"],
            p_false=doc["p_false"],
            time_s=doc["time_s"],
        )
        out._flat = values.reshape(-1)  # validated above; keep the stored bits exactly
        return out


def fuse(maps: Sequence[ProbabilityMap | np.ndarray]) -> np.ndarray:
    """Eq. 4.8 on target maps ``(n, n)`` (ProbabilityMap or arrays of one shape): ``(n, n)``."""
    arrays = [m.values if isinstance(m, ProbabilityMap) else np.asarray(m, dtype=float) for m in maps]
    if not arrays:
        raise MapError("fuse needs at least one map")
    shape = arrays[0].shape
    for k, a in enumerate(arrays):
        if a.shape != shape or a.ndim != 2:
            raise MapError(f"map {k} has shape {a.shape}, expected {shape} like map 0")
        if not np.isfinite(a).all() or np.any(a < 0.0) or np.any(a > 1.0):
            raise MapError(f"map {k} must hold probabilities in [0, 1]")
    return 1.0 - np.prod(1.0 - np.stack(arrays), axis=0)


def _check_prior(grid: Grid, free: np.ndarray, prior: np.ndarray) -> np.ndarray:
    arr = float_array(prior, "prior", error=MapError)
    if arr.shape not in (grid.shape, (grid.size,)):
        raise MapError(f"prior must have shape {grid.shape} or ({grid.size},), got {arr.shape}")
    flat = arr.reshape(-1).copy()
    if not np.isfinite(flat).all():
        raise MapError("prior must be finite")
    if np.any(flat < 0.0):
        raise MapError(f"prior must be >= 0, got minimum {flat.min()}")
    on_obstacle = np.flatnonzero((flat > 0.0) & ~free.reshape(-1))
    if on_obstacle.size:
        raise MapError(f"prior has mass on obstacle cell {int(on_obstacle[0])}; obstacle cells must be 0")
    total = float(np.sum(flat))
    if abs(total - 1.0) > _SUM_TOL:
        raise MapError(f"prior must sum to 1 (within {_SUM_TOL}), got {total}")
    return flat / total
