"""Team plan files (docs/formats.md#team-plan-file): one plan per vehicle and the team's separation certificate.

``{"kind": "team", "version": 1, ...}``: ``vehicles`` lists every vehicle's name and its plan (a plan
file v1 or v2, certified on its own); ``certificate.pairs`` the certified minimum distance of every
pair of vehicles (:mod:`planner.curves.separation`); ``objective`` the team's J (every camera
misses). ``feasible`` is true only when every vehicle's plan and every pair hold. A team plan file of
a newer version than :data:`TEAM_PLAN_VERSION` is refused naming both versions.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from planner.errors import PlanFileError
from planner.formats.planfile import PlanFile, describe_validation_error, read_plan_json

TEAM_PLAN_VERSION = 1


class PairCertificate(BaseModel):
    """Two vehicles' certified minimum distance: a lower bound for every instant, and the distance at ``at_time_s``."""

    model_config = ConfigDict(extra="forbid")

    first: str
    second: str
    min_separation_lower_bound_m: float
    min_separation_sampled_m: float
    at_time_s: float
    holds: bool


class TeamCertificate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    method: str = ("Bernstein squared distance on the union of segment breaks, common degree, "
                   "control-point minimum after de Casteljau subdivision")
    separation_m: float = Field(gt=0)
    pairs: list[PairCertificate]
    violations: list[str] = Field(default_factory=list)


class TeamVehiclePlan(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str = Field(min_length=1)
    plan: PlanFile


class TeamSolverReport(BaseModel):
    model_config = ConfigDict(extra="allow")

    status: str
    time_s: float = 0.0
    rounds: int = 0
    accepted: int = 0
    notes: list[str] = Field(default_factory=list)


class TeamPlanFile(BaseModel):
    """A team plan: every vehicle's plan, the team's J and the separation certificate."""

    model_config = ConfigDict(extra="forbid")

    kind: Literal["team"] = "team"
    version: int = TEAM_PLAN_VERSION
    mission: str
    duration_s: float = Field(gt=0)
    objective: float | None = None
    feasible: bool
    vehicles: list[TeamVehiclePlan] = Field(min_length=1)
    certificate: TeamCertificate
    solver: TeamSolverReport
    message: str = ""

    @model_validator(mode="before")
    @classmethod
    def _known_version(cls, data: Any) -> Any:
        version = data.get("version") if isinstance(data, dict) else None
        if isinstance(version, int) and not isinstance(version, bool) and version > TEAM_PLAN_VERSION:
            raise ValueError(f"team plan file version {version} is newer than this reader knows "
                             f"(version {TEAM_PLAN_VERSION}); upgrade the ground station")
        return data

    @model_validator(mode="after")
    def _consistent(self) -> TeamPlanFile:
        names = [v.name for v in self.vehicles]
        if len(set(names)) != len(names):
            raise ValueError(f"vehicle names must be unique, got {names}")
        for v in self.vehicles:
            if abs(v.plan.duration_s - self.duration_s) > 1e-6 * max(1.0, self.duration_s):
                raise ValueError(f"vehicle {v.name!r} plan lasts {v.plan.duration_s} s, not duration_s {self.duration_s} s")
        for p in self.certificate.pairs:
            if p.first not in names or p.second not in names:
                raise ValueError(f"certificate pair ({p.first!r}, {p.second!r}) names a vehicle not in the team {names}")
        every = len(self.vehicles) * (len(self.vehicles) - 1) // 2
        if len(self.certificate.pairs) != every:
            raise ValueError(f"{len(self.vehicles)} vehicles need {every} certificate pairs, got {len(self.certificate.pairs)}")
        holds = all(v.plan.feasible for v in self.vehicles) and all(p.holds for p in self.certificate.pairs)
        if self.feasible and not holds:
            raise ValueError("feasible is true, but a vehicle's plan or a pair's separation does not hold")
        return self

    def plan_of(self, name: str) -> PlanFile:
        for v in self.vehicles:
            if v.name == name:
                return v.plan
        raise KeyError(f"no vehicle {name!r} in the team plan; it has {[v.name for v in self.vehicles]}")


def is_team_plan(data: Any) -> bool:
    """True for the parsed JSON of a team plan file (``"kind": "team"``)."""
    return isinstance(data, dict) and data.get("kind") == "team"


def load_team_plan(path: str | Path) -> TeamPlanFile:
    """Read and validate a team plan file; :class:`PlanFileError` names the file, the field and the reason."""
    data = read_plan_json(path)
    if not is_team_plan(data):
        raise PlanFileError(f"{path}: not a team plan file (no \"kind\": \"team\"); read it as a plan file")
    try:
        return TeamPlanFile.model_validate(data)
    except ValidationError as exc:
        raise PlanFileError(f"{path}: {describe_validation_error(exc)}") from None


def team_plan_to_dict(plan: TeamPlanFile) -> dict[str, Any]:
    return plan.model_dump(mode="json", exclude_none=True)


def save_team_plan(plan: TeamPlanFile, path: str | Path) -> None:
    """Write atomically, so a crash never leaves half a team plan file."""
    target = Path(path)
    tmp = target.with_suffix(target.suffix + ".tmp")
    tmp.write_text(json.dumps(team_plan_to_dict(plan), indent=2) + "\n")
    tmp.replace(target)
