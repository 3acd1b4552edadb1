"""Every request and response body of the API, in one place.

Mission frame: metres, ``x`` east, ``y`` north; headings are compass degrees
(clockwise from north), docs/formats.md#frames-and-units. Request bodies reject
unknown keys and non-finite numbers.
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Generic, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from gcs.db.models import FlightStatus, JobKind, JobStatus, PlanOrigin
from gcs.settings import check_signing_key_hex

Point = tuple[float, float]

MAX_ID = 2**31 - 1  # portable INTEGER primary keys (SQLite and PostgreSQL)
Id = Annotated[int, Field(ge=1, le=MAX_ID)]


# Every list endpoint answers one page of its list, oldest first: ``?limit=&offset=``.
PAGE_LIMIT_DEFAULT = 100
PAGE_LIMIT_MAX = 1000
ItemT = TypeVar("ItemT")


class Page(BaseModel, Generic[ItemT]):
    """One page of a list: ``items`` are the list's entries ``offset`` to ``offset + limit - 1``
    (oldest first), of ``total`` in the whole list."""

    items: list[ItemT]
    total: int = Field(ge=0, description="entries in the whole list")
    limit: int = Field(ge=1, le=PAGE_LIMIT_MAX, description="the most entries a page holds")
    offset: int = Field(ge=0, description="index of the first entry of this page in the list")


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class Health(BaseModel):
    status: Literal["ok", "degraded", "unavailable"] = Field(
        description="ok: every check ok; degraded: a non-critical check is not; "
                    "unavailable (HTTP 503): the database (a critical check) is not")
    plan_jobs_active: int
    vehicles: int
    commands_enabled: bool
    checks: dict[str, dict[str, Any]] = Field(
        default_factory=dict,
        description='one entry per registered check, each with a "status" ("ok" or what is wrong)')


# Missions and plans -------------------------------------------------------------------


class MissionOut(BaseModel):
    id: int
    name: str
    created_at: datetime
    mission: dict[str, Any] = Field(description="the mission file v1 as submitted")
    plan_id: int | None = Field(description="the latest plan, or null when not planned yet")
    links: dict[str, str]


class MissionPage(Page[MissionOut]):
    pass


class GeoFileIn(_Request):
    """One GeoJSON or KML file's text, WGS-84."""

    format: Literal["geojson", "kml"]
    content: str = Field(max_length=4 * 1024 * 1024, description="the file's text")
    name: str = Field(default="", max_length=200, description="a file name shown in messages")


class LatLon(_Request):
    lat_deg: float = Field(ge=-90, le=90)
    lon_deg: float = Field(ge=-180, le=180)


class MissionImportIn(_Request):
    """A search area and no-fly zones drawn in WGS-84, made into a mission file v2 (docs/formats.md#import-from-geojson-and-kml)."""

    area: GeoFileIn = Field(description="one polygon (holes allowed) and at most one point, the start")
    no_fly: list[GeoFileIn] = Field(default_factory=list, max_length=100, description="files of no-fly polygons")
    template: dict[str, Any] | None = Field(
        default=None, description="a mission file whose vehicle, sensor, duration, planner... blocks are taken")
    start: LatLon | None = Field(default=None, description="the start; default: the area file's point")
    duration_s: float | None = Field(default=None, gt=0)
    name: str | None = Field(default=None, min_length=1, max_length=200)


class PlanSummary(BaseModel):
    id: int
    mission_id: int
    origin: PlanOrigin = Field(
        description="plan: the mission's own plan job; replan: planned from vehicle_id's state mid-mission")
    vehicle_id: int | None = Field(description="the vehicle a replan was made for (null for origin plan)")
    kind: Literal["plan", "team"] = Field(
        default="plan", description="team: a team plan (every vehicle's plan and the separation certificate)")
    job_id: int | None
    created_at: datetime
    objective: float | None
    feasible: bool
    links: dict[str, str]


class PlanPage(Page[PlanSummary]):
    mission_id: int
    current_plan_id: int | None = Field(
        description="the plan a flight flies by default: the latest of origin plan")


