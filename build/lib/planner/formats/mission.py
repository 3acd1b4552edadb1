"""Mission file v1, v2 and v3 (docs/formats.md#mission-file-v1): the validated input of the planner.

Version 2 adds polygon areas with holes, concave no-fly zones and the vehicle's endurance;
version 3 a search team (``team``: vehicles with their own start, goal, limits and camera, and a
separation distance). A file without ``version`` is version 1, and a version newer than
``MISSION_VERSION`` is refused.

Every length is metres, headings are compass degrees (clockwise from north) in
the file; :meth:`Mission.start_psi_rad` converts to the internal psi. Unknown
keys, NaN and infinities are rejected; cross-field checks (start inside an
obstacle, goal outside the area, ...) raise with the field path in the message.

Numbers are strict: a boolean or a string is never read as a number (an int is
accepted where a float is expected), and every number has a sane magnitude
(``COORD_MAX_M``, ``DURATION_MAX_S``, the planner option bounds below).
"""

from __future__ import annotations

import json
import math
from functools import lru_cache
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Strict,
    Tag,
    ValidationError,
    field_validator,
    model_validator,
)

from planner.curves import geometry, psi_from_compass
from planner.errors import PlannerError
from planner.formats.pattern_spec import PatternSpec, pattern_errors

VEHICLE_PRESETS: dict[str, dict[str, float]] = {
    # thesis table 5.1
    "dji-matrice-100": {"v_min_m_s": 0.0, "v_max_m_s": 17.0, "turn_rate_max_deg_s": 150.0},
    "dji-matrice-300": {"v_min_m_s": 0.0, "v_max_m_s": 23.0, "turn_rate_max_deg_s": 100.0},
}


class MissionError(PlannerError):
    """A mission file that cannot be accepted; ``errors`` lists ``(field, reason)`` pairs."""

    def __init__(self, errors: list[tuple[str, str]]) -> None:
        self.errors = errors
        super().__init__("; ".join(f"{field}: {reason}" for field, reason in errors))


MISSION_VERSION = 3  # the newest mission file version this reader knows (docs/formats.md)
COORD_MAX_M = 100_000.0  # local frame: |x|, |y| within 100 km of the origin
LENGTH_MAX_M = 2 * COORD_MAX_M
DURATION_MAX_S = 3 * 3600.0  # longer than any multicopter battery
SPEED_MAX_M_S = 200.0
EVALUATIONS_MAX = 1_000_000  # SLSQP's iteration count is a Fortran int32: stay far below 2**31
TIME_BUDGET_MAX_S = 3600.0
SEGMENTS_MAX = 400  # planner.segments: a 40-minute flight at 25 m/s in 150 m segments
SEGMENTS_JOINT_MAX = 16  # above this many segments a plan is optimised a window at a time (detection only)
GRID_VALUES_MAX = 401**2  # grid_points <= 401
TEAM_MAX = 8  # vehicles in one team

