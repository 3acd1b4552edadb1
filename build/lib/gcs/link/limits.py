"""The vehicle's own limits, read over the parameter protocol and held against a plan's certificate.

What bounds a streamed plan (position + velocity + acceleration setpoints, yaw
along the direction of motion, so yaw rate = the plan's turn rate):

- PX4 OFFBOARD (mc_pos_control / mc_att_control, v1.15): the velocity is
  clamped to MPC_XY_VEL_MAX; the thrust vector's tilt to MPC_TILTMAX_AIR, so the
  horizontal acceleration to about g tan(tilt); the yaw rate to MC_YAWRATE_MAX.
  MPC_ACC_HOR, MPC_JERK_AUTO and MPC_YAWRAUTO_MAX shape PX4's own trajectories
  in AUTO modes only: they bound a plan flown as an uploaded mission
  (``mission_upload``), not the setpoint stream. MPC_ACC_HOR_MAX (manual
  position mode) is read and shown, it bounds neither.
- ArduCopter GUIDED (4.x): ModeGuided's position controller is initialised with
  ``set_max_speed_accel_xy(wp_nav->get_default_speed_xy(), wp_nav->get_wp_acceleration())``,
  i.e. WPNAV_SPEED (cm/s) and WPNAV_ACCEL (cm/s^2); the lean angle is capped at
  ANGLE_MAX (cdeg), so the acceleration also at g tan(angle); the heading slews at
  most ATC_SLEW_YAW (cdeg/s) and ATC_RATE_Y_MAX (deg/s, 0 = no limit). The same
  bound AUTO.

Every limit keeps the raw parameter name, value and unit behind it. The check
(:func:`check_plan`) compares the certificate's speed_max, turn_rate_max and
accel_max with the binding limit of each quantity; a refusal names the
parameter, both values and the two remedies (:meth:`LimitsCheck.refusal`).
:func:`raised_limits` is the ``--set-vehicle-limits`` remedy: it raises the
parameters for the flight, reads them back, and restores them afterwards,
also when the flight fails.
"""

from __future__ import annotations

import contextlib
import logging
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from gcs.link.connection import VehicleLink
from gcs.link.errors import ParameterError, ParameterSetFailed, PlanExceedsLimits
from gcs.link.params import ParamClient

if TYPE_CHECKING:
    from gcs.link.drag import DragFigure

_log = logging.getLogger(__name__)

G_M_S2 = 9.80665
SET_MARGIN = 0.05  # --set-vehicle-limits raises a parameter to the plan's need plus 5 %
PLACEHOLDER_TURN_RATE_DEG_S = 360.0  # vehicle block when no yaw-rate parameter bounds the yaw

Quantity = Literal["speed_xy", "accel_xy", "yaw_rate", "climb"]
FlightKind = Literal["setpoints", "mission"]
QUANTITIES: tuple[Quantity, ...] = ("speed_xy", "accel_xy", "yaw_rate", "climb")
FLIGHT_KINDS: tuple[FlightKind, ...] = ("setpoints", "mission")

_QUANTITY: dict[Quantity, tuple[str, str]] = {
    "speed_xy": ("horizontal speed", "m/s"),
    "accel_xy": ("horizontal acceleration", "m/s^2"),
    "yaw_rate": ("yaw rate", "deg/s"),
    "climb": ("climb rate", "m/s"),
}


def _tilt_to_accel(tilt_deg: float) -> float:
    return G_M_S2 * math.tan(math.radians(min(tilt_deg, 89.0)))


def _accel_to_tilt(accel: float) -> float:
    return math.degrees(math.atan(accel / G_M_S2))


@dataclass(frozen=True)
class ParamSpec:
    """How one parameter bounds one quantity: ``to_si(raw)`` (None: no limit) and back."""

    name: str
    quantity: Quantity | None  # None: read and shown only
    raw_unit: str
    to_si: Callable[[float], float | None]
    from_si: Callable[[float], float]
    kinds: frozenset[str] = frozenset({"setpoints", "mission"})
    integer: bool = False


def _same(v: float) -> float:
    return v


def _per100(v: float) -> float:
    return v / 100.0


def _times100(v: float) -> float:
    return v * 100.0


def _zero_unlimited(v: float) -> float | None:
    return None if v <= 0 else v


SETPOINTS = frozenset({"setpoints"})
MISSION = frozenset({"mission"})