class JobOut(BaseModel):
    id: int
    mission_id: int
    kind: JobKind
    status: JobStatus
    progress: float = Field(ge=0, le=1)
    message: str
    plan_id: int | None
    result: str | None = Field(description="URL of the plan once the job succeeded")
    fly_vehicle_id: int | None = None
    created_at: datetime
    updated_at: datetime


class JobPage(Page[JobOut]):
    pass


# Campaigns ----------------------------------------------------------------------------

CampaignStatus = Literal["queued", "running", "succeeded", "failed", "cancelled", "interrupted"]


class CampaignOut(BaseModel):
    id: int
    name: str
    status: CampaignStatus
    stage: str = Field(description="planning, simulating or done")
    progress: float = Field(ge=0, le=1)
    message: str
    created_at: datetime
    updated_at: datetime
    plot: str | None = Field(default=None, description="URL of the result's plot once it succeeded")
    result: dict[str, Any] | None = Field(default=None, description="the result (rows: detection share, time to "
                                          "detection, 95 % intervals, per seed), once it succeeded")


class CampaignPage(Page[CampaignOut]):
    pass


# Vehicles and flights -----------------------------------------------------------------


class VehicleIn(_Request):
    url: str = Field(
        min_length=1,
        max_length=500,
        description="pymavlink-style connection string, e.g. udpout:127.0.0.1:14550 or tcp:127.0.0.1:5760",
        examples=["udpout:127.0.0.1:14550"],
    )
    name: str | None = Field(default=None, min_length=1, max_length=200)
    signing_key_hex: str | None = Field(
        default=None, description="MAVLink 2 signing key, 64 hex digits (32 bytes); write-only, never returned"
    )
    signing: bool = Field(
        default=False,
        description="sign the link (MAVLink 2); a key is generated unless signing_key_hex is given",
    )
    provision_url: str | None = Field(
        default=None, min_length=1, max_length=500,
        description="a trusted link (USB, or ArduPilot SITL's SERIAL0) to give the vehicle its key over "
                    "with SETUP_SIGNING, disarmed; implies signing. Omitted: the vehicle has the key already",
    )

    @field_validator("signing_key_hex")
    @classmethod
    def _hex32(cls, value: str | None) -> str | None:
        if value is not None:
            check_signing_key_hex(value)
        return value


class VehicleOut(BaseModel):
    id: int
    name: str
    url: str
    signing: bool
    signing_fingerprint: str | None = Field(
        default=None, description="8 hex digits telling the link's key apart (not the key); null: unsigned")
    connected: bool
    flavor: str | None
    flight_id: int | None = Field(description="the flight flying this vehicle now, if any")


class VehiclePage(Page[VehicleOut]):
    pass


class SigningCountersOut(BaseModel):
    """Packets of the vehicle's signed link, by what became of them."""

    signed_accepted: int
    unsigned_rejected: int
    unsigned_allowed: int = Field(description="unsigned HEARTBEAT, RADIO_STATUS, ADSB_VEHICLE, COLLISION")
    bad_signature: int = Field(description="a wrong key or a tampered packet")
    replay: int = Field(description="a timestamp not past the stream's last one")
    stale_timestamp: int = Field(description="a new stream more than a minute behind the link's clock")


class VehicleStateOut(BaseModel):
    vehicle_id: int
    connected: bool
    flavor: str | None
    mode: str
    armed: bool
    position_m: Point | None = Field(description="mission frame [x east, y north], metres")
    altitude_m: float | None
    velocity_m_s: Point | None = Field(description="[east, north] m/s")
    heading_deg: float | None = Field(description="compass degrees, clockwise from north")
    lat_deg: float | None
    lon_deg: float | None
    heartbeat_age_s: float | None
    signing: SigningCountersOut | None = Field(
        default=None, description="what the signed link refused, by reason (null: unsigned link)")


TEAM_LEAD_S = 3.0  # plan seconds from a team member's replan to its switch, by default