Num = Annotated[float, Strict()]  # a JSON number: int or float, never a boolean or a string
Int = Annotated[int, Strict()]
Coord = Annotated[float, Strict(), Field(ge=-COORD_MAX_M, le=COORD_MAX_M)]
Length = Annotated[float, Strict(), Field(gt=0, le=LENGTH_MAX_M)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


Point = tuple[Coord, Coord]


class Origin(_Strict):
    lat_deg: Num = Field(ge=-90, le=90)
    lon_deg: Num = Field(ge=-180, le=180)
    alt_m: Num = Field(default=0.0, ge=-1000, le=10_000)


class Frame(_Strict):
    origin: Origin | None = None


class Area(_Strict):
    x_min_m: Coord
    x_max_m: Coord
    y_min_m: Coord
    y_max_m: Coord

    @model_validator(mode="after")
    def _ordered(self) -> Area:
        if self.x_max_m <= self.x_min_m:
            raise ValueError(f"x_max_m must exceed x_min_m, got {self.x_min_m} .. {self.x_max_m}")
        if self.y_max_m <= self.y_min_m:
            raise ValueError(f"y_max_m must exceed y_min_m, got {self.y_min_m} .. {self.y_max_m}")
        return self

    def contains(self, p: Point) -> bool:
        return self.x_min_m <= p[0] <= self.x_max_m and self.y_min_m <= p[1] <= self.y_max_m

    @property
    def kind(self) -> Literal["rectangle"]:
        """The area's shape, as :attr:`PolygonArea.kind` (the file has no ``kind`` for a rectangle)."""
        return "rectangle"

    def outside(self) -> tuple[np.ndarray, ...]:
        """A rectangle is its own bounding box: nothing of the box lies outside it."""
        return ()


Ring = Annotated[list[Point], Field(min_length=3, max_length=5000)]


class PolygonArea(_Strict):
    """A search area drawn as a polygon (concave allowed) with optional holes (mission file v2).

    The planner's grid covers its bounding box (``x_min_m`` .. ``y_max_m``); the cells outside
    the polygon or in a hole get no prior mass, and the curve is kept inside the polygon.
    """

    kind: Literal["polygon"]
    vertices_m: Ring
    holes_m: list[Ring] = Field(default_factory=list, max_length=1000)

    @model_validator(mode="after")
    def _valid(self) -> PolygonArea:
        problem = geometry.polygon_problem(np.asarray(self.vertices_m, dtype=float), self._holes())
        if problem is not None:
            raise ValueError(problem)
        return self

    def _holes(self) -> tuple[np.ndarray, ...]:
        return tuple(np.asarray(h, dtype=float) for h in self.holes_m)

    @property
    def x_min_m(self) -> float:
        return min(v[0] for v in self.vertices_m)

    @property
    def x_max_m(self) -> float:
        return max(v[0] for v in self.vertices_m)

    @property
    def y_min_m(self) -> float:
        return min(v[1] for v in self.vertices_m)

    @property
    def y_max_m(self) -> float:
        return max(v[1] for v in self.vertices_m)

    def contains(self, p: Point) -> bool:
        """True when ``p`` is in the polygon, its boundary included, and in no hole's interior."""
        return bool(geometry.covers_points(self.vertices_m, self.holes_m, np.asarray([p], dtype=float))[0])

    def contains_points(self, xy: np.ndarray, *, tol_m: float = 0.0) -> np.ndarray:
        """Bool ``(m,)``: which points ``(m, 2)`` are in the area (boundary included) or within ``tol_m``."""
        return geometry.covers_points(self.vertices_m, self.holes_m, np.asarray(xy, dtype=float), tol_m=tol_m)

    def outside(self) -> tuple[np.ndarray, ...]:
        """Convex parts of the bounding box that are not the area (its holes included)."""
        return _outside_parts(_ring_key(self.vertices_m), tuple(_ring_key(h) for h in self.holes_m))


def _area_tag(value: Any) -> str:
    if isinstance(value, dict):
        return "polygon" if "kind" in value or "vertices_m" in value else "rectangle"
    return "polygon" if isinstance(value, PolygonArea) else "rectangle"


AreaShape = Annotated[
    Annotated[Area, Tag("rectangle")] | Annotated[PolygonArea, Tag("polygon")],
    Discriminator(_area_tag),
]


def _ring_key(ring: list[Point]) -> tuple[tuple[float, float], ...]:
    return tuple((float(x), float(y)) for x, y in ring)


@lru_cache(maxsize=256)
def _outside_parts(shell: tuple[tuple[float, float], ...],
                   holes: tuple[tuple[tuple[float, float], ...], ...]) -> tuple[np.ndarray, ...]:
    return _frozen(geometry.outside_parts(np.asarray(shell), tuple(np.asarray(h) for h in holes)))


@lru_cache(maxsize=1024)
def _polygon_parts(vertices: tuple[tuple[float, float], ...]) -> tuple[np.ndarray, ...]:
    return _frozen(geometry.convex_parts(np.asarray(vertices)))


def _frozen(parts: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
    for part in parts:
        part.setflags(write=False)
    return parts


class CircleObstacle(_Strict):
    kind: Literal["circle"]
    center_m: Point
    radius_m: Length


class PolygonObstacle(_Strict):
    kind: Literal["polygon"]
    vertices_m: list[Point] = Field(min_length=3, max_length=1000)

    @field_validator("vertices_m")
    @classmethod
    def _simple(cls, value: list[Point]) -> list[Point]:
        pts = np.asarray(value, dtype=float)
        problem = geometry.polygon_problem(pts)
        if problem is not None:
            raise ValueError(problem)
        try:  # a convex zone keeps the strict check (collinear or repeated vertices named)
            return [tuple(v) for v in geometry.convex_ccw(pts)]
        except ValueError as exc:
            if "convex" not in str(exc):
                raise
        area2 = float(np.sum(pts[:, 0] * np.roll(pts[:, 1], -1) - np.roll(pts[:, 0], -1) * pts[:, 1]))
        return [tuple(v) for v in (pts if area2 > 0 else pts[::-1])]

    @property
    def convex(self) -> bool:
        return len(self.parts()) == 1

    def parts(self) -> tuple[np.ndarray, ...]:
        """Convex counter-clockwise parts ``(v, 2)`` whose union is the zone (one when it is convex)."""
        return _polygon_parts(_ring_key(self.vertices_m))


Obstacle = Annotated[CircleObstacle | PolygonObstacle, Field(discriminator="kind")]


class _Endurance(_Strict):
    """How long the vehicle can fly (mission file v2): ``endurance_s`` of battery, ``reserve_s`` of it kept."""

    endurance_s: Num | None = Field(default=None, gt=0, le=DURATION_MAX_S)
    reserve_s: Num = Field(default=0.0, ge=0, le=DURATION_MAX_S)

    @model_validator(mode="after")
    def _reserve_below(self) -> _Endurance:
        if self.endurance_s is None and self.reserve_s:
            raise ValueError(f"reserve_s ({self.reserve_s:g}) needs endurance_s")
        if self.endurance_s is not None and self.reserve_s >= self.endurance_s:
            raise ValueError(f"reserve_s ({self.reserve_s:g}) must be below endurance_s ({self.endurance_s:g})")
        return self


class VehiclePreset(_Endurance):
    preset: Literal["dji-matrice-100", "dji-matrice-300"]


class VehicleLimits(_Endurance):
    v_min_m_s: Num = Field(ge=0, le=SPEED_MAX_M_S)
    v_max_m_s: Num = Field(gt=0, le=SPEED_MAX_M_S)
    turn_rate_max_deg_s: Num = Field(gt=0, le=3600)

    @model_validator(mode="after")
    def _ordered(self) -> VehicleLimits:
        if self.v_max_m_s <= self.v_min_m_s:
            raise ValueError(
                f"v_max_m_s ({self.v_max_m_s}) must exceed v_min_m_s ({self.v_min_m_s})"
            )
        return self


class Sensor(_Strict):
    fov_deg: Num = Field(default=120.0, gt=0, le=360)
    range_min_m: Num = Field(default=0.0, ge=0, le=LENGTH_MAX_M)
    range_max_m: Num = Field(default=20.0, gt=0, le=LENGTH_MAX_M)
    shape_alpha: Num = Field(default=3.0, ge=1, le=1000)
    false_alarm_ratio: Num = Field(default=0.1, ge=0, le=1)

    @model_validator(mode="after")
    def _ordered(self) -> Sensor:
        if self.range_max_m <= self.range_min_m:
            raise ValueError(
                f"range_max_m ({self.range_max_m}) must exceed range_min_m ({self.range_min_m})"
            )
        return self


class KnownTarget(_Strict):
    kind: Literal["known"]
    position_m: Point


class BetaTarget(_Strict):
    kind: Literal["beta"]
    center_m: Point
    extent_m: tuple[Length, Length]
    alpha: Num = Field(ge=1, le=1000)


class BetaAreaTarget(_Strict):
    kind: Literal["beta_area"]
    mode_m: Point
    alpha: tuple[Annotated[float, Strict(), Field(gt=1, le=1000)], Annotated[float, Strict(), Field(gt=1, le=1000)]]


class UnknownTarget(_Strict):
    kind: Literal["unknown"]
    speed_max_m_s: Num = Field(gt=0, le=SPEED_MAX_M_S)


class GridTarget(_Strict):
    """A prior on the planner's grid: ``grid_points ** 2`` weights, row-major as a flat
    list, or as ``grid_points`` rows of ``grid_points`` numbers (flattened here)."""

    kind: Literal["grid"]
    values: list[Annotated[float, Strict(), Field(ge=0, le=1e12)]] = Field(max_length=GRID_VALUES_MAX)

    @field_validator("values", mode="before")
    @classmethod
    def _flatten_rows(cls, value: Any) -> Any:
        if not isinstance(value, list) or not any(isinstance(row, list) for row in value):
            return value
        lengths = [len(row) if isinstance(row, list) else None for row in value]
        if any(n != len(value) for n in lengths):
            shown = ", ".join("a number" if n is None else str(n) for n in lengths[:8])
            more = ", ..." if len(lengths) > 8 else ""
            raise ValueError(
                "must be a flat list of grid_points**2 numbers, or grid_points rows of grid_points "
                f"numbers each; got {len(value)} rows of lengths {shown}{more}"
            )
        return [v for row in value for v in row]


Target = Annotated[
    KnownTarget | BetaTarget | BetaAreaTarget | UnknownTarget | GridTarget,
    Field(discriminator="kind"),
]


class Start(_Strict):
    position_m: Point
    heading_deg: Num | None = Field(default=None, ge=-360, le=360)


class Goal(_Strict):
    position_m: Point


class FreeDuration(_Strict):
    free: Literal[True]
    min_s: Num = Field(gt=0, le=DURATION_MAX_S)
    max_s: Num = Field(gt=0, le=DURATION_MAX_S)
    weight: Num = Field(default=0.01, ge=0, le=1000)

    @model_validator(mode="after")
    def _ordered(self) -> FreeDuration:
        if self.max_s <= self.min_s:
            raise ValueError(f"max_s ({self.max_s}) must exceed min_s ({self.min_s})")
        return self


class PlannerOptions(_Strict):
    degree: Int | Literal["auto"] = 4
    elevation_degree: Int = Field(default=40, ge=0, le=200)
    grid_points: Int = Field(default=41, ge=3, le=401)
    time_samples: Int = Field(default=41, ge=3, le=2001)
    initial_guess: Literal["straight", "detection_first", "graph"] = "detection_first"
    objective: Literal["detection", "length", "none"] = "detection"
    keep_in_area: Annotated[bool, Strict()] = True
    max_evaluations: Int = Field(default=4000, ge=10, le=EVALUATIONS_MAX)
    time_budget_s: Num = Field(default=20.0, gt=0, le=TIME_BUDGET_MAX_S)
    segments: Int | Literal["auto"] = Field(
        default=1,
        description="Bernstein segments joined C2 (position, velocity, acceleration); 'auto' picks "
                    "the count from the duration and the prior",
    )
    pattern: PatternSpec | None = Field(
        default=None,
        description="fly a certified search pattern instead of optimising (planner.formats.pattern_spec)",
    )

    @field_validator("segments")
    @classmethod
    def _segments_range(cls, value: int | str) -> int | str:
        if isinstance(value, int) and not 1 <= value <= SEGMENTS_MAX:
            raise ValueError(f"segments must be between 1 and {SEGMENTS_MAX} or 'auto', got {value}")
        return value

    @field_validator("degree")
    @classmethod
    def _degree_range(cls, value: int | str) -> int | str:
        if isinstance(value, int) and not 1 <= value <= 30:
            raise ValueError(f"degree must be between 1 and 30 or 'auto', got {value}")
        return value


def _vehicle_tag(value: Any) -> str:
    if isinstance(value, dict):
        return "preset" if "preset" in value else "limits"
    return "preset" if isinstance(value, VehiclePreset) else "limits"


def _duration_tag(value: Any) -> str:
    return "free" if isinstance(value, dict | FreeDuration) else "fixed"


Vehicle = Annotated[
    Annotated[VehiclePreset, Tag("preset")] | Annotated[VehicleLimits, Tag("limits")],
    Discriminator(_vehicle_tag),
]
Duration = Annotated[
    Annotated[Annotated[float, Strict(), Field(gt=0, le=DURATION_MAX_S)], Tag("fixed")]
    | Annotated[FreeDuration, Tag("free")],
    Discriminator(_duration_tag),
]


class TeamVehicle(_Strict):
    """One vehicle of a team (mission file v3): its own start and goal; limits and camera default to the mission's."""

    name: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")
    start: Start
    goal: Goal | None = None
    vehicle: Vehicle | None = None
    sensor: Sensor | None = None


class Team(_Strict):
    """A search team: ``vehicles`` planned jointly, never closer than ``separation_m`` at any instant."""

    separation_m: Num = Field(gt=0, le=10_000)
    vehicles: list[TeamVehicle] = Field(min_length=1, max_length=TEAM_MAX)


class Mission(_Strict):
    """A validated search mission (mission file v1)."""

    version: Int = Field(default=1, ge=1)
    name: str = Field(min_length=1, max_length=200)
    frame: Frame | None = None
    area: AreaShape
    flight_altitude_m: Num = Field(default=20.0, gt=0, le=10_000)
    obstacles: list[Obstacle] = Field(default_factory=list, max_length=1000)
    safety_distance_m: Num = Field(default=1.0, ge=0, le=10_000)
    vehicle: Vehicle = VehiclePreset(preset="dji-matrice-100")
    sensor: Sensor = Sensor()
    target: Target | None = None
    start: Start
    goal: Goal | None = None
    duration_s: Duration
    planner: PlannerOptions = PlannerOptions()
    team: Team | None = None

    @model_validator(mode="before")
    @classmethod
    def _known_version(cls, data: Any) -> Any:
        version = data.get("version") if isinstance(data, dict) else None
        if isinstance(version, int) and not isinstance(version, bool) and version > MISSION_VERSION:
            raise MissionError([("version", f"mission file version {version} is newer than this reader "
                                 f"knows (version {MISSION_VERSION}); upgrade the ground station")])
        return _first_vehicle_defaults(data)

    @model_validator(mode="after")
    def _consistent(self) -> Mission:
        errors = _cross_field_errors(self)
        if errors:
            raise MissionError(errors)
        return self

    # Derived quantities --------------------------------------------------------------

    @property
    def team_size(self) -> int:
        """How many vehicles fly the mission (1 without a team)."""
        return 1 if self.team is None else len(self.team.vehicles)

    def member(self, index: int) -> Mission:
        """The single-vehicle mission of team vehicle ``index``: its start, goal, limits and camera, no team.

        Raises :class:`MissionError` with the member's fields under ``team.vehicles.<index>``.
        """
        if self.team is None:
            if index != 0:
                raise IndexError(f"a mission without a team has one vehicle (index 0), got {index}")
            return self
        v = self.team.vehicles[index]
        data = self.model_dump(mode="python", exclude={"team", "start", "goal"}, exclude_none=True)
        data.update(start=v.start.model_dump(exclude_none=True),
                    vehicle=(v.vehicle or self.vehicle).model_dump(exclude_none=True),
                    sensor=(v.sensor or self.sensor).model_dump())
        if v.goal is not None:
            data["goal"] = v.goal.model_dump()
        try:
            return Mission.model_validate(data)
        except ValidationError as exc:
            raise MissionError(_member_fields(_flatten(exc), index)) from None
        except MissionError as exc:
            raise MissionError(_member_fields(exc.errors, index)) from None

    def members(self) -> list[Mission]:
        """Every vehicle's single-vehicle mission, in team order (the mission itself without a team)."""
        return [self.member(i) for i in range(self.team_size)]

    @property
    def limits(self) -> VehicleLimits:
        if isinstance(self.vehicle, VehiclePreset):
            return VehicleLimits(**VEHICLE_PRESETS[self.vehicle.preset])
        return self.vehicle

    @property
    def usable_endurance_s(self) -> float | None:
        """``vehicle.endurance_s`` less ``vehicle.reserve_s``: the flight time a plan may use (None: no limit)."""
        v = self.vehicle
        return None if v.endurance_s is None else v.endurance_s - v.reserve_s

    @property
    def start_psi_rad(self) -> float | None:
        if self.start.heading_deg is None:
            return None
        return psi_from_compass(self.start.heading_deg)

    @property
    def free_duration(self) -> FreeDuration | None:
        return self.duration_s if isinstance(self.duration_s, FreeDuration) else None

    @property
    def nominal_duration_s(self) -> float:
        """The fixed duration, or the middle of the free range as a starting value."""
        d = self.duration_s
        if isinstance(d, FreeDuration):
            return 0.5 * (d.min_s + d.max_s)
        return float(d)

    def circles(self) -> np.ndarray:
        """Circular obstacles as ``(k, 3)`` rows ``[cx, cy, r]`` in metres."""
        rows = [(*o.center_m, o.radius_m) for o in self.obstacles if o.kind == "circle"]
        return np.array(rows, dtype=float).reshape(-1, 3)

    def polygons(self) -> tuple[np.ndarray, ...]:
        """Polygonal obstacles as convex counter-clockwise parts ``(v, 2)`` (a concave zone gives several)."""
        return tuple(part for o in self.obstacles if o.kind == "polygon" for part in o.parts())

    def area_outside(self) -> tuple[np.ndarray, ...]:
        """Convex parts ``(v, 2)`` of the area's bounding box outside the area (none for a rectangle)."""
        return self.area.outside()


def _cross_field_errors(m: Mission) -> list[tuple[str, str]]:
    errors: list[tuple[str, str]] = []
    circles, polygons = m.circles(), m.polygons()

    def check_point(field: str, p: Point, *, margin: float) -> None:
        if not m.area.contains(p):
            errors.append((field, f"{list(p)} is outside the area {_area_text(m.area)}"))
            return
        clearance = geometry.point_clearance(np.asarray(p, dtype=float), circles, polygons)
        if clearance < 0:
            errors.append((field, f"{list(p)} is inside an obstacle"))
        elif clearance < margin:
            errors.append(
                (field, f"{list(p)} is {clearance:.2f} m from an obstacle, closer than "
                 f"safety_distance_m {margin}")
            )

    if m.version < 2:
        newer = [("area", "a polygon area")] if isinstance(m.area, PolygonArea) else []
        newer += [(f"obstacles.{i}.vertices_m", "a concave no-fly zone") for i, o in enumerate(m.obstacles)
                  if isinstance(o, PolygonObstacle) and not o.convex]
        if m.vehicle.endurance_s is not None:
            newer.append(("vehicle.endurance_s", "an endurance limit"))
        errors.extend((field, f"{what} needs mission file version 2 (add \"version\": 2), the file says "
                       f"version {m.version}") for field, what in newer)
    if m.version < 3 and m.team is not None:
        errors.append(("team", f"a search team needs mission file version 3 (add \"version\": 3), the file says "
                       f"version {m.version}"))
    usable = m.usable_endurance_s
    if usable is not None:
        d = m.duration_s
        field, shortest = ("duration_s.min_s", d.min_s) if isinstance(d, FreeDuration) else ("duration_s", float(d))
        if shortest > usable:
            errors.append((field, f"{shortest:g} s is longer than the vehicle's endurance: vehicle.endurance_s "
                           f"{m.vehicle.endurance_s:g} s less vehicle.reserve_s {m.vehicle.reserve_s:g} s "
                           f"leaves {usable:g} s"))
    check_point("start.position_m", m.start.position_m, margin=m.safety_distance_m)
    if m.goal is not None:
        check_point("goal.position_m", m.goal.position_m, margin=m.safety_distance_m)

    opts = m.planner
    if m.target is None and opts.objective == "detection":
        errors.append(("target", "required when planner.objective is 'detection'"))
    target = m.target
    if isinstance(target, KnownTarget):
        check_point("target.position_m", target.position_m, margin=0.0)
    elif isinstance(target, BetaTarget):
        if not m.area.contains(target.center_m):
            errors.append(("target.center_m", f"{list(target.center_m)} is outside the area"))
    elif isinstance(target, BetaAreaTarget):
        a = m.area
        inside = a.x_min_m < target.mode_m[0] < a.x_max_m and a.y_min_m < target.mode_m[1] < a.y_max_m
        if not inside:
            errors.append(("target.mode_m", f"{list(target.mode_m)} must lie strictly inside the area"))
    elif isinstance(target, GridTarget):
        expected = opts.grid_points**2
        if len(target.values) != expected:
            errors.append(
                ("target.values", f"grid_points {opts.grid_points} needs {expected} values "
                 f"({opts.grid_points} x {opts.grid_points}), got {len(target.values)}")
            )
        elif not any(v > 0 for v in target.values):
            errors.append(("target.values", "all values are zero: the prior has no mass"))

    if isinstance(opts.segments, int) and opts.segments > 1:
        if m.free_duration is not None:
            errors.append(("planner.segments", f"a composite plan ({opts.segments} segments) needs a fixed "
                           "duration_s, not a free duration"))
        if opts.segments > SEGMENTS_JOINT_MAX and opts.objective != "detection":
            errors.append(("planner.segments", f"more than {SEGMENTS_JOINT_MAX} segments are planned a window at a "
                           f"time, for the detection objective only; got {opts.segments} with objective "
                           f"{opts.objective!r}"))
        lowest = 4 if m.start.heading_deg is not None else 3
        if isinstance(opts.degree, int) and opts.degree < lowest:
            errors.append(("planner.degree", f"segments joined C2 need degree >= {lowest}"
                           f"{' with a start heading' if lowest == 4 else ''}, got {opts.degree}"))
    errors += pattern_errors(m)
    if m.team is not None:
        errors += _team_errors(m, m.team)
    degree = opts.degree
    if isinstance(degree, int):
        if m.start.heading_deg is not None and degree < 3:
            errors.append(
                ("planner.degree", f"a start heading needs degree >= 3, got {degree}")
            )
        if opts.elevation_degree and opts.elevation_degree < 2 * degree - 2:
            errors.append(
                ("planner.elevation_degree", f"must be 0 or at least 2 * degree - 2 = "
                 f"{2 * degree - 2} (the degree of V^2), got {opts.elevation_degree}")
            )
    return errors


def _first_vehicle_defaults(data: Any) -> Any:
    """With a team and no ``start`` (or ``goal``), the mission's are the first vehicle's (a raw dict, before validation)."""
    if not isinstance(data, dict) or not isinstance(data.get("team"), dict):
        return data
    vehicles = data["team"].get("vehicles")
    if not isinstance(vehicles, list) or not vehicles or not isinstance(vehicles[0], dict):
        return data
    first = vehicles[0]
    out = dict(data)
    if "start" not in out and "start" in first:
        out["start"] = first["start"]
    if "goal" not in out and first.get("goal") is not None:
        out["goal"] = first["goal"]
    return out


def _team_errors(m: Mission, team: Team) -> list[tuple[str, str]]:
    """A team's own checks: unique names, the mission's start and goal are the first vehicle's, every member
    mission valid (its fields under ``team.vehicles.<i>``), starts and goals ``separation_m`` apart."""
    errors: list[tuple[str, str]] = []
    first = team.vehicles[0]
    if m.start != first.start:
        errors.append(("start", "with a team every vehicle has its own start (team.vehicles.<i>.start); the "
                       "mission's start, when given, must be the first vehicle's"))
    if m.goal != first.goal:
        errors.append(("goal", "with a team every vehicle has its own goal (team.vehicles.<i>.goal); the "
                       "mission's goal, when given, must be the first vehicle's"))
    if m.free_duration is not None:
        errors.append(("duration_s", "a team flies one fixed duration (its separation is certified over it), "
                       "not a free duration"))
    seen: dict[str, int] = {}
    for i, v in enumerate(team.vehicles):
        if v.name in seen:
            errors.append((f"team.vehicles.{i}.name", f"{v.name!r} is already the name of vehicle {seen[v.name]}"))
        seen.setdefault(v.name, i)
        try:
            m.member(i)
        except MissionError as exc:
            errors.extend(exc.errors)
    sep = team.separation_m
    for what in ("start", "goal"):
        for i, vi in enumerate(team.vehicles):
            for j in range(i):
                vj = team.vehicles[j]
                pi = vi.start.position_m if what == "start" else (vi.goal.position_m if vi.goal else None)
                pj = vj.start.position_m if what == "start" else (vj.goal.position_m if vj.goal else None)
                if pi is None or pj is None:
                    continue
                gap = math.dist(pi, pj)
                if gap < sep:
                    errors.append((f"team.vehicles.{i}.{what}.position_m",
                                   f"{list(pi)} is {gap:.2f} m from the {what} of vehicle {vj.name!r}, closer than "
                                   f"team.separation_m {sep:g}"))
    return errors


def _member_fields(errors: list[tuple[str, str]], index: int) -> list[tuple[str, str]]:
    """A member mission's errors under ``team.vehicles.<index>`` for the vehicle's own fields."""
    own = ("start", "goal", "vehicle", "sensor")
    out = []
    for field, reason in errors:
        head = field.split(".", 1)[0]
        if head == "duration_s" and "endurance" in reason:  # the vehicle's endurance is what is short
            out.append((f"team.vehicles.{index}.vehicle.endurance_s", reason))
            continue
        out.append((f"team.vehicles.{index}.{field}" if head in own else field,
                    reason if head in own else f"vehicle {index}: {reason}"))
    return out


def _area_text(a: Area | PolygonArea) -> str:
    box = f"x {a.x_min_m}..{a.x_max_m}, y {a.y_min_m}..{a.y_max_m}"
    return f"(the polygon in {box})" if isinstance(a, PolygonArea) else box


def parse_mission(data: Any) -> Mission:
    """Validate a mission dict; raise :class:`MissionError` with field paths on bad input."""
    try:
        return Mission.model_validate(data)
    except MissionError:
        raise
    except ValidationError as exc:
        raise MissionError(_flatten(exc)) from None


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission file (JSON)."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise MissionError([("file", f"cannot read {path}: {exc.strerror}")]) from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MissionError([("file", f"not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}")]) from None
    return parse_mission(data)


def _flatten(exc: ValidationError) -> list[tuple[str, str]]:
    out: list[tuple[str, str]] = []
    for err in exc.errors():
        ctx_error = err.get("ctx", {}).get("error")
        if isinstance(ctx_error, MissionError):
            out.extend(ctx_error.errors)
            continue
        loc = ".".join(str(p) for p in err["loc"] if not _is_union_tag(p))
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = "unknown key"
        elif err["type"] == "finite_number":
            msg = f"must be a finite number, got {err.get('input')!r}"
        elif isinstance(err.get("input"), bool) and err["type"] in _NUMBER_TYPES:
            msg = f"must be a number, not a boolean (got {str(err['input']).lower()})"
        elif err["type"] == "int_type" and isinstance(err.get("input"), float):
            msg = f"must be a whole number (an integer), got {err['input']!r}"
        elif msg.startswith("Value error, "):
            msg = msg[len("Value error, "):]
        if (loc or "mission", msg) not in out:  # a union reports once per member
            out.append((loc or "mission", msg))
    return out


_NUMBER_TYPES = {"float_type", "int_type", "literal_error"}


def _is_union_tag(part: object) -> bool:
    # pydantic puts the union member name in the location ("circle", "VehicleLimits", "float")
    return isinstance(part, str) and (
        part in {"circle", "polygon", "rectangle", "known", "beta", "beta_area", "unknown", "grid",
                 "parallel_track", "creeping_line", "expanding_square", "sector", "auto"}
        or part[:1].isupper()
        or part in {"preset", "limits", "fixed", "free", "int", "literal['auto']"}
    )