PX4_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("MPC_XY_VEL_MAX", "speed_xy", "m/s", _same, _same),
    ParamSpec("MPC_TILTMAX_AIR", "accel_xy", "deg", _tilt_to_accel, _accel_to_tilt, SETPOINTS),
    ParamSpec("MC_YAWRATE_MAX", "yaw_rate", "deg/s", _same, _same, SETPOINTS),
    ParamSpec("MPC_ACC_HOR", "accel_xy", "m/s^2", _same, _same, MISSION),
    ParamSpec("MPC_YAWRAUTO_MAX", "yaw_rate", "deg/s", _same, _same, MISSION),
    ParamSpec("MPC_Z_VEL_MAX_UP", "climb", "m/s", _same, _same),
    ParamSpec("MPC_ACC_HOR_MAX", None, "m/s^2", _same, _same),
    ParamSpec("MPC_JERK_AUTO", None, "m/s^3", _same, _same),
)

ARDUCOPTER_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("WPNAV_SPEED", "speed_xy", "cm/s", _per100, _times100),
    ParamSpec("WPNAV_ACCEL", "accel_xy", "cm/s^2", _per100, _times100),
    ParamSpec("ANGLE_MAX", "accel_xy", "cdeg", lambda v: _tilt_to_accel(v / 100.0),
              lambda a: _accel_to_tilt(a) * 100.0, integer=True),
    ParamSpec("ATC_SLEW_YAW", "yaw_rate", "cdeg/s", lambda v: _zero_unlimited(v / 100.0), _times100),
    ParamSpec("ATC_RATE_Y_MAX", "yaw_rate", "deg/s", _zero_unlimited, _same),
    ParamSpec("WPNAV_SPEED_UP", "climb", "cm/s", _per100, _times100),
)

SPECS: dict[str, tuple[ParamSpec, ...]] = {"px4": PX4_SPECS, "ardupilot": ARDUCOPTER_SPECS}
REQUIRED = {"px4": "MPC_XY_VEL_MAX", "ardupilot": "WPNAV_SPEED"}


@dataclass(frozen=True)
class Limit:
    """One parameter's bound: ``value`` in SI ``unit`` (None: this parameter sets no limit)."""

    quantity: Quantity | None
    param: str
    raw: float
    raw_unit: str
    value: float | None
    kinds: frozenset[str]

    @property
    def unit(self) -> str:
        return _QUANTITY[self.quantity][1] if self.quantity else self.raw_unit

    def describe(self) -> str:
        shown = "no limit" if self.value is None else f"{self.value:.3g} {self.unit}"
        return f"{self.param} = {self.raw:g} {self.raw_unit} ({shown})"

    def to_dict(self) -> dict[str, Any]:
        return {"param": self.param, "raw": self.raw, "raw_unit": self.raw_unit,
                "value": self.value, "unit": self.unit, "applies_to": sorted(self.kinds)}