class ReplanSettingsIn(_Request):
    """When and how an adaptive flight replans (plan seconds; entropy in nats, peak as a probability)."""

    period_s: float = Field(default=4.0, ge=0.5, le=120, description="replan at least this often")
    min_interval_s: float = Field(default=1.0, ge=0, le=60,
                                  description="no map-triggered replan within this of the last one")
    entropy_change_nats: float = Field(default=0.5, gt=0, le=20,
                                       description="replan early when the map's entropy moved this much")
    peak_change: float = Field(default=0.05, gt=0, le=1,
                               description="replan early when the map's peak probability moved this much")
    min_horizon_s: float = Field(default=3.0, ge=0.5, le=600, description="no replan this close to the plan's end")
    lead_s: float = Field(default=1.0, ge=0.2, le=10,
                          description="switch to the new plan this long after the replan starts: "
                                      "its compute time times the time scale must fit")
    degree: int = Field(default=6, ge=3, le=12, description="degree of each replanned curve")
    max_evaluations: int = Field(default=120, ge=1, le=2000)
    time_budget_s: float = Field(default=0.08, gt=0, le=2.0, description="wall seconds per replan")
    join_tolerance_m: float = Field(
        default=5.0, ge=0, le=100,
        description="join on the plan when the measured position is within this of it, else from the measured state")
    join_tolerance_m_s: float = Field(default=3.0, ge=0, le=50,
                                      description="the same for the measured velocity")
    window_segments: int | None = Field(
        default=4, ge=1, le=64,
        description="a replan re-optimises this many segments of the committed plan from the switch and rejoins "
                    "its tail; null: one curve over the rest of the plan")
    segment_s: float | None = Field(
        default=None, gt=0, le=600,
        description="length of a window segment (plan seconds); null: the offline planner's for the mission")
    objective: Literal["frames", "rate"] = Field(
        default="frames", description="the J a replan minimises: the map's forecast of a miss over the remaining "
                                      "frames, or the planner's rate J (a target held still)")

    @model_validator(mode="after")
    def _ordered(self) -> ReplanSettingsIn:
        if self.min_interval_s > self.period_s:
            raise ValueError(f"min_interval_s ({self.min_interval_s}) must not exceed period_s ({self.period_s})")
        return self

    def request(self) -> dict[str, Any]:
        """``{"settings", "tolerance"}`` as the vehicle's replanner takes them."""
        data = self.model_dump()
        tolerance = {"position_m": data.pop("join_tolerance_m"), "velocity_m_s": data.pop("join_tolerance_m_s")}
        return {"settings": data, "tolerance": tolerance}


class FlightIn(_Request):
    mission_id: Id
    vehicle_id: Id
    plan_id: Id | None = Field(
        default=None,
        description="the plan to fly (GET /missions/{id}/plans); default: the mission's latest plan "
                    "of origin plan, never a replan made for a vehicle")
    time_scale: float | None = Field(
        default=None, gt=0, le=100, description="plan seconds per wall second (the fake's time_scale)"
    )
    policy: Literal["hold", "rtl"] = "hold"
    set_vehicle_limits: bool = Field(
        default=False,
        description="when the plan needs more than the vehicle's speed/acceleration/yaw-rate parameters allow, "
                    "raise them for this flight (read back, restored after it) instead of answering 409",
    )
    airborne: bool = Field(
        default=False,
        description="take over a vehicle already flying (armed, above 2 m, in its setpoint or hold mode) "
                    "instead of refusing it: no arming, no take-off",
    )
    adaptive: bool = Field(
        default=False,
        description="replan in flight from the mission's live map (the scans posted during the flight): "
                    "receding horizon from the vehicle's measured state, each plan certified before it flies")
    replan: ReplanSettingsIn | None = Field(default=None, description="with adaptive: when and how to replan")

    @model_validator(mode="after")
    def _replan_needs_adaptive(self) -> FlightIn:
        if self.replan is not None and not self.adaptive:
            raise ValueError("'replan' settings are for an adaptive flight: add \"adaptive\": true")
        return self


