"""The airframe's linear drag, estimated in flight from the vehicle's own telemetry.

A multirotor's thrust tilts along the horizontal acceleration it asks for; what the
body actually does is that thrust less the air's drag. With the attitude (ATTITUDE:
roll, pitch, yaw) and the velocity (LOCAL_POSITION_NED) the two can be told apart.
The thrust's direction is the body's -z axis; in level flight its vertical part holds
the weight, so per unit mass

    a_thrust,xy = -(g - a_z) z_b,xy / z_b,z          z_b = R(roll, pitch, yaw) e_3

and a linear drag ``a_drag = -k v`` makes ``dv/dt = a_thrust - k v``. Differentiating a
velocity that the vehicle reports at 4-50 Hz is noisy, so the fit is made on integrals
over windows of ``window_s`` vehicle seconds (trapezoids over the reports, stamped with
the vehicle's own ``time_boot_ms``, so a simulator's speed-up and the link's jitter drop
out):

    int a_thrust dt - (v(t1) - v(t0)) = k int v dt

one least-squares slope through the origin over both horizontal axes of every window
flown faster than ``min_speed_m_s`` (the climb and the hovers carry no information
about the horizontal drag and are left out). :class:`DragEstimator` is fed every
:class:`~gcs.link.telemetry.VehicleState` (a telemetry subscriber) and gives the
estimate at any time; :class:`~gcs.link.streamer.PlanSource` feeds ``k v`` forward in
the acceleration setpoint (PX4's velocity controller otherwise leaves the drag to its
integrator, which lags whenever the velocity turns).

The thrust accounting assumes a level, wind-free flight and an attitude estimate
without bias; a bias of b m/s^2 along a one-way transit at speed v shifts k by b / v
(1 degree of roll at 8 m/s: 0.02 1/s). Quadratic drag comes out as the linear
coefficient that fits the speeds flown.
"""

from __future__ import annotations

import json
import math
import threading
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from gcs.link.telemetry import VehicleState

if TYPE_CHECKING:
    from gcs.link.params import ParamClient

G_M_S2 = 9.80665
MAX_DRAG_PER_S = 5.0


@dataclass(frozen=True)
class DragEstimate:
    """A fitted linear drag ``per_s`` (1/s) and what it rests on.

    ``windows`` of telemetry spanning ``seconds`` vehicle seconds at ``speed_mean_m_s``;
    ``residual_rms_m_s`` is the RMS of the fit's residual velocity change per window and
    ``stderr_per_s`` the slope's standard error from it (windows taken as independent),
    ``source`` says which messages it came from.
    """

    per_s: float
    windows: int
    seconds: float
    speed_mean_m_s: float
    residual_rms_m_s: float
    stderr_per_s: float
    source: str

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        for key in ("per_s", "seconds", "speed_mean_m_s", "residual_rms_m_s", "stderr_per_s"):
            out[key] = round(float(out[key]), 4)
        return out


