"""Kinematic point-mass quadcopter in NED (docs/architecture.md#the-fake-autopilot).

Shapes: positions, velocities and accelerations are NED vectors of shape (3,),
metres, m/s, m/s^2; down is positive, so altitude is -z and the ground is
z = 0 (home altitude).

The controller is PD plus feed-forward, written in the cascaded form PX4 and
ArduPilot use so that velocity stays within limits even for far targets:

    v_cmd = clamp(v_sp + K_P (p_sp - p))          (horizontal norm <= v_max_xy,
                                                   vertical within [-v_up, v_dn])
    a     = clamp(a_sp + K_V (v_cmd - v))         (norm <= a_max)

With a linear drag k (``Limits.drag_per_s``) the body moves by a - k v_xy while its
attitude shows a: the law above then lags unless the setpoint feeds k v forward.

Unclamped this is a = a_sp + K_V K_P (p_sp - p) + K_V (v_sp - v): a PD law with
stiffness K_V K_P and damping K_V; K_P = 1 /s and K_V = 4 /s make it critically
damped (natural frequency 2 rad/s). Fields ignored by a setpoint are None, or
NaN per axis (MAVLink type_mask bits are per axis), and drop out of the law:
no position on an axis means v_cmd = v_sp there; neither means v_cmd = 0.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

GRAVITY_M_S2 = 9.80665
K_POS_PER_S = 1.0
K_VEL_PER_S = 4.0
K_YAW_PER_S = 3.0


@dataclass(frozen=True)
class Limits:
    """Kinematic limits: horizontal speed, climb and descent speed, acceleration norm, yaw rate;
    and the airframe's linear horizontal drag (1/s), which the controller does not know of."""

    max_speed_m_s: float = 17.0
    max_climb_m_s: float = 3.0
    max_descent_m_s: float = 1.5
    max_accel_m_s2: float = 6.0
    max_yaw_rate_rad_s: float = math.radians(150.0)
    drag_per_s: float = 0.0


@dataclass(frozen=True)
class Setpoint:
    """A target for the controller: any field may be None (ignored, per type_mask)."""

    position_ned_m: NDArray[np.float64] | None = None
    velocity_ned_m_s: NDArray[np.float64] | None = None
    accel_ned_m_s2: NDArray[np.float64] | None = None
    yaw_rad: float | None = None
    yaw_rate_rad_s: float | None = None


@dataclass
class Body:
    """The mutable truth state integrated by `step`."""

    position_ned_m: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    velocity_ned_m_s: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    accel_ned_m_s2: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0