class ResumeIn(_Request):
    time_scale: float | None = Field(default=None, gt=0, le=100,
                                     description="default: the held flight's time scale")
    set_vehicle_limits: bool = False


class TeamFlightIn(_Request):
    mission_id: Id
    vehicles: dict[Annotated[str, Field(min_length=1, max_length=200)], Id] = Field(
        min_length=1, description="every team vehicle's name (the mission's team.vehicles[].name) -> the "
                                  "registered vehicle that flies it; each vehicle once")
    plan_id: Id | None = Field(
        default=None, description="the team plan to fly (GET /missions/{id}/plans, kind team); default: the "
                                  "mission's latest plan of origin plan")
    time_scale: float | None = Field(
        default=None, gt=0, le=100, description="plan seconds per wall second (the fakes' time_scale)")
    policy: Literal["hold", "rtl"] = Field(
        default="hold", description="what each vehicle does when its link is lost or its flight is aborted")
    set_vehicle_limits: bool = Field(
        default=False, description="as for POST /flights, for every vehicle of the team")
    adaptive: bool = Field(
        default=False,
        description="every member replans in flight from the mission's one live map, as an adaptive flight does; "
                    "a replan is flown only when the team certified it against the member's mission and the "
                    "others' committed plans (separation for every instant), and only before its switch time")
    replan: ReplanSettingsIn | None = Field(
        default=None, description=f"with adaptive: when and how each member replans; lead_s defaults to "
                                  f"{TEAM_LEAD_S:g} s (the team's certification is a round trip to the service)")

    @model_validator(mode="after")
    def _replan_needs_adaptive(self) -> TeamFlightIn:
        if self.replan is not None and not self.adaptive:
            raise ValueError("'replan' settings are for an adaptive team flight: add \"adaptive\": true")
        return self

    def replan_request(self) -> dict[str, Any]:
        """Each member's replanner request (``settings``, ``tolerance``, ``team``), without the map."""
        settings = self.replan or ReplanSettingsIn()
        if "lead_s" not in settings.model_fields_set:
            settings = settings.model_copy(update={"lead_s": TEAM_LEAD_S})
        return {**settings.request(), "team": True}


class TeamResumeIn(_Request):
    time_scale: float | None = Field(default=None, gt=0, le=100,
                                     description="default: each held flight's time scale")
    set_vehicle_limits: bool = False


TeamFlightStatus = Literal["flying", "completed", "held", "aborted", "failed"]


class TeamMemberOut(BaseModel):
    name: str = Field(description="the team vehicle's name in the mission and the team plan")
    vehicle_id: int
    flight_id: int | None = Field(description="its current flight (the latest: a resumed flight replaces the held one)")
    flights: list[int] = Field(description="every flight of this member, oldest first")
    status: FlightStatus | None
    message: str
    progress: float
    link_lost: bool = Field(description="its current flight ended because its vehicle's link was lost")


class TeamFlightOut(BaseModel):
    id: int
    mission_id: int
    plan_id: int = Field(description="the team plan flown")
    status: TeamFlightStatus = Field(
        description="flying while any member flight is active; then completed (every member succeeded), "
                    "failed (a member failed or was interrupted: named in message), aborted, or held")
    message: str
    policy: Literal["hold", "rtl"]
    time_scale: float
    members: list[TeamMemberOut]
    failed: list[str] = Field(description="members whose current flight failed or was interrupted")
    link_lost: list[str] = Field(description="members whose vehicle's link was lost")
    start_gate: str = Field(
        description="the start barrier: each member waits at its start (phase at_start) until all are at "
                    "theirs, then one instant starts every member's plan clock; what it did so far")
    plan_clock_spread_s: float | None = Field(
        default=None, description="how far apart the members' plan clocks are now, plan seconds (from the "
                                  "vehicle processes' progress, carried to one instant; null unless two "
                                  "or more fly their plans)")
    created_at: datetime
    links: dict[str, str]


class TeamFlightPage(Page[TeamFlightOut]):
    pass


class TeamCommandResult(BaseModel):
    name: str
    vehicle_id: int
    flight_id: int | None
    done: bool = Field(description="the action was taken on this member")
    message: str


