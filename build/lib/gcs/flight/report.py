"""What a flight reports: failure policy, events, tracking error statistics, the JSON summary.

Tracking error (docs/architecture.md#the-link-to-a-vehicle): each position report the
vehicle sent while the plan was streamed is compared with the BP position at
the matching plan time, ``(receive_time - plan_start) * time_scale``, in the
horizontal mission plane. Latency on the link therefore shows up as error
(about ``speed * latency * time_scale``), as it would for the operator.
``path_*`` statistics are the distance to the curve itself, whatever the time.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

Outcome = Literal[
    "completed", "aborted", "held", "mode_changed", "heartbeat_lost",
    "command_failed", "preflight_failed", "link_failed", "timeout", "error", "tracking_exceeded",
]


@dataclass(frozen=True)
class FailurePolicy:
    """How a flight reacts to each fault, in one place.

    - heartbeat loss (no HEARTBEAT for ``heartbeat_timeout_s`` wall seconds; None, the
      default, is the link's own ``heartbeat_timeout_s``, so one setting governs both): stop
      streaming; when the link returns within ``link_return_timeout_s``, command
      ``on_heartbeat_loss`` ("hold" or "rtl");
    - the vehicle leaves the setpoint mode on its own (pilot or failsafe): stop
      streaming at once and report; command nothing (never fight the pilot);
    - a refused or unanswered command: abort the flight and command hold;
    - ``abort()`` from the operator: stop and command ``on_abort``.
    """

    on_heartbeat_loss: Literal["hold", "rtl"] = "hold"
    on_mode_change: Literal["stop"] = "stop"
    on_command_refused: Literal["hold"] = "hold"
    on_abort: Literal["hold", "rtl"] = "hold"
    heartbeat_timeout_s: float | None = None
    link_return_timeout_s: float = 30.0

    def __post_init__(self) -> None:
        for name, allowed in (
            ("on_heartbeat_loss", ("hold", "rtl")), ("on_mode_change", ("stop",)),
            ("on_command_refused", ("hold",)), ("on_abort", ("hold", "rtl")),
        ):
            if getattr(self, name) not in allowed:
                raise ValueError(f"FailurePolicy.{name} must be one of {allowed}, got {getattr(self, name)!r}")
        for name in ("heartbeat_timeout_s", "link_return_timeout_s"):
            value = getattr(self, name)
            if value is None and name == "heartbeat_timeout_s":
                continue
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"FailurePolicy.{name} must be > 0 s, got {value}")


@dataclass(frozen=True)
class FlightEvent:
    """``time_s`` wall seconds since the flight started."""

    time_s: float
    kind: str
    detail: str


@dataclass(frozen=True)
class TrackingStats:
    """Horizontal tracking error in metres over ``samples`` position reports."""

    samples: int
    median_m: float
    p95_m: float
    max_m: float
    rms_m: float
    path_median_m: float
    path_p95_m: float
    path_max_m: float
    altitude_error_max_m: float


@dataclass(frozen=True)
class FlightReport:
    outcome: Outcome
    message: str
    flavor: str | None
    tracking: TrackingStats | None
    events: tuple[FlightEvent, ...]
    setpoints_sent: int
    stream_overruns: int
    duration_wall_s: float
    tlog_path: str | None
    summary_path: str | None
    options: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.outcome == "completed"

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def tracking_stats(
    trajectory: Any,
    *,
    plan_time_s: np.ndarray,
    position_m: np.ndarray,
    altitude_m: np.ndarray,
    target_altitude_m: float,
) -> TrackingStats | None:
    """Statistics of ``(m,)`` samples at plan times ``plan_time_s``; ``position_m`` ``(m, 2)``
    mission frame, ``altitude_m`` ``(m,)``. Samples outside ``[0, duration]`` are dropped."""
    t = np.asarray(plan_time_s, dtype=float)
    pos = np.asarray(position_m, dtype=float).reshape(-1, 2)
    alt = np.asarray(altitude_m, dtype=float)
    keep = (t >= 0.0) & (t <= trajectory.duration_s)
    if not keep.any():
        return None
    t, pos, alt = t[keep], pos[keep], alt[keep]
    err = np.linalg.norm(trajectory.position(t) - pos, axis=1)
    path = distance_to_curve(trajectory, pos)
    return TrackingStats(
        samples=int(t.shape[0]),
        median_m=float(np.median(err)),
        p95_m=float(np.percentile(err, 95)),
        max_m=float(err.max()),
        rms_m=float(np.sqrt(np.mean(err**2))),
        path_median_m=float(np.median(path)),
        path_p95_m=float(np.percentile(path, 95)),
        path_max_m=float(path.max()),
        altitude_error_max_m=float(np.abs(alt - target_altitude_m).max()),
    )


def flight_clock_times(
    receive_time_s: np.ndarray, boot_time_s: np.ndarray, *, plan_start_s: float, time_scale: float
) -> np.ndarray:
    """Flight-clock time tau ``(m,)`` of each position report.

    ``receive_time_s`` ``(m,)`` are ``time.monotonic()`` receipt stamps, ``boot_time_s``
    ``(m,)`` the vehicle's ``time_boot_ms / 1000`` (NaN when unknown). The receive time
    bounds tau from above: ``tau_recv = (recv - plan_start) * time_scale``. The vehicle's
    clock is mapped onto ours by a line ``recv ~ rate * boot + c`` whose slope is fitted
    (a simulator that runs 2 % slower than its nominal speed-up, as PX4 SIH does on a
    loaded machine, has a clock that drifts by a second over a minute) and whose offset
    comes from the least-delayed report, so ``tau`` keeps the time each position was
    *measured* on our clock, with the downlink latency and jitter taken out. Without
    usable boot stamps (fewer than ten, a slope off by more than 20 %, or a clock that
    jumps by more than 5 s of flight time), ``tau_recv``.
    """
    recv = np.asarray(receive_time_s, dtype=float)
    tau_recv = (recv - plan_start_s) * time_scale
    boot = np.asarray(boot_time_s, dtype=float)
    usable = np.isfinite(boot) & (tau_recv >= 0)
    if usable.sum() < 10 or np.ptp(boot[usable]) <= 0:
        return tau_recv
    slope = float(np.polyfit(boot[usable], recv[usable], 1)[0])
    if not 0.8 < slope * time_scale < 1.25:
        return tau_recv
    offset = float(np.min(recv[usable] - slope * boot[usable]))
    tau = (slope * boot + offset - plan_start_s) * time_scale
    if np.any(np.abs(tau[usable] - tau_recv[usable]) > 5.0 * time_scale):
        return tau_recv
    return np.where(np.isfinite(tau), tau, tau_recv)


def distance_to_curve(trajectory: Any, points_m: np.ndarray, *, n_dense: int = 1001) -> np.ndarray:
    """Distance ``(m,)`` from each point ``(m, 2)`` to the curve, via a dense polyline
    (point-to-segment distances, vectorised over points and segments, in blocks of
    256 points to bound memory)."""
    dense = trajectory.position(np.linspace(0.0, trajectory.duration_s, n_dense))
    a, b = dense[:-1], dense[1:]
    ab = b - a
    ab2 = np.maximum(np.einsum("kd,kd->k", ab, ab), 1e-18)
    pts_all = np.asarray(points_m, dtype=float).reshape(-1, 2)
    out = np.empty(pts_all.shape[0])
    for start in range(0, pts_all.shape[0], 256):
        pts = pts_all[start : start + 256, None, :]
        u = np.clip(np.einsum("mkd,kd->mk", pts - a, ab) / ab2, 0.0, 1.0)
        gap = pts - (a + u[..., None] * ab)
        out[start : start + 256] = np.sqrt(np.min(np.einsum("mkd,mkd->mk", gap, gap), axis=1))
    return out


def write_summary(report: FlightReport, path: str | Path) -> None:
    """Write the report as JSON, atomically (a crash never leaves half a summary)."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_suffix(target.suffix + ".tmp")
    tmp.write_text(json.dumps(report.to_dict(), indent=2, allow_nan=False, default=_json_default) + "\n")
    tmp.replace(target)


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
