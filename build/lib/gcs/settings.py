"""Typed settings of the ground-station service (pydantic-settings, environment prefix ``GCS_``).

Nothing is read at import time: :func:`load_settings` (or ``Settings()``) reads the
environment when the service starts, and tests build ``Settings(...)`` directly.

- ``GCS_DB_URL``: SQLAlchemy URL, ``sqlite:///gcs.db`` by default; PostgreSQL as
  ``postgresql+psycopg://user@host/db`` (``pip install 'search-gcs[postgres]'``).
- ``GCS_DB_POOL_SIZE`` (20) + ``GCS_DB_MAX_OVERFLOW`` (30): database connections, 50 at most,
  more than the 40 threads that serve the API's routes plus the service's own threads;
  ``GCS_DB_POOL_TIMEOUT_S`` (5): how long a request waits for one before a 503 with
  ``Retry-After``. ``GCS_DB_HEALTH_TIMEOUT_S`` (2): the ``/health`` database round-trip.
- ``GCS_MAX_BODY_BYTES``: the largest request body, 4 MiB (4194304) by default; larger
  bodies get 413 before they are read into memory.
- ``GCS_API_TOKEN``: the operator's bearer token, with every scope (read, camera, plan, pilot,
  admin). Credentials of narrower scopes are made with ``gcs credentials create``. With neither
  this token nor a stored credential, every write endpoint refuses (503), never open by default.
- ``GCS_READ_CREDENTIAL``: whether GETs and the websocket need a credential of scope ``read``:
  ``required``, ``open``, or ``auto`` (default: required when ``host`` is not loopback).
- ``GCS_VEHICLE_HOSTS``: JSON list of hosts a vehicle URL may name (loopback only by
  default, so nothing on the API can make the service talk to another machine);
  ``GCS_ALLOW_SERIAL`` allows serial devices.
- ``GCS_JOB_TIME_BUDGET_MAX_S`` (60) and ``GCS_JOB_EVALUATIONS_MAX`` (20000): the most a plan
  job may ask for in ``planner.time_budget_s`` / ``planner.max_evaluations``; a job asking
  for more is refused (422 naming the cap), never clamped; a planning process above
  ``GCS_JOB_MEMORY_MAX_MB`` (2048) of resident memory is terminated and its job fails. ``GCS_PLAN_WORKERS`` (1) plan
  survey jobs; ``GCS_REPLAN_WORKERS`` (1) are kept for replans, which never queue behind them.
- ``GCS_REPLICA_ID`` (default ``<host>-<pid>-<nonce>``): this service's name among the replicas that
  share one PostgreSQL database; ``GCS_REPLICA_ADDRESS`` (default ``http://<host>:<port>`` as
  bound): the base URL the other replicas forward this replica's vehicles' requests to;
  ``GCS_LEASE_S`` (10): how long a replica's heartbeat and its vehicle leases last without
  renewal; a replica that stops renewing hands its vehicles over after that (docs/replicas.md).
- ``GCS_DASK_SCHEDULER``: address of a Dask scheduler (``tcp://host:8786``). Set, survey plan
  jobs and campaigns run on that cluster (one asynchronous client, opened at start-up);
  unset (the default), they run in the service's own worker processes. Replans stay local.
  ``GCS_CAMPAIGN_WORKERS`` (2): local processes a campaign uses without a cluster.
- ``GCS_SIGNING_KEY_HEX``: default MAVLink 2 signing key (64 hex digits = 32 bytes) for
  vehicles registered without their own key; unset means unsigned links.
"""

from __future__ import annotations