class TeamCommandOut(BaseModel):
    action: Literal["hold", "resume", "abort", "rtl"]
    results: list[TeamCommandResult]
    team_flight: TeamFlightOut


VehicleAction = Literal["takeoff", "land", "rtl", "hold", "arm", "disarm"]


class VehicleCommandIn(_Request):
    action: VehicleAction
    altitude_m: float | None = Field(default=None, ge=1, le=500,
                                     description="take-off altitude above home, metres (takeoff only)")
    wait_landed: bool = Field(default=False, description="rtl: also wait until landed at home and disarmed")
    time_scale: float | None = Field(default=None, gt=0, le=100,
                                     description="simulated seconds per wall second (default: the service's)")

    @model_validator(mode="after")
    def _altitude_for_takeoff(self) -> VehicleCommandIn:
        if self.action == "takeoff" and self.altitude_m is None:
            raise ValueError("altitude_m is required for action 'takeoff'")
        if self.action != "takeoff" and self.altitude_m is not None:
            raise ValueError(f"altitude_m is only for action 'takeoff', not {self.action!r}")
        if self.wait_landed and self.action != "rtl":
            raise ValueError(f"wait_landed is only for action 'rtl', not {self.action!r}")
        return self


class VehicleStatusOut(BaseModel):
    flavor: str
    mode: str
    armed: bool
    altitude_m: float | None = Field(description="above home, metres")


class VehicleCommandOut(BaseModel):
    vehicle_id: int
    action: VehicleAction
    message: str
    status: VehicleStatusOut = Field(description="the state the command left the vehicle in")


class LimitOut(BaseModel):
    value: float | None = Field(description="SI units; null: this parameter sets no limit")
    unit: str
    param: str


class ParamLimitOut(BaseModel):
    param: str
    raw: float
    raw_unit: str
    value: float | None
    unit: str
    applies_to: list[str]


class VehicleLimitsOut(BaseModel):
    vehicle_id: int
    flavor: str
    vehicle: dict[str, float] = Field(description="the mission file v1 `vehicle` block matching these limits")
    setpoints: dict[str, LimitOut | None] = Field(description="binding limit per quantity, streamed plans")
    mission: dict[str, LimitOut | None] = Field(description="binding limit per quantity, AUTO missions")
    params: list[ParamLimitOut]
    missing: list[str] = Field(description="limit parameters this vehicle does not have")
    drag_per_s: float | None = Field(
        default=None, description="the airframe's linear drag (1/s) where the vehicle says it (PX4 SIH), else null")
    drag_source: str | None = Field(default=None, description="where drag_per_s comes from")
    drag: str = Field(default="", description="how the drag bounds `vehicle.v_max_m_s` (the tilt limit / drag), "
                                              "or that no figure was found")
    age_s: float = Field(description="seconds since the parameters were read")


class FlightOut(BaseModel):
    id: int
    mission_id: int
    plan_id: int
    vehicle_id: int
    status: FlightStatus
    message: str
    progress: float
    time_scale: float
    report: dict[str, Any] | None
    adaptive: FlightAdaptiveOut | None = Field(
        default=None, description="an adaptive flight's settings and (in GET /flights/{id}) its replans")
    team_flight_id: int | None = Field(default=None, description="the team flight it is a member flight of")
    team_member: str | None = Field(default=None, description="its team vehicle's name in the team plan")
    vehicle_setup: dict[str, Any] | None = Field(
        default=None, description="what the flight changed on the vehicle, restored when it ends: "
        "limits_raised ({param: [old, new]}) and failsafe (PX4's offboard-loss action); null when nothing. "
        "A service killed mid-flight cannot restore them: the interrupted flight's message says so")
    created_at: datetime
    updated_at: datetime


class FlightPage(Page[FlightOut]):
    pass