def wrap_pi(angle_rad: float) -> float:
    """Angle wrapped to (-pi, pi]."""
    wrapped = math.remainder(angle_rad, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


# The law is computed on floats: numpy's per-call cost on 3-vectors made this step most of the fake's CPU
# (it runs 50 times a simulated second, in every fake of the test suite). NaN axes drop out as
# ``np.nan_to_num`` has them (NaN -> 0, an infinity -> the largest float of its sign).
_BIG = sys.float_info.max


def _finite(x: float) -> float:
    if x != x:
        return 0.0
    if x == math.inf:
        return _BIG
    return -_BIG if x == -math.inf else x


def _clamped(x: float, y: float, limit: float) -> tuple[float, float]:
    """(x, y) scaled down to norm ``limit`` when it is longer."""
    norm = math.sqrt(x * x + y * y)
    if norm <= limit or norm == 0.0:
        return x, y
    k = limit / norm
    return x * k, y * k


def _command_velocity(body: Body, sp: Setpoint, limits: Limits) -> tuple[float, float, float]:
    """The velocity command v_cmd (north, east, down) of the cascaded law, clamped to the speed limits."""
    if sp.velocity_ned_m_s is None:
        vx = vy = vz = 0.0
    else:
        vx, vy, vz = (_finite(float(c)) for c in sp.velocity_ned_m_s)
    if sp.position_ned_m is not None:
        (px, py, pz), (bx, by, bz) = sp.position_ned_m, body.position_ned_m
        vx += K_POS_PER_S * _finite(float(px) - float(bx))
        vy += K_POS_PER_S * _finite(float(py) - float(by))
        vz += K_POS_PER_S * _finite(float(pz) - float(bz))
    vx, vy = _clamped(vx, vy, limits.max_speed_m_s)
    return vx, vy, min(max(vz, -limits.max_climb_m_s), limits.max_descent_m_s)


def step(body: Body, sp: Setpoint, limits: Limits, *, dt_s: float, airborne: bool) -> Body:
    """Advance `body` by dt_s seconds towards `sp`; returns a new Body (the input is not mutated).

    Semi-implicit Euler: the new velocity moves the position.

    `airborne` False means the motors are not lifting (disarmed or idle on
    the ground): the body then rests on the ground, or falls freely when
    above it (a forced disarm in flight). The ground is a hard floor.
    """
    if not airborne:
        return _unpowered(body, dt_s=dt_s)
    cx, cy, cz = _command_velocity(body, sp, limits)
    vx, vy, vz = (float(c) for c in body.velocity_ned_m_s)
    ax, ay, az = K_VEL_PER_S * (cx - vx), K_VEL_PER_S * (cy - vy), K_VEL_PER_S * (cz - vz)
    if sp.accel_ned_m_s2 is not None:
        ax, ay, az = (a + _finite(float(f)) for a, f in zip((ax, ay, az), sp.accel_ned_m_s2, strict=True))
    norm = math.sqrt(ax * ax + ay * ay + az * az)
    if norm > limits.max_accel_m_s2:
        k = limits.max_accel_m_s2 / norm
        ax, ay, az = ax * k, ay * k, az * k
    # ``accel`` is what the thrust gives (the attitude follows it); the air takes k v of it
    drag = limits.drag_per_s
    nx, ny = _clamped(vx + (ax - drag * vx) * dt_s, vy + (ay - drag * vy) * dt_s, limits.max_speed_m_s)
    nz = min(max(vz + az * dt_s, -limits.max_climb_m_s), limits.max_descent_m_s)
    px, py, pz = (float(c) for c in body.position_ned_m)
    px, py, pz = px + nx * dt_s, py + ny * dt_s, pz + nz * dt_s
    if pz > 0.0:
        pz, nz = 0.0, min(nz, 0.0)
    yaw, yaw_rate = _yaw_step(body, sp, limits, dt_s=dt_s)
    return Body(np.array([px, py, pz]), np.array([nx, ny, nz]), np.array([ax, ay, az]), yaw, yaw_rate)


def _unpowered(body: Body, *, dt_s: float) -> Body:
    if body.position_ned_m[2] >= 0.0:
        position = np.array([body.position_ned_m[0], body.position_ned_m[1], 0.0])
        return Body(position, np.zeros(3), np.zeros(3), body.yaw_rad, 0.0)
    accel = np.array([0.0, 0.0, GRAVITY_M_S2])
    velocity = body.velocity_ned_m_s + accel * dt_s
    position = body.position_ned_m + velocity * dt_s
    if position[2] >= 0.0:
        position = np.array([position[0], position[1], 0.0])
        velocity = np.zeros(3)
    return Body(position, velocity, accel, body.yaw_rad, 0.0)


def _yaw_step(body: Body, sp: Setpoint, limits: Limits, *, dt_s: float) -> tuple[float, float]:
    rate = 0.0 if sp.yaw_rate_rad_s is None else sp.yaw_rate_rad_s
    if sp.yaw_rad is not None and math.isfinite(sp.yaw_rad):
        rate = rate + K_YAW_PER_S * wrap_pi(sp.yaw_rad - body.yaw_rad)
    rate = min(max(rate, -limits.max_yaw_rate_rad_s), limits.max_yaw_rate_rad_s)
    return wrap_pi(body.yaw_rad + rate * dt_s), rate


def attitude_rad(body: Body) -> tuple[float, float]:
    """(roll, pitch) in radians that a multirotor needs for the body's acceleration.

    Thrust tilts along the horizontal acceleration: in the yawed frame, pitch is
    -atan(a_forward / g) and roll is atan(a_right / g).
    """
    c, s = math.cos(body.yaw_rad), math.sin(body.yaw_rad)
    a_n, a_e = float(body.accel_ned_m_s2[0]), float(body.accel_ned_m_s2[1])
    forward = c * a_n + s * a_e
    right = -s * a_n + c * a_e
    lift = GRAVITY_M_S2 - float(body.accel_ned_m_s2[2])
    return math.atan2(right, lift), -math.atan2(forward, lift)