@dataclass(frozen=True)
class VehicleLimits:
    """The limits of one vehicle, as read: every parameter (``params``), missing names."""

    flavor: str
    params: tuple[Limit, ...]
    missing: tuple[str, ...] = ()

    def bounding(self, quantity: Quantity, kind: FlightKind = "setpoints") -> tuple[Limit, ...]:
        """The parameters that bound ``quantity`` for a ``kind`` flight, tightest first."""
        found = [(p.value, p) for p in self.params
                 if p.quantity == quantity and kind in p.kinds and p.value is not None]
        return tuple(p for _, p in sorted(found, key=lambda vp: vp[0]))

    def limit(self, quantity: Quantity, kind: FlightKind = "setpoints") -> Limit | None:
        """The binding (smallest) limit of ``quantity``, or None when no parameter bounds it."""
        found = self.bounding(quantity, kind)
        return found[0] if found else None

    def value(self, quantity: Quantity, kind: FlightKind = "setpoints") -> float | None:
        lim = self.limit(quantity, kind)
        return None if lim is None else lim.value

    def tilt_accel(self) -> Limit | None:
        """The tilt limit (MPC_TILTMAX_AIR, ANGLE_MAX) as the horizontal acceleration it allows
        the thrust, whatever the flight: what must hold the airframe's drag at speed."""
        tilts = [p for p in self.params if p.quantity == "accel_xy" and p.raw_unit in ("deg", "cdeg")
                 and p.value is not None]
        return min(tilts, key=lambda p: p.value or math.inf) if tilts else None

    def param(self, name: str) -> Limit:
        for p in self.params:
            if p.param == name:
                return p
        raise KeyError(f"parameter {name} was not read from this {self.flavor} vehicle")

    def vehicle_block(self, kind: FlightKind = "setpoints") -> dict[str, float]:
        """The mission file v1 ``vehicle`` block matching these limits (v_min 0)."""
        speed = self.value("speed_xy", kind)
        yaw = self.value("yaw_rate", kind)
        if speed is None or speed <= 0:
            raise ValueError(f"no horizontal speed limit to build a vehicle block from ({self.flavor})")
        return {"v_min_m_s": 0.0, "v_max_m_s": round(speed, 3),
                "turn_rate_max_deg_s": round(yaw if yaw is not None else PLACEHOLDER_TURN_RATE_DEG_S, 3)}

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON data: the binding limit of each quantity and every parameter read."""
        out: dict[str, Any] = {"flavor": self.flavor}
        for kind in FLIGHT_KINDS:
            out[kind] = {}
            for quantity in QUANTITIES:
                lim = self.limit(quantity, kind)
                out[kind][quantity] = None if lim is None else {"value": lim.value, "unit": lim.unit,
                                                                "param": lim.param}
        out["params"] = [p.to_dict() for p in self.params]
        out["missing"] = list(self.missing)
        return out


def read_vehicle_limits(link: VehicleLink, *, client: ParamClient | None = None,
                        timeout_s: float = 10.0) -> VehicleLimits:
    """Read the limit parameters of ``link``'s vehicle (after waiting up to ``timeout_s`` for its heartbeat).

    The horizontal speed parameter is required (:class:`ParameterNotFound` otherwise);
    another parameter this firmware lacks is listed in ``missing`` and bounds nothing.
    """
    link.start()
    link.wait_heartbeat(timeout_s=timeout_s)
    flavor = link.flavor.name
    specs = SPECS[flavor]
    client = client or ParamClient(link)
    found = client.read_many([s.name for s in specs], missing_ok=True)
    if REQUIRED[flavor] not in found:
        client.read(REQUIRED[flavor])  # asked once more; raises ParameterNotFound naming it
    params = tuple(
        Limit(quantity=s.quantity, param=s.name, raw=found[s.name].value, raw_unit=s.raw_unit,
              value=s.to_si(found[s.name].value), kinds=s.kinds)
        for s in specs if s.name in found
    )
    missing = tuple(s.name for s in specs if s.name not in found)
    return VehicleLimits(flavor=flavor, params=params, missing=missing)


@dataclass(frozen=True)
class Violation:
    """The plan needs ``need`` of ``quantity``; ``limit`` (its parameter) allows less."""

    quantity: Quantity
    need: float
    limit: Limit

    def describe(self) -> str:
        what, unit = _QUANTITY[self.quantity]
        allowed = self.limit.value if self.limit.value is not None else math.inf
        return (f"{self.limit.param}: the plan needs a {what} of {self.need:.2f} {unit}, the vehicle allows "
                f"{allowed:.2f} {unit} ({self.limit.param} = {self.limit.raw:g} {self.limit.raw_unit})")

    def raised_raw(self, margin: float = SET_MARGIN) -> float:
        """The raw parameter value that allows the plan's need plus ``margin``."""
        spec = _spec(self.limit.param)
        raw = spec.from_si(self.need * (1.0 + margin))
        # rounded up, so the written value still covers the need
        # (after dropping float noise: 6.0 * 1.05 * 100 is 630.0000000000001)
        raw = round(raw, 6)
        return float(math.ceil(raw)) if spec.integer else math.ceil(round(raw * 100.0, 6)) / 100.0


def _spec(name: str) -> ParamSpec:
    for specs in SPECS.values():
        for spec in specs:
            if spec.name == name:
                return spec
    raise KeyError(name)


def plan_needs(certificate: Any) -> dict[Quantity, float]:
    """What a plan file's ``certificate`` needs: speed, yaw rate (= turn rate) and acceleration, SI."""
    needs: dict[Quantity, float] = {"speed_xy": float(certificate.speed_max_m_s)}
    if certificate.turn_rate_max_deg_s is not None:
        needs["yaw_rate"] = float(certificate.turn_rate_max_deg_s)
    if getattr(certificate, "accel_max_m_s2", None) is not None:
        needs["accel_xy"] = float(certificate.accel_max_m_s2)
    return needs


