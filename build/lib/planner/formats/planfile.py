"""Plan files: the planner's output, read back by the link and the service.

Version 1 holds one Bernstein curve (``degree``, ``control_points_m``);
version 2 a composite plan: ``segments``, each ``{degree, duration_s,
control_points_m}``, flown one after the other and joined C2. Both are read;
the planner writes v1 for a single segment and v2 otherwise.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from planner.curves.certify import accel_max
from planner.curves.trajectory import CompositeTrajectory, Trajectory
from planner.errors import PlanFileError


class Certificate(BaseModel):
    """Bounds valid for every t in [0, duration_s], from control-point hulls."""

    model_config = ConfigDict(extra="forbid")

    method: str = "convex-hull"
    speed_max_m_s: float
    speed_min_m_s: float
    turn_rate_max_deg_s: float | None = None
    clearance_min_m: float | None = None
    in_area: bool | None = None
    accel_max_m_s2: float | None = Field(
        default=None, ge=0,
        description="bound of the horizontal acceleration |C''(t)|, m/s^2; filled from the control "
                    "points when a plan file written before it was added is read",
    )
    violations: list[str] = Field(default_factory=list)


class SolverReport(BaseModel):
    model_config = ConfigDict(extra="allow")

    status: str
    iterations: int = 0
    evaluations: int = 0
    time_s: float = 0.0
    method: str | None = None
    initial_guess: str | None = None
    message: str | None = None
    notes: list[str] | None = None


def _finite_rows(value: list[tuple[float, float]], name: str) -> list[tuple[float, float]]:
    for row, pt in enumerate(value):
        if not all(math.isfinite(c) for c in pt):
            raise ValueError(f"{name}[{row}] must be finite, got {list(pt)}")
    return value


class PlanSegment(BaseModel):
    """One segment of a v2 plan: ``control_points_m`` has ``degree + 1`` rows, flown for ``duration_s``."""

    model_config = ConfigDict(extra="forbid")

    degree: int = Field(ge=1)
    duration_s: float = Field(gt=0)
    control_points_m: list[tuple[float, float]]

    @model_validator(mode="after")
    def _rows(self) -> PlanSegment:
        _finite_rows(self.control_points_m, "control_points_m")
        if len(self.control_points_m) != self.degree + 1:
            raise ValueError(f"degree {self.degree} segment needs {self.degree + 1} control points, "
                             f"got {len(self.control_points_m)}")
        return self


class PlanFile(BaseModel):
    """Plan file v1 (``degree`` and ``control_points_m``) or v2 (``segments``)."""

    model_config = ConfigDict(extra="forbid")

    version: Literal[1, 2] = 1
    mission: str
    degree: int | None = Field(default=None, ge=1)
    duration_s: float = Field(gt=0)
    control_points_m: list[tuple[float, float]] | None = None
    segments: list[PlanSegment] | None = None
    objective: float | None = None
    objective_kind: str = "detection"
    feasible: bool
    certificate: Certificate
    solver: SolverReport
    message: str = ""

    @field_validator("control_points_m")
    @classmethod
    def _finite(cls, value: list[tuple[float, float]] | None) -> list[tuple[float, float]] | None:
        return None if value is None else _finite_rows(value, "control_points_m")

    @model_validator(mode="after")
    def _rows_match_degree(self) -> PlanFile:
        if self.version == 1:
            if self.segments is not None:
                raise ValueError("segments needs plan file version 2 (version 1 holds one curve)")
            if self.degree is None or self.control_points_m is None:
                raise ValueError("a version 1 plan needs degree and control_points_m")
            if len(self.control_points_m) != self.degree + 1:
                raise ValueError(
                    f"degree {self.degree} plan needs {self.degree + 1} control points, "
                    f"got {len(self.control_points_m)}"
                )
        else:
            if self.degree is not None or self.control_points_m is not None:
                raise ValueError("a version 2 plan lists its curves in segments (no degree or control_points_m)")
            if not self.segments:
                raise ValueError("a version 2 plan needs at least one segment")
            total = sum(s.duration_s for s in self.segments)
            if abs(total - self.duration_s) > 1e-6 * max(1.0, self.duration_s):
                raise ValueError(f"segment durations sum to {total} s, not duration_s {self.duration_s} s")
        if self.certificate.accel_max_m_s2 is None:
            # plan files from before the acceleration bound: the same rigorous bound, from the curve
            bound = max(accel_max(np.asarray(c, dtype=float), t) for c, t in self.pieces())
            self.certificate = self.certificate.model_copy(update={"accel_max_m_s2": bound})
        return self

    def pieces(self) -> list[tuple[np.ndarray, float]]:
        """``(control points (n + 1, 2), duration_s)`` of every curve, in flight order (one for v1)."""
        if self.segments is None:
            return [(np.asarray(self._single()[1], dtype=float), self.duration_s)]
        return [(np.asarray(s.control_points_m, dtype=float), s.duration_s) for s in self.segments]

    @property
    def max_degree(self) -> int:
        return self._single()[0] if self.segments is None else max(s.degree for s in self.segments)

    def _single(self) -> tuple[int, list[tuple[float, float]]]:
        """Degree and control points of a v1 plan (its validator requires both)."""
        if self.degree is None or self.control_points_m is None:
            raise PlanFileError("a version 1 plan needs degree and control_points_m")
        return self.degree, self.control_points_m

    def all_control_points(self) -> np.ndarray:
        """Every control point ``(p, 2)``, segments one after the other (for drawing)."""
        return np.concatenate([c for c, _ in self.pieces()])

    def trajectory(self) -> Trajectory | CompositeTrajectory:
        """The curve to fly: a :class:`Trajectory` (v1) or a :class:`CompositeTrajectory` (v2)."""
        if self.segments is None:
            return Trajectory(np.asarray(self._single()[1], dtype=float), self.duration_s)
        return CompositeTrajectory.from_pieces(self.pieces())

    def remainder(self, t_s: float) -> PlanFile:
        """The plan from plan time ``t_s`` to its end (to resume a held flight).

        Its certificate is this plan's: the bounds of a curve hold on every sub-interval
        (speed, turn rate and acceleration no larger, speed and clearance no smaller).
        """
        tail = self.trajectory().tail(t_s)
        cert = self.certificate.model_copy(
            update={"method": f"{self.certificate.method}; restricted to plan time {t_s:.3f} s onwards"})
        update: dict[str, Any] = {
            "duration_s": tail.duration_s, "certificate": cert, "objective": None,
            "message": f"the rest of plan '{self.mission}' from {t_s:.3f} s of {self.duration_s:.3f} s",
        }
        if isinstance(tail, CompositeTrajectory):
            update["segments"] = [segment_of(s.cpts, s.duration_s) for s in tail.segments]
        else:
            update["control_points_m"] = [(float(x), float(y)) for x, y in tail.cpts]
        return self.model_copy(update=update)


def segment_of(cpts: np.ndarray, duration_s: float) -> PlanSegment:
    """A v2 plan segment from control points ``(n + 1, 2)`` and a duration."""
    pts = np.asarray(cpts, dtype=float)
    return PlanSegment(degree=len(pts) - 1, duration_s=float(duration_s),
                       control_points_m=[(float(x), float(y)) for x, y in pts])


def read_plan_json(path: str | Path) -> Any:
    """The parsed JSON of plan file ``path`` (one vehicle's or a team's); :class:`PlanFileError`
    names the file when it cannot be read or is not JSON."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise PlanFileError(f"cannot read {path}: {exc.strerror}") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise PlanFileError(f"{path}: not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None


