"""The mission file's ``planner.pattern`` block: which search pattern to fly (docs/formats.md#patterns).

One object with a ``kind``:

- ``parallel_track``: ``spacing_m``, ``track_deg`` (compass direction of the
  tracks), ``box_m`` (the region, ``x_min_m .. y_max_m``; default the area) or
  ``polygon_m`` (the region's vertices ``[[x, y], ...]``: tracks cut to it);
- ``creeping_line``: ``spacing_m``, ``creep_deg`` (direction the search
  advances; default along the region's long side from the start's end), ``box_m``
  or ``polygon_m``;
- ``expanding_square``: ``datum_m``, ``spacing_m``, ``first_leg_deg``;
- ``sector``: ``datum_m``, ``radius_m``, ``first_leg_deg``;
- ``auto``: the planner picks kind, region (from the prior), spacing (from
  the camera) and orientation by J.

Every parameter but ``radius_m`` is optional: ``spacing_m`` defaults to the
camera's sweep width, ``datum_m`` to the prior's likeliest cell, directions
to the region's long side (tracks) or north (first legs). ``accel_max_m_s2``
(any kind) bounds the turns' centripetal acceleration ``v^2 / r``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, Strict, field_validator, model_validator

from planner.curves.geometry import polygon_problem

if TYPE_CHECKING:
    from planner.formats.mission import Mission

_Num = Annotated[float, Strict()]
_Coord = Annotated[float, Strict(), Field(ge=-100_000.0, le=100_000.0)]
_Spacing = Annotated[float, Strict(), Field(gt=0, le=10_000)]
_Direction = Annotated[float, Strict(), Field(ge=-360, le=360)]
_Accel = Annotated[float, Strict(), Field(gt=0, le=100)]


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


class PatternBox(_Spec):
    x_min_m: _Coord
    x_max_m: _Coord
    y_min_m: _Coord
    y_max_m: _Coord

    @model_validator(mode="after")
    def _ordered(self) -> PatternBox:
        if self.x_max_m <= self.x_min_m:
            raise ValueError(f"x_max_m must exceed x_min_m, got {self.x_min_m} .. {self.x_max_m}")
        if self.y_max_m <= self.y_min_m:
            raise ValueError(f"y_max_m must exceed y_min_m, got {self.y_min_m} .. {self.y_max_m}")
        return self


class _Tracks(_Spec):
    """A region of tracks: ``box_m`` or ``polygon_m`` (a simple polygon's vertices, either sense), not both."""

    box_m: PatternBox | None = None
    polygon_m: tuple[tuple[_Coord, _Coord], ...] | None = Field(default=None, min_length=3, max_length=1000)

    @field_validator("polygon_m")
    @classmethod
    def _simple(cls, value: tuple[tuple[float, float], ...] | None) -> tuple[tuple[float, float], ...] | None:
        problem = None if value is None else polygon_problem(np.asarray(value, dtype=float))
        if problem is not None:
            raise ValueError(problem)
        return value

    @model_validator(mode="after")
    def _one_region(self) -> _Tracks:
        if self.box_m is not None and self.polygon_m is not None:
            raise ValueError("give box_m or polygon_m, not both")
        return self


class ParallelTrack(_Tracks):
    kind: Literal["parallel_track"]
    spacing_m: _Spacing | None = None
    track_deg: _Direction | None = None
    accel_max_m_s2: _Accel | None = None


class CreepingLine(_Tracks):
    kind: Literal["creeping_line"]
    spacing_m: _Spacing | None = None
    creep_deg: _Direction | None = None
    accel_max_m_s2: _Accel | None = None


class ExpandingSquare(_Spec):
    kind: Literal["expanding_square"]
    datum_m: tuple[_Coord, _Coord] | None = None
    spacing_m: _Spacing | None = None
    first_leg_deg: _Direction = 0.0
    accel_max_m_s2: _Accel | None = None


class Sector(_Spec):
    kind: Literal["sector"]
    datum_m: tuple[_Coord, _Coord] | None = None
    radius_m: _Spacing
    first_leg_deg: _Direction = 0.0
    accel_max_m_s2: _Accel | None = None


class AutoPattern(_Spec):
    kind: Literal["auto"]
    accel_max_m_s2: _Accel | None = None


PatternSpec = Annotated[
    ParallelTrack | CreepingLine | ExpandingSquare | Sector | AutoPattern, Field(discriminator="kind"),
]

PATTERN_KINDS = ("parallel_track", "creeping_line", "expanding_square", "sector", "auto")


def pattern_errors(m: Mission) -> list[tuple[str, str]]:
    """Cross-field problems of ``m.planner.pattern`` as ``(field, reason)`` pairs."""
    spec = m.planner.pattern
    if spec is None:
        return []
    errors: list[tuple[str, str]] = []
    a = m.area
    where = "planner.pattern"
    if m.free_duration is not None:
        errors.append((where, "a pattern plan needs a fixed duration_s, not a free duration"))
    if m.planner.objective != "detection" and spec.kind == "auto":
        errors.append((f"{where}.kind", "'auto' chooses by J: it needs planner.objective 'detection'"))
    if m.target is None and (spec.kind == "auto" or getattr(spec, "datum_m", 0) is None):
        errors.append((f"{where}.datum_m" if spec.kind != "auto" else f"{where}.kind",
                       "needs a target (the prior) to choose from, or give it explicitly"))
    datum = getattr(spec, "datum_m", None)
    if datum is not None and not a.contains(datum):
        errors.append((f"{where}.datum_m", f"{list(datum)} is outside the area "
                       f"x {a.x_min_m}..{a.x_max_m}, y {a.y_min_m}..{a.y_max_m}"))
    region = getattr(spec, "box_m", None)
    if region is not None and not (a.x_min_m <= region.x_min_m and region.x_max_m <= a.x_max_m
                                   and a.y_min_m <= region.y_min_m and region.y_max_m <= a.y_max_m):
        errors.append((f"{where}.box_m", f"x {region.x_min_m}..{region.x_max_m}, y {region.y_min_m}..{region.y_max_m} "
                       f"is not inside the area x {a.x_min_m}..{a.x_max_m}, y {a.y_min_m}..{a.y_max_m}"))
    vertices: tuple[tuple[float, float], ...] = getattr(spec, "polygon_m", None) or ()
    outside = [k for k, v in enumerate(vertices) if not a.contains(v)]
    if outside:
        k = outside[0]
        errors.append((f"{where}.polygon_m[{k}]", f"{list(vertices[k])} is outside the area "
                       f"x {a.x_min_m}..{a.x_max_m}, y {a.y_min_m}..{a.y_max_m}"))
    return errors