@dataclass(frozen=True)
class LimitsCheck:
    """A plan's certificate against a vehicle's limits: ``violations`` empty when it can follow on time."""

    limits: VehicleLimits
    needs: dict[Quantity, float]
    violations: tuple[Violation, ...]
    kind: FlightKind = "setpoints"
    unchecked: tuple[str, ...] = field(default=())

    @property
    def ok(self) -> bool:
        return not self.violations

    def refusal(self, *, connect: str = "URL") -> str:
        """The refusal message: each parameter with both values, then the two remedies."""
        lines = [f"the plan exceeds the vehicle's own limits ({self.limits.flavor}):"]
        lines += [f"  - {v.describe()}" for v in self.violations]
        raises = ", ".join(f"{v.limit.param} to {v.raised_raw():g} {v.limit.raw_unit}" for v in self.violations)
        accel_only = all(v.quantity == "accel_xy" for v in self.violations)
        replan = (f"replan within the vehicle's limits: `gcs vehicle-limits --connect {connect}` prints the "
                  "mission `vehicle` block that matches (GET /api/v1/vehicles/{id}/limits in the API)")
        if any(v.quantity == "accel_xy" for v in self.violations):
            replan += "; the mission file has no acceleration limit: a longer duration_s lowers the acceleration"
        if accel_only:
            replan = ("replan with a longer duration_s (the mission file has no acceleration limit; "
                      f"`gcs vehicle-limits --connect {connect}` shows the vehicle's)")
        lines.append(f"remedies: (1) {replan};")
        lines.append(f"  (2) or fly with --set-vehicle-limits (API: \"set_vehicle_limits\": true), which sets "
                     f"{raises} for the flight, reads them back and restores them afterwards")
        return "\n".join(lines)

    def raise_if_refused(self, *, connect: str = "URL") -> None:
        if self.violations:
            raise PlanExceedsLimits(self.refusal(connect=connect),
                                    violations=tuple(v.describe() for v in self.violations))


def check_plan(limits: VehicleLimits, certificate: Any, *, kind: FlightKind = "setpoints",
               rel_tol: float = 1e-6) -> LimitsCheck:
    """Compare a plan file's ``certificate`` with ``limits`` for a ``kind`` flight.

    Each need is held against every parameter that bounds it (ArduCopter's
    acceleration: WPNAV_ACCEL and ANGLE_MAX), so a ``--set-vehicle-limits`` raises all
    that are short. A quantity no parameter bounds is listed in ``unchecked``.
    """
    needs = plan_needs(certificate)
    violations: list[Violation] = []
    unchecked: list[str] = []
    for quantity, need in needs.items():
        bounding = limits.bounding(quantity, kind)
        if not bounding:
            unchecked.append(quantity)
        for lim in bounding:
            if lim.value is not None and need > lim.value * (1 + rel_tol):
                violations.append(Violation(quantity, need, lim))
    return LimitsCheck(limits=limits, needs=dict(needs), violations=tuple(violations), kind=kind,
                       unchecked=tuple(unchecked))


def check_vehicle_for_plan(link: VehicleLink, certificate: Any, *, mission_upload: bool = False,
                           client: ParamClient | None = None, timeout_s: float = 10.0) -> LimitsCheck:
    """Read ``link``'s limits and check the plan's ``certificate`` against them: the one
    pre-flight check the CLI and the API both run before they build a Flight."""
    limits = read_vehicle_limits(link, client=client, timeout_s=timeout_s)
    return check_plan(limits, certificate, kind="mission" if mission_upload else "setpoints")


def holdable_speed_m_s(accel_max_m_s2: float, drag_per_s: float) -> float:
    """The fastest level flight a linear drag ``k`` (1/s) lets a tilt-bound thrust of
    ``accel_max_m_s2`` hold: ``a_max / k`` (PX4 SIH: 9.81 / 1 = 9.8 m/s; inf without drag)."""
    return math.inf if drag_per_s <= 0 else accel_max_m_s2 / drag_per_s