import ipaddress
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Service configuration; every field can be set as ``GCS_<NAME>`` in the environment."""

    model_config = SettingsConfigDict(env_prefix="GCS_", extra="forbid")

    db_url: str = "sqlite:///gcs.db"
    db_pool_size: int = Field(default=20, ge=1, le=500)
    db_max_overflow: int = Field(default=30, ge=0, le=500)
    db_pool_timeout_s: float = Field(default=5.0, gt=0, le=300)
    db_health_timeout_s: float = Field(default=2.0, gt=0, le=60)
    max_body_bytes: int = Field(default=4 * 1024 * 1024, ge=1024, le=1024**3)
    api_token: SecretStr | None = None
    signing_key_hex: SecretStr | None = None
    read_credential: Literal["auto", "required", "open"] = "auto"
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=0, le=65535)
    plan_workers: int = Field(default=1, ge=1, le=32)
    plan_executor: Literal["process", "thread"] = "process"
    replan_workers: int = Field(default=1, ge=1, le=8)
    job_time_budget_max_s: float = Field(default=60.0, gt=0, le=3600)
    job_evaluations_max: int = Field(default=20_000, ge=10, le=1_000_000)
    job_memory_max_mb: float = Field(default=2048.0, ge=64, le=1_048_576)
    data_dir: Path = Path("gcs-data")
    flight_time_scale: float = Field(default=1.0, gt=0, le=100)
    stream_interval_s: float = Field(default=0.5, gt=0, le=10)
    read_cache_ttl_s: float = Field(default=5.0, ge=0, le=3600)
    health_cache_s: float = Field(default=1.0, ge=0, le=60)
    heartbeat_timeout_s: float = Field(default=3.0, gt=0, le=120)
    link_audit_period_s: float = Field(default=60.0, ge=1.0, le=3600)
    vehicle_hosts: list[str] = Field(default_factory=lambda: ["127.0.0.1", "localhost", "::1"])
    allow_serial: bool = False
    replica_id: str | None = Field(default=None, min_length=1, max_length=200, pattern=r"^[A-Za-z0-9._:@-]+$")
    replica_address: str | None = Field(default=None, max_length=500, pattern=r"^https?://[^\s/]+/?$")
    lease_s: float = Field(default=10.0, ge=1.0, le=600.0)
    dask_scheduler: str | None = None
    campaign_workers: int = Field(default=2, ge=1, le=64)

    @field_validator("dask_scheduler")
    @classmethod
    def _scheduler_address(cls, value: str | None) -> str | None:
        if value is None or value == "":
            return None
        if not value.startswith(("tcp://", "tls://", "inproc://", "ucx://")):
            raise ValueError(f"a Dask scheduler address like tcp://host:8786, got {value!r}")
        return value

    @field_validator("signing_key_hex")
    @classmethod
    def _key_is_hex32(cls, value: SecretStr | None) -> SecretStr | None:
        if value is not None:
            check_signing_key_hex(value.get_secret_value())
        return value

    @property
    def token(self) -> str | None:
        """The configured API token, or None when vehicle commands are disabled."""
        if self.api_token is None or not self.api_token.get_secret_value():
            return None
        return self.api_token.get_secret_value()

    @property
    def reads_need_credential(self) -> bool:
        """Whether GETs and the websocket need a ``read`` credential (``read_credential``)."""
        if self.read_credential == "auto":
            return not is_loopback(self.host)
        return self.read_credential == "required"




def is_loopback(host: str) -> bool:
    """True for a host name or address only this machine reaches (localhost, 127.0.0.0/8, ::1)."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:  # a host name other than localhost may resolve anywhere
        return False


def check_signing_key_hex(text: str) -> bytes:
    """The 32-byte MAVLink 2 signing key from 64 hex digits; ValueError naming the problem."""
    if len(text) != 64:
        raise ValueError(f"signing key must be 64 hex digits (32 bytes), got {len(text)} characters")
    try:
        return bytes.fromhex(text)
    except ValueError:
        raise ValueError("signing key must contain only hex digits 0-9a-f") from None


def load_settings(**overrides: Any) -> Settings:
    """Read the environment (``GCS_*``) now, with explicit ``overrides`` taking precedence."""
    return Settings(**overrides)
