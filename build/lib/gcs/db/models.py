"""ORM models: missions, plans, jobs, vehicles, flights (and their replans), team flights, scans and map snapshots.

Every row is committed before the API answers, so a restart loses nothing that was
acknowledged. JSON columns hold the documents in their file formats (mission file
v1, plan file v1, the estimator's map snapshot).
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any, Literal

from sqlalchemy import JSON, BigInteger, Boolean, DateTime, Float, ForeignKey, Integer, String, Text
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

PlanOrigin = Literal["plan", "replan"]
JobKind = Literal["plan", "replan"]
JobStatus = Literal["queued", "running", "succeeded", "failed", "interrupted", "cancelled"]
FlightStatus = Literal[
    "starting", "running", "holding", "succeeded", "held", "failed", "aborted", "interrupted"
]


def utcnow() -> datetime:
    return datetime.now(UTC)


class Base(DeclarativeBase):
    type_annotation_map = {dict[str, Any]: JSON, list[Any]: JSON}


class Mission(Base):
    __tablename__ = "missions"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    body: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class Plan(Base):
    """A planned trajectory (plan file v1) for a mission; ``planned_mission`` is the
    mission dict actually planned (the mission itself, or a replan built from it).

    ``origin``: ``plan`` (the mission's own plan job) or ``replan`` (planned from
    ``vehicle_id``'s state mid-mission). A mission keeps every plan; its current plan is
    its latest of origin ``plan``, never a replan made for one vehicle.
    """

    __tablename__ = "plans"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    mission_id: Mapped[int] = mapped_column(ForeignKey("missions.id", ondelete="CASCADE"), index=True)
    job_id: Mapped[int | None] = mapped_column(Integer, nullable=True)
    planned_mission: Mapped[dict[str, Any]] = mapped_column(JSON)
    body: Mapped[dict[str, Any]] = mapped_column(JSON)
    objective: Mapped[float | None] = mapped_column(Float, nullable=True)
    feasible: Mapped[bool] = mapped_column(Boolean)
    origin: Mapped[PlanOrigin] = mapped_column(String(10), default="plan", server_default="plan")
    vehicle_id: Mapped[int | None] = mapped_column(Integer, nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class Job(Base):
    """A background planning job. ``status``: queued, running, succeeded, failed, interrupted."""

    __tablename__ = "jobs"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    mission_id: Mapped[int] = mapped_column(ForeignKey("missions.id", ondelete="CASCADE"), index=True)
    kind: Mapped[JobKind] = mapped_column(String(20), default="plan")
    status: Mapped[JobStatus] = mapped_column(String(20), default="queued", index=True)
    progress: Mapped[float] = mapped_column(Float, default=0.0)
    message: Mapped[str] = mapped_column(Text, default="")
    request: Mapped[dict[str, Any]] = mapped_column(JSON)
    plan_id: Mapped[int | None] = mapped_column(Integer, nullable=True)
    fly_vehicle_id: Mapped[int | None] = mapped_column(Integer, nullable=True)
    # the vehicle a replan job plans for (fly_vehicle_id is set only when it also flies it)
    vehicle_id: Mapped[int | None] = mapped_column(Integer, nullable=True)
    options: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    # the replica whose runner took the job (gcs/api/replicas.py); null before migration 0007
    replica_id: Mapped[str | None] = mapped_column(String(200), nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class Vehicle(Base):
    """A registered vehicle. ``signing_fingerprint`` (non-null: its link is signed) tells
    its key apart; the key is in an owner-only file under the data directory
    (gcs/api/fleet/keys.py). ``signing_key_hex`` is the legacy place of a key, moved to its
    file and cleared when the service starts; neither is ever returned by the API."""

    __tablename__ = "vehicles"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    url: Mapped[str] = mapped_column(String(500))
    signing_key_hex: Mapped[str | None] = mapped_column(String(64), nullable=True)
    signing_fingerprint: Mapped[str | None] = mapped_column(String(8), nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class Flight(Base):
    """A flight of a plan on a vehicle. ``status``: starting, running, holding,
    succeeded, failed, aborted, interrupted."""

    __tablename__ = "flights"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    mission_id: Mapped[int] = mapped_column(ForeignKey("missions.id", ondelete="CASCADE"), index=True)
    plan_id: Mapped[int] = mapped_column(Integer)
    vehicle_id: Mapped[int] = mapped_column(Integer, index=True)
    status: Mapped[FlightStatus] = mapped_column(String(20), default="starting", index=True)
    message: Mapped[str] = mapped_column(Text, default="")
    progress: Mapped[float] = mapped_column(Float, default=0.0)
    time_scale: Mapped[float] = mapped_column(Float, default=1.0)
    report: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    # an adaptive flight's request: {"settings", "tolerance"} (null: the plan is flown as planned)
    adaptive: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    # what the flight changed on the vehicle, restored when it ends: {"limits_raised": {name:
    # [old, new]}, "failsafe": text} (null: nothing); a service killed mid-flight leaves it set
    vehicle_setup: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    # the replica that flies it (holds the vehicle's lease); null before migration 0007
    replica_id: Mapped[str | None] = mapped_column(String(200), nullable=True)
    # a member flight of a team flight: the team flight and the team vehicle's name (null: a flight
    # of its own); a member's resumed flight belongs to the same team flight (migration 0009)
    team_flight_id: Mapped[int | None] = mapped_column(Integer, nullable=True, index=True)
    team_member: Mapped[str | None] = mapped_column(String(200), nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class TeamFlight(Base):
    """One request that flies a team plan: ``members`` maps each team vehicle's name to the
    registered vehicle flying it. Its state is its member flights' (``flights.team_flight_id``),
    read from them, never stored twice."""

    __tablename__ = "team_flights"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    mission_id: Mapped[int] = mapped_column(ForeignKey("missions.id", ondelete="CASCADE"), index=True)
    plan_id: Mapped[int] = mapped_column(Integer)
    members: Mapped[dict[str, Any]] = mapped_column(JSON)
    policy: Mapped[str] = mapped_column(String(10), default="hold")
    time_scale: Mapped[float] = mapped_column(Float, default=1.0)
    message: Mapped[str] = mapped_column(Text, default="")
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class Replan(Base):
    """One replan of an adaptive flight, in the order tried (``seq``): why, J before and after,
    how long it took, accepted or why not; ``record`` is the whole record."""

    __tablename__ = "replans"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    flight_id: Mapped[int] = mapped_column(ForeignKey("flights.id", ondelete="CASCADE"), index=True)
    seq: Mapped[int] = mapped_column(Integer)
    reason: Mapped[str] = mapped_column(String(20))
    accepted: Mapped[bool] = mapped_column(Boolean)
    join_time_s: Mapped[float | None] = mapped_column(Float, nullable=True)
    record: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class Scan(Base):
    """One camera frame's detections, in the mission frame (metres, compass degrees)."""

    __tablename__ = "scans"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    mission_id: Mapped[int] = mapped_column(ForeignKey("missions.id", ondelete="CASCADE"), index=True)
    time_s: Mapped[float] = mapped_column(Float)
    position_m: Mapped[list[Any]] = mapped_column(JSON)
    heading_deg: Mapped[float] = mapped_column(Float)
    detections_m: Mapped[list[Any]] = mapped_column(JSON)
    peak: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class MapSnapshot(Base):
    """The mission's probability map after a scan (``estimator`` snapshot JSON)."""

    __tablename__ = "map_snapshots"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    mission_id: Mapped[int] = mapped_column(ForeignKey("missions.id", ondelete="CASCADE"), index=True)
    scan_id: Mapped[int | None] = mapped_column(Integer, nullable=True)
    time_s: Mapped[float | None] = mapped_column(Float, nullable=True)
    body: Mapped[str] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class Credential(Base):
    """An API credential: its scopes and the sha256 of its token (the token itself is shown once,
    when it is made, and never stored). ``mission_id`` limits a camera credential to one mission."""

    __tablename__ = "credentials"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    scopes: Mapped[list[Any]] = mapped_column(JSON)
    mission_id: Mapped[int | None] = mapped_column(Integer, nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    revoked_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)


class AuditEntry(Base):
    """One write request: when, by which credential (null id: the operator token or none), the
    route and the ids it named, and the status code it was answered with. Method ``CLI``: a
    change made by ``gcs credentials``; method ``MAVLINK``: packets a signed vehicle link refused
    (``targets``: ``vehicle_id``, ``refused``, ``count``, ``total``; gcs/api/fleet/refusals.py)."""

    __tablename__ = "audit"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    credential_id: Mapped[int | None] = mapped_column(Integer, nullable=True)
    credential_name: Mapped[str | None] = mapped_column(String(200), nullable=True)
    method: Mapped[str] = mapped_column(String(10))
    route: Mapped[str] = mapped_column(String(200))
    path: Mapped[str] = mapped_column(String(500))
    targets: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    status: Mapped[int] = mapped_column(Integer)


class Replica(Base):
    """A running ``gcs serve`` on this database: ``instance`` is ``host:pid:nonce`` of its process,
    ``address`` the base URL other replicas forward its vehicles' requests to, ``seen_at`` its
    heartbeat (renewed every ``GCS_LEASE_S / 3``)."""

    __tablename__ = "replicas"

    id: Mapped[str] = mapped_column(String(200), primary_key=True)
    instance: Mapped[str] = mapped_column(String(300))
    address: Mapped[str | None] = mapped_column(String(500), nullable=True)
    started_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    seen_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class VehicleLease(Base):
    """The replica that holds a vehicle's link until ``expires_at`` (renewed by its holder)."""

    __tablename__ = "vehicle_leases"

    vehicle_id: Mapped[int] = mapped_column(ForeignKey("vehicles.id", ondelete="CASCADE"), primary_key=True)
    replica_id: Mapped[str] = mapped_column(String(200), index=True)
    expires_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))


class TableGeneration(Base):
    """A counter per table, raised in the transaction of every write to it (gcs/db/changes.py)."""

    __tablename__ = "table_generations"

    name: Mapped[str] = mapped_column(String(100), primary_key=True)
    gen: Mapped[int] = mapped_column(BigInteger, default=0)


class Campaign(Base):
    """A search campaign (``POST /campaigns``): its spec, its progress and, once done, its result.

    ``status``: queued, running, succeeded, failed, cancelled, interrupted. ``updated_at`` is
    the heartbeat of the service running it (at least every few seconds while it runs)."""

    __tablename__ = "campaigns"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    status: Mapped[str] = mapped_column(String(20), default="queued", index=True)
    stage: Mapped[str] = mapped_column(String(20), default="")
    progress: Mapped[float] = mapped_column(Float, default=0.0)
    message: Mapped[str] = mapped_column(Text, default="")
    spec: Mapped[dict[str, Any]] = mapped_column(JSON)
    result: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