def load_plan(path: str | Path) -> PlanFile:
    """Read and validate a plan file.

    Raises :class:`~planner.errors.PlanFileError` naming the file, and the field and the
    reason, for a file that cannot be read, is not JSON, or is not a valid plan.
    """
    data = read_plan_json(path)
    if isinstance(data, dict) and data.get("kind") == "team":
        count = len(data["vehicles"]) if isinstance(data.get("vehicles"), list) else "several"
        raise PlanFileError(f"{path}: a team plan file ({count} vehicles), not one vehicle's plan; "
                            "read it as a team plan (planner.load_team_plan)")
    try:
        return PlanFile.model_validate(data)
    except ValidationError as exc:
        raise PlanFileError(f"{path}: {describe_validation_error(exc)}") from None


def describe_validation_error(exc: ValidationError) -> str:
    """The first problem of a plan's validation, as ``field: reason``."""
    err = exc.errors()[0]
    loc = ".".join(str(part) for part in err["loc"])
    msg = str(err["msg"]).removeprefix("Value error, ")
    more = f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
    return f"{loc}: {msg}{more}" if loc else f"{msg}{more}"


def save_plan(plan: PlanFile, path: str | Path) -> None:
    """Write atomically, so a crash never leaves half a plan file."""
    target = Path(path)
    tmp = target.with_suffix(target.suffix + ".tmp")
    tmp.write_text(json.dumps(plan_to_dict(plan), indent=2) + "\n")
    tmp.replace(target)


def plan_to_dict(plan: PlanFile) -> dict[str, Any]:
    return plan.model_dump(mode="json", exclude_none=True)