def thrust_accel_xy(roll_rad: float, pitch_rad: float, yaw_rad: float, *, vertical_accel_m_s2: float = 0.0) -> np.ndarray:
    """Horizontal NED acceleration (2,) that the thrust gives at this attitude (per unit mass)."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    zb = (cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr)
    lift = G_M_S2 - vertical_accel_m_s2
    return np.array([-lift * zb[0] / zb[2], -lift * zb[1] / zb[2]])


class DragEstimator:
    """Fits the linear drag from the telemetry it is fed (:meth:`on_state`, any one thread).

    :meth:`per_s` is the value to feed forward now: the estimate once ``min_seconds`` of
    telemetry faster than ``min_speed_m_s`` are in, clipped to [0, ``max_per_s``], and
    0 before. Readers on other threads get a consistent value (a lock guards the sums).
    """

    def __init__(
        self,
        *,
        window_s: float = 1.0,
        min_speed_m_s: float = 2.0,
        min_seconds: float = 3.0,
        max_per_s: float = MAX_DRAG_PER_S,
        max_attitude_skew_s: float = 0.25,
        max_gap_s: float = 1.0,
    ) -> None:
        for name, value in (("window_s", window_s), ("min_speed_m_s", min_speed_m_s),
                            ("min_seconds", min_seconds), ("max_per_s", max_per_s)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        self.window_s = float(window_s)
        self.min_speed_m_s = float(min_speed_m_s)
        self.min_seconds = float(min_seconds)
        self.max_per_s = float(max_per_s)
        self.max_attitude_skew_s = float(max_attitude_skew_s)
        self.max_gap_s = float(max_gap_s)
        self._lock = threading.Lock()
        self._samples: list[tuple[float, float, float, float, float, float]] = []  # t, vn, ve, vd, an, ae
        self._last_boot_ms: int | None = None
        self._sxy = 0.0
        self._syy = 0.0
        self._sxx = 0.0
        self._windows = 0
        self._seconds = 0.0
        self._speed_sum = 0.0
        self.samples_seen = 0

    # feeding (the link's reader thread) -------------------------------------------------
    def on_state(self, s: VehicleState) -> None:
        """Take one telemetry snapshot; only a new LOCAL_POSITION_NED report adds a sample."""
        if s.position_boot_ms is None or s.position_boot_ms == self._last_boot_ms:
            return
        self._last_boot_ms = s.position_boot_ms
        if (s.velocity_ned_m_s is None or s.roll_rad is None or s.pitch_rad is None or s.yaw_rad is None
                or s.attitude_boot_ms is None or not s.armed):
            self._samples.clear()
            return
        t = s.position_boot_ms / 1000.0
        if abs(t - s.attitude_boot_ms / 1000.0) > self.max_attitude_skew_s:
            return  # an attitude too old to go with this velocity
        if self._samples and not (0.0 < t - self._samples[-1][0] <= self.max_gap_s):
            self._samples.clear()  # a gap (or a reboot): a window must be continuous
        v = s.velocity_ned_m_s
        a = thrust_accel_xy(s.roll_rad, s.pitch_rad, s.yaw_rad)
        self._samples.append((t, float(v[0]), float(v[1]), float(v[2]), float(a[0]), float(a[1])))
        self.samples_seen += 1
        if t - self._samples[0][0] >= self.window_s:
            self._close_window()

    def _close_window(self) -> None:
        arr = np.array(self._samples)
        self._samples = [self._samples[-1]]
        t, v, vd, a = arr[:, 0], arr[:, 1:3], arr[:, 3], arr[:, 4:6]
        span = float(t[-1] - t[0])
        speed = np.hypot(v[:, 0], v[:, 1])
        if len(arr) < 3 or span <= 0 or float(speed.min()) < self.min_speed_m_s:
            return
        dt = np.diff(t)[:, None]
        # the thrust's lift is g - a_z: a climbing or sinking window tilts the same thrust further
        az = float(vd[-1] - vd[0]) / span
        lift_ratio = (G_M_S2 - az) / G_M_S2
        int_a = lift_ratio * np.sum(0.5 * (a[1:] + a[:-1]) * dt, axis=0)
        int_v = np.sum(0.5 * (v[1:] + v[:-1]) * dt, axis=0)
        dv = v[-1] - v[0]
        y = int_a - dv  # = k int_v
        with self._lock:
            self._sxy += float(np.dot(y, int_v))
            self._syy += float(np.dot(int_v, int_v))
            self._sxx += float(np.dot(y, y))
            self._windows += 1
            self._seconds += span
            self._speed_sum += float(speed.mean()) * span

    # reading (any thread) -----------------------------------------------------------------
    def estimate(self) -> DragEstimate | None:
        """The fit so far, or None before ``min_seconds`` of telemetry at speed."""
        with self._lock:
            if self._seconds < self.min_seconds or self._syy <= 0:
                return None
            k = self._sxy / self._syy
            # residual sum of squares of y - k x over the windows' 2 axes
            rss = max(self._sxx - 2 * k * self._sxy + k * k * self._syy, 0.0)
            dof = max(2 * self._windows - 1, 1)
            return DragEstimate(
                per_s=k, windows=self._windows, seconds=self._seconds,
                speed_mean_m_s=self._speed_sum / self._seconds,
                residual_rms_m_s=math.sqrt(rss / (2 * self._windows)),
                stderr_per_s=math.sqrt(rss / dof / self._syy),
                source=(f"LOCAL_POSITION_NED velocity and ATTITUDE tilt, {self._windows} windows of "
                        f"{self.window_s:g} s above {self.min_speed_m_s:g} m/s"),
            )

    def per_s(self) -> float:
        """The drag to feed forward now (1/s): the estimate, clipped, or 0 without one."""
        est = self.estimate()
        return 0.0 if est is None else min(max(est.per_s, 0.0), self.max_per_s)


# -- a drag figure for the limits (gcs vehicle-limits) -------------------------------------

SIH_DRAG_PARAMS = ("SIH_KDV", "SIH_MASS")  # PX4 SIH: F = -SIH_KDV v on SIH_MASS kg


@dataclass(frozen=True)
class DragFigure:
    """A linear drag ``per_s`` (1/s) to bound the limits with, and ``source``: where it comes from."""

    per_s: float
    source: str

    def __post_init__(self) -> None:
        if not (math.isfinite(self.per_s) and 0.0 <= self.per_s <= MAX_DRAG_PER_S):
            raise ValueError(f"a drag figure must be within [0, {MAX_DRAG_PER_S:g}] 1/s, got {self.per_s!r}")


def simulator_drag(client: ParamClient) -> DragFigure | None:
    """PX4 SIH's own drag, ``SIH_KDV / SIH_MASS``, read with ``client`` (a :class:`gcs.link.ParamClient`);
    None when the vehicle has no such parameters (a real airframe, ArduCopter) or a mass <= 0."""
    found = client.read_many(list(SIH_DRAG_PARAMS), missing_ok=True)
    if not all(name in found for name in SIH_DRAG_PARAMS):
        return None
    kdv, mass = float(found["SIH_KDV"].value), float(found["SIH_MASS"].value)
    if not (math.isfinite(kdv) and math.isfinite(mass) and mass > 0 and kdv >= 0):
        return None
    return DragFigure(min(kdv / mass, MAX_DRAG_PER_S),
                      f"SIH_KDV {kdv:g} / SIH_MASS {mass:g} kg, read from the vehicle: the simulator's own drag")


def drag_from_summary(path: str | Path) -> DragFigure:
    """The drag a flight estimated, from its JSON summary (``gcs fly --log-dir``: ``*.summary.json``,
    ``options.drag_ff.estimate``); ``ValueError`` naming what is wrong with the file."""
    target = Path(path)
    try:
        data = json.loads(target.read_text())
    except OSError as exc:
        raise ValueError(f"{target}: cannot read the flight summary: {exc.strerror or exc}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{target}: not a flight summary (invalid JSON: {exc.msg} at line {exc.lineno})") from None
    ff = data.get("options", {}).get("drag_ff") if isinstance(data, dict) and isinstance(data.get("options"), dict) else None
    if not isinstance(ff, dict):
        raise ValueError(f"{target}: not a flight summary of gcs fly (no options.drag_ff)")
    est = ff.get("estimate")
    if not isinstance(est, dict):
        raise ValueError(f"{target}: that flight has no drag estimate (it flew too little above 2 m/s, "
                         "or its drag was fixed with --drag-ff): fly a transit or a plan first, or give --drag")
    try:
        per_s, stderr = float(est["per_s"]), float(est.get("stderr_per_s", 0.0))
        seconds, speed = float(est.get("seconds", 0.0)), float(est.get("speed_mean_m_s", 0.0))
    except (KeyError, TypeError, ValueError):
        raise ValueError(f"{target}: options.drag_ff.estimate has no numeric per_s") from None
    if not (math.isfinite(per_s) and 0.0 <= per_s <= MAX_DRAG_PER_S):
        raise ValueError(f"{target}: the estimated drag {per_s!r} 1/s is outside [0, {MAX_DRAG_PER_S:g}]")
    return DragFigure(per_s, f"estimated in the flight of {target.name}: {per_s:.3f} +- {stderr:.3f} 1/s "
                             f"from {seconds:.0f} s of flight at {speed:.1f} m/s")
