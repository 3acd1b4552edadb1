"""From a path of legs and turns to C2 Bernstein segments flown at one speed, and their certificate.

Every primitive becomes segments of one degree ``n`` (``DEGREE``), flown at
the constant speed ``v`` for ``length / v`` seconds:

- a leg: control points evenly spaced on the line (exactly the line at speed ``v``);
- a turn: cut into pieces of at most 90 degrees; each piece's first and last
  three control points are fixed by its end jets (position, velocity
  ``v t``, acceleration: zero where the turn meets a leg, the arc's
  centripetal ``v^2 / r`` between two pieces of one turn), and the middle
  ones fitted by least squares to the arc.

With ``P_1 = P_0 + v T / n`` and ``P_2 = 2 P_1 - P_0 + a T^2 / (n (n - 1))``
at each end (eq. 2.9 once and twice) every join is C2: a leg has zero
acceleration, and so has a turn's end. The arc's curvature is reached in
the middle of a piece, a little above ``1 / r``: :data:`TURN_MARGIN` leaves room
for it, and the certificate (:func:`planner.curves.certify.certify`, segment
by segment, as for every composite plan) has the last word.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.curves import bernstein
from planner.curves.certify import Bounds, certify_pieces
from planner.patterns.paths import Leg, Path, Turn

DEGREE = 8
MAX_TURN_PIECE_RAD = math.pi / 2
FIT_SAMPLES = 33

Pieces = list[tuple[np.ndarray, float]]  # (control points (n + 1, 2), duration_s) per segment


def compile_path(path: Path, speed_m_s: float, *, degree: int = DEGREE) -> Pieces:
    """The C2 Bernstein segments of ``path`` flown at ``speed_m_s`` (durations sum to length / speed)."""
    if not speed_m_s > 0:
        raise ValueError(f"speed_m_s must be > 0, got {speed_m_s}")
    if degree < 6:
        raise ValueError(f"a filleted turn needs segments of degree >= 6 (three jet points per end), got {degree}")
    out: Pieces = []
    for prim in path:  # a loop over primitives
        if prim.length_m <= 1e-9:
            continue
        if isinstance(prim, Leg):
            s = np.linspace(0.0, 1.0, degree + 1)[:, None]
            out.append((prim.start + s * (prim.end - prim.start), prim.length_m / speed_m_s))
        else:
            out += _turn_pieces(prim, speed_m_s, degree)
    return out


def _turn_pieces(turn: Turn, v: float, n: int) -> Pieces:
    count = max(1, math.ceil(abs(turn.sweep) / MAX_TURN_PIECE_RAD - 1e-9))
    sign = 1.0 if turn.sweep >= 0 else -1.0
    part = turn.sweep / count
    out: Pieces = []
    for k in range(count):  # a loop over the pieces of one turn
        th_a = turn.theta0 + k * part
        th_b = th_a + part
        t_piece = abs(part) * turn.radius_m / v
        a_start = 0.0 if k == 0 else v * v / turn.radius_m
        a_end = 0.0 if k == count - 1 else v * v / turn.radius_m
        out.append((_arc_piece(turn, th_a, th_b, sign, v, t_piece, a_start, a_end, n), t_piece))
    return out


def _arc_piece(turn: Turn, th_a: float, th_b: float, sign: float, v: float, t_piece: float, a_start: float,
               a_end: float, n: int) -> np.ndarray:
    c, r = turn.center, turn.radius_m

    def jet(th: float, acc: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        radial = np.array([math.cos(th), math.sin(th)])
        tangent = sign * np.array([-radial[1], radial[0]])
        return c + r * radial, v * tangent, -acc * radial

    p0, v0, a0 = jet(th_a, a_start)
    p1, v1, a1 = jet(th_b, a_end)
    step, curv = t_piece / n, t_piece * t_piece / (n * (n - 1))
    fixed = np.zeros((n + 1, 2))
    fixed[0], fixed[1] = p0, p0 + step * v0
    fixed[2] = 2 * fixed[1] - fixed[0] + curv * a0
    fixed[n], fixed[n - 1] = p1, p1 - step * v1
    fixed[n - 2] = 2 * fixed[n - 1] - fixed[n] + curv * a1
    s = np.linspace(0.0, 1.0, FIT_SAMPLES)
    th = th_a + s * (th_b - th_a)
    target = c + r * np.stack([np.cos(th), np.sin(th)], axis=1)
    basis = bernstein.basis_matrix(n, s)
    free = np.arange(3, n - 2)
    rest = np.setdiff1d(np.arange(n + 1), free)
    rhs = target - basis[:, rest] @ fixed[rest]
    sol, *_ = np.linalg.lstsq(basis[:, free], rhs, rcond=None)
    fixed[free] = sol
    return fixed


@dataclass(frozen=True)
class PieceBounds:
    """The certificate of a composite of pieces: the worst over the segments, and each segment's."""

    worst: Bounds
    each: tuple[Bounds, ...]


def certify_pattern(pieces: Pieces, *, hull_degree: int, circles: np.ndarray, polygons: tuple[np.ndarray, ...],
                    area: tuple[float, float, float, float] | None,
                    outside: tuple[np.ndarray, ...] = ()) -> PieceBounds:
    """Certify every segment as a single curve (:func:`certify_pieces`); the plan's bounds are the worst."""
    worst, each = certify_pieces(pieces, hull_degree=hull_degree, circles=circles, polygons=polygons, area=area,
                                 outside=outside)
    return PieceBounds(worst, tuple(each))


def join_gaps(pieces: Pieces) -> np.ndarray:
    """Largest mismatch ``(3,)`` over the joins of position (m), velocity (m/s), acceleration (m/s^2)."""
    gaps = np.zeros(3)
    for (a, ta), (b, tb) in zip(pieces[:-1], pieces[1:], strict=True):
        for order in range(3):
            da, db = a, b
            for _ in range(order):
                da = bernstein.derivative(da, duration_s=ta)
                db = bernstein.derivative(db, duration_s=tb)
            gaps[order] = max(gaps[order], float(np.hypot(*(da[-1] - db[0]))))
    return gaps