def bound_by_drag(block: dict[str, float], limits: VehicleLimits,
                  figure: DragFigure | None) -> tuple[dict[str, float], str]:
    """A mission ``vehicle`` block whose ``v_max_m_s`` is at most the speed a drag ``figure`` (a
    :class:`gcs.link.DragFigure`, or None) lets the tilt limit hold in straight level flight,
    rounded down to the millimetre per second, and a sentence saying what was done."""
    if figure is None:
        return dict(block), ("drag: no figure for this airframe: v_max_m_s is the speed parameter's; a flight "
                             "estimates the drag in its climb and refuses, at the plan's start, a plan faster than "
                             "the tilt limit can hold against it")
    tilt = limits.tilt_accel()
    if tilt is None or tilt.value is None:
        return dict(block), (f"drag: {figure.per_s:.3f} 1/s ({figure.source}), but no tilt limit was read: "
                             "v_max_m_s not bounded by it")
    holdable = holdable_speed_m_s(tilt.value, figure.per_s)
    said = (f"drag: {figure.per_s:.3f} 1/s ({figure.source}); the tilt limit {tilt.describe()} holds at most "
            f"{holdable:.2f} m/s against it in straight level flight")
    if holdable < block["v_max_m_s"]:
        bounded = math.floor(holdable * 1000.0) / 1000.0  # never above what the drag check allows
        return ({**block, "v_max_m_s": bounded},
                f"{said}: v_max_m_s is that, below the speed parameter's {block['v_max_m_s']:.2f} m/s")
    return dict(block), f"{said}: above the speed parameter's {block['v_max_m_s']:.2f} m/s, which binds"


def drag_refusal(trajectory: Any, *, drag_per_s: float, tilt: Limit, source: str = "",
                 samples: int = 4001) -> str | None:
    """Why the airframe cannot hold ``trajectory``'s speed against its drag, or None when it can.

    In straight level flight the thrust holds the drag ``k v`` within the tilt limit
    ``tilt`` (:meth:`VehicleLimits.tilt_accel`) up to :func:`holdable_speed_m_s`; a plan
    faster than that somewhere (of ``samples`` instants) is refused, naming its speed, the
    speed the airframe holds, the drag and the tilt limit. Give the drag's lower
    confidence bound when it is an estimate: a turn briefly asking for more thrust than
    the tilt gives is a lag, not a refusal.
    """
    if drag_per_s <= 0 or tilt.value is None:
        return None
    t = np.linspace(0.0, float(trajectory.duration_s), samples)
    speed = np.hypot(*np.asarray(trajectory.velocity(t)).T)
    worst = int(np.argmax(speed))
    holdable = holdable_speed_m_s(tilt.value, drag_per_s)
    if speed[worst] <= holdable:
        return None
    return (f"the airframe cannot hold the plan's {speed[worst]:.2f} m/s (at t = {t[worst]:.1f} s): against its "
            f"drag of {drag_per_s:.3f} 1/s{(' (' + source + ')') if source else ''} the tilt limit "
            f"{tilt.describe()} holds at most {holdable:.2f} m/s in straight level flight; "
            "replan slower (a lower vehicle v_max_m_s)")


@contextlib.contextmanager
def raised_limits(link: VehicleLink, check: LimitsCheck, *, client: ParamClient | None = None,
                  margin: float = SET_MARGIN) -> Iterator[dict[str, tuple[float, float]]]:
    """Raise every parameter ``check`` found short to the plan's need plus ``margin``, for the block.

    Yields ``{param: (original_raw, new_raw)}``. Each write is read back
    (:class:`ParameterSetFailed` otherwise); on leaving the block, also through an
    exception, every changed parameter is written back to its original value and
    read back. A restore that fails raises :class:`ParameterSetFailed` naming it.
    """
    client = client or ParamClient(link)
    wanted: dict[str, tuple[float, float]] = {}
    for v in check.violations:
        new = v.raised_raw(margin)
        old = v.limit.raw
        prev = wanted.get(v.limit.param)
        wanted[v.limit.param] = (old, max(new, prev[1]) if prev else new)
    changed: dict[str, tuple[float, float]] = {}
    try:
        for name, (old, new) in wanted.items():
            client.set(name, new)
            changed[name] = (old, new)
            _log.info("vehicle limit %s raised from %g to %g for the flight", name, old, new)
        yield dict(changed)
    finally:
        failed: list[tuple[str, float, ParameterError]] = []
        for name, (old, _new) in changed.items():
            for attempt in range(2):  # once more on a lossy link
                try:
                    client.set(name, old)
                    _log.info("vehicle limit %s restored to %g", name, old)
                    break
                except ParameterError as exc:
                    if attempt == 1:
                        failed.append((name, old, exc))
        if failed:
            name, old, first = failed[0]
            others = "".join(f"; {n} not restored to {o:g} either" for n, o, _ in failed[1:])
            raise ParameterSetFailed(name, requested=old, actual=getattr(first, "actual", None),
                                     detail=f"restoring the original value after the flight: {first}{others}")
