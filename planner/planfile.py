"""Plan file v1 (DESIGN.md): the planner's output, read back by the link and the service."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from planner.certify import accel_max
from planner.trajectory import Trajectory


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


class PlanFile(BaseModel):
    """Plan file v1. ``control_points_m`` has ``degree + 1`` rows of ``[x, y]`` metres."""

    model_config = ConfigDict(extra="forbid")

    version: Literal[1] = 1
    mission: str
    degree: int = Field(ge=1)
    duration_s: float = Field(gt=0)
    control_points_m: list[tuple[float, float]]
    objective: float | None = None
    objective_kind: str = "detection"
    feasible: bool
    certificate: Certificate
    solver: SolverReport
    message: str = ""

    @field_validator("control_points_m")
    @classmethod
    def _finite(cls, value: list[tuple[float, float]]) -> list[tuple[float, float]]:
        for row, pt in enumerate(value):
            if not all(math.isfinite(c) for c in pt):
                raise ValueError(f"control_points_m[{row}] must be finite, got {list(pt)}")
        return value

    @model_validator(mode="after")
    def _rows_match_degree(self) -> PlanFile:
        if len(self.control_points_m) != self.degree + 1:
            raise ValueError(
                f"degree {self.degree} plan needs {self.degree + 1} control points, "
                f"got {len(self.control_points_m)}"
            )
        if self.certificate.accel_max_m_s2 is None:
            # plan files from before the acceleration bound: the same rigorous bound, from the curve
            bound = accel_max(np.asarray(self.control_points_m, dtype=float), self.duration_s)
            self.certificate = self.certificate.model_copy(update={"accel_max_m_s2": bound})
        return self

    def trajectory(self) -> Trajectory:
        return Trajectory(self.control_points_m, self.duration_s)

    def remainder(self, t_s: float) -> PlanFile:
        """The plan from plan time ``t_s`` to its end (to resume a held flight).

        Its certificate is this plan's: the bounds of a curve hold on every sub-interval
        (speed, turn rate and acceleration no larger, speed and clearance no smaller).
        """
        tail = self.trajectory().tail(t_s)
        cert = self.certificate.model_copy(
            update={"method": f"{self.certificate.method}; restricted to plan time {t_s:.3f} s onwards"})
        return self.model_copy(update={
            "duration_s": tail.duration_s, "control_points_m": [tuple(map(float, p)) for p in tail.cpts],
            "certificate": cert, "objective": None,
            "message": f"the rest of plan '{self.mission}' from {t_s:.3f} s of {self.duration_s:.3f} s",
        })


def load_plan(path: str | Path) -> PlanFile:
    """Read and validate a plan file; raises ``pydantic.ValidationError`` or ``OSError``."""
    return PlanFile.model_validate(json.loads(Path(path).read_text()))


def save_plan(plan: PlanFile, path: str | Path) -> None:
    """Write atomically, so a crash never leaves half a plan file."""
    target = Path(path)
    tmp = target.with_suffix(target.suffix + ".tmp")
    tmp.write_text(json.dumps(plan_to_dict(plan), indent=2) + "\n")
    tmp.replace(target)


def plan_to_dict(plan: PlanFile) -> dict[str, Any]:
    return plan.model_dump(mode="json", exclude_none=True)