class ReplanOut(BaseModel):
    """One replan of an adaptive flight; ``record`` holds every measured fact of it."""

    seq: int
    reason: str = Field(description="period, entropy, peak (or error)")
    accepted: bool
    certified: bool
    message: str = Field(description="why not, when not accepted")
    j_before: float | None
    j_after: float | None
    elapsed_s: float | None = Field(description="wall seconds the replan took")
    join_time_s: float | None = Field(description="plan time the new plan takes over at")
    join_mode: Literal["plan", "measured"] | None
    record: dict[str, Any]


class FlightAdaptiveOut(BaseModel):
    settings: dict[str, Any]
    tolerance: dict[str, Any]
    team: bool = Field(default=False, description="a member of an adaptive team flight: each replan is spliced "
                                                  "only when the team certified it (its record's ``team`` says how)")
    replans: list[ReplanOut] | None = Field(default=None, description="null in the flight list")


class ReplanIn(_Request):
    vehicle_id: Id
    duration_s: float | None = Field(
        default=None, gt=0, le=3600,
        description="duration of the new plan; default: what remains of the vehicle's current flight",
    )
    fly: bool = Field(default=False, description="fly the new plan on the vehicle when it is ready")
    time_scale: float | None = Field(default=None, gt=0, le=100)


# Scans and maps -----------------------------------------------------------------------


class Pose(_Request):
    position_m: Point
    heading_deg: float = Field(ge=-360, le=720)


class ScanIn(_Request):
    time_s: float = Field(ge=0, description="mission time of the frame, seconds")
    vehicle: Pose | None = None
    use_telemetry: bool = Field(default=False, description="take the pose from the flying vehicle")
    vehicle_id: Id | None = Field(default=None, description="with use_telemetry, which vehicle")
    detections: list[Point] = Field(default_factory=list, max_length=10_000)

    @model_validator(mode="after")
    def _one_pose(self) -> ScanIn:
        if self.use_telemetry == (self.vehicle is not None):
            raise ValueError("give exactly one of 'vehicle' (a pose) or 'use_telemetry': true")
        return self


class Peak(BaseModel):
    position_m: Point
    cell: int
    probability: float


class ScanOut(BaseModel):
    id: int
    mission_id: int
    time_s: float
    position_m: Point
    heading_deg: float
    detections: int
    peak: Peak


class ScanPage(Page[ScanOut]):
    pass


class GridOut(BaseModel):
    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float
    n: int


class MapOut(BaseModel):
    mission_id: int
    time_s: float | None
    scans: int
    grid: GridOut
    values: list[float] = Field(description="row-major, y rows from y_min, x columns from x_min")
    peak: Peak


class ErrorOut(BaseModel):
    detail: str
    code: str
    errors: list[dict[str, Any]] | None = None


ScopeName = Literal["read", "camera", "plan", "pilot", "admin"]


class CredentialIn(_Request):
    """A new credential: a name, its scopes, and (for a camera) the one mission it may post scans for."""

    name: str = Field(min_length=1, max_length=200)
    scopes: list[ScopeName] = Field(min_length=1, max_length=5)
    mission_id: Id | None = Field(default=None, description="camera credentials: scans for this mission only")


class CredentialOut(BaseModel):
    id: int
    name: str
    scopes: list[ScopeName]
    mission_id: int | None
    created_at: datetime
    revoked_at: datetime | None


class WhoAmI(BaseModel):
    id: int | None = Field(description="null: the operator token (GCS_API_TOKEN)")
    name: str
    scopes: list[ScopeName]
    mission_id: int | None


class CredentialCreated(CredentialOut):
    token: str = Field(description="the bearer token, shown only in this answer (only its hash is stored)")


class CredentialPage(Page[CredentialOut]):
    pass


class AuditOut(BaseModel):
    id: int
    at: datetime
    credential_id: int | None = Field(description="null: the operator token (GCS_API_TOKEN) or no credential")
    credential_name: str | None
    method: str
    route: str
    path: str
    targets: dict[str, Any] = Field(description="the ids the request's path named; a MAVLINK row: "
                                                "vehicle_id, refused (the kind), count, total")
    status: int = Field(description="the status code the request was answered with")


class AuditPage(Page[AuditOut]):
    pass
