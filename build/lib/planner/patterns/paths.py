"""Tangent-continuous paths of straight legs and circular turns (metres, radians, psi from +x).

A path is a tuple of primitives flown one after the other: :class:`Leg` (a
straight line) and :class:`Turn` (a circular arc). Consecutive primitives share
their end point and their tangent. Turns come from filleting the corners of a
polyline (:func:`fillet`) or from Dubins connections between two poses
(:func:`dubins`). :mod:`planner.patterns.compile` turns a path into Bernstein
segments.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Leg:
    """A straight line from ``start`` to ``end`` ``(2,)``."""

    start: np.ndarray
    end: np.ndarray

    @property
    def length_m(self) -> float:
        return float(np.hypot(*(self.end - self.start)))

    def at(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points ``(m, 2)`` and headings ``(m,)`` at distances ``d`` ``(m,)`` from the start."""
        u = (self.end - self.start) / max(self.length_m, 1e-12)
        return self.start + d[:, None] * u, np.full(len(d), math.atan2(u[1], u[0]))

    def cut(self, d: float) -> Leg:
        return Leg(self.start, self.at(np.array([d]))[0][0])


@dataclass(frozen=True)
class Turn:
    """A circular arc about ``center`` of ``radius_m``, from polar angle ``theta0`` by ``sweep`` (CCW positive)."""

    center: np.ndarray
    radius_m: float
    theta0: float
    sweep: float

    @property
    def length_m(self) -> float:
        return abs(self.sweep) * self.radius_m

    def at(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        sign = 1.0 if self.sweep >= 0 else -1.0
        th = self.theta0 + sign * d / self.radius_m
        pts = self.center + self.radius_m * np.stack([np.cos(th), np.sin(th)], axis=1)
        return pts, th + sign * math.pi / 2

    def cut(self, d: float) -> Turn:
        sign = 1.0 if self.sweep >= 0 else -1.0
        return Turn(self.center, self.radius_m, self.theta0, sign * d / self.radius_m)


Primitive = Leg | Turn
Path = tuple[Primitive, ...]


def length(path: Path) -> float:
    return float(sum(p.length_m for p in path))


def end_pose(path: Path) -> tuple[np.ndarray, float]:
    last = path[-1]
    pts, psi = last.at(np.array([last.length_m]))
    return pts[0], float(psi[0])


def sample(path: Path, distances_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points ``(m, 2)`` and headings ``(m,)`` at arc lengths ``distances_m`` (clipped to the path)."""
    table = _table(path)
    ends = np.cumsum(table[:, 7])
    d = np.clip(np.asarray(distances_m, dtype=float), 0.0, ends[-1])
    k = np.minimum(np.searchsorted(ends, d, side="left"), len(path) - 1)
    row = table[k]
    local = d - (ends[k] - row[:, 7])
    is_turn = row[:, 0] > 0.5
    # legs: start + local * unit; turns: centre + r (cos, sin)(theta0 + sign local / r)
    radius = np.where(is_turn, row[:, 5], 1.0)
    th = row[:, 6] + row[:, 3] * local / radius
    leg_pts = row[:, 1:3] + local[:, None] * row[:, 3:5]
    arc_pts = row[:, 1:3] + radius[:, None] * np.stack([np.cos(th), np.sin(th)], axis=1)
    pts = np.where(is_turn[:, None], arc_pts, leg_pts)
    psi = np.where(is_turn, th + row[:, 3] * (math.pi / 2), np.arctan2(row[:, 4], row[:, 3]))
    return pts, psi


def _table(path: Path) -> np.ndarray:
    """One row per primitive: ``[is_turn, x, y, a, b, radius, theta0, length]``.

    A leg keeps its start ``(x, y)`` and unit direction ``(a, b)``; a turn its
    centre ``(x, y)`` and, in ``a``, the sense of the turn (+1 CCW).
    """
    rows = np.zeros((len(path), 8))
    for i, p in enumerate(path):  # a loop over primitives, not samples
        if isinstance(p, Leg):
            u = (p.end - p.start) / max(p.length_m, 1e-12)
            rows[i] = (0.0, p.start[0], p.start[1], u[0], u[1], 0.0, 0.0, p.length_m)
        else:
            rows[i] = (1.0, p.center[0], p.center[1], 1.0 if p.sweep >= 0 else -1.0, 0.0, p.radius_m, p.theta0,
                       p.length_m)
    return rows


def truncate(path: Path, length_m: float) -> Path:
    """The first ``length_m`` metres of ``path`` (the whole path when it is shorter)."""
    out: list[Primitive] = []
    left = length_m
    for p in path:
        if left <= 1e-9:
            break
        if p.length_m <= left:
            out.append(p)
            left -= p.length_m
        else:
            out.append(p.cut(left))
            break
    return tuple(out)


def heading_of(u: np.ndarray) -> float:
    return math.atan2(float(u[1]), float(u[0]))


def fillet(points: np.ndarray, radius_m: float) -> Path:
    """Straight legs through the polyline ``points`` ``(k, 2)`` with every corner rounded by an arc.

    Each corner gets ``radius_m``, shrunk where the arc's tangent length
    ``r tan(phi / 2)`` would not fit in half of each adjacent leg (the whole
    first and last leg). Repeated points are dropped; a reversal (a corner of
    more than 179 degrees) cannot be rounded and raises ``ValueError``.
    """
    pts = _dedupe(np.asarray(points, dtype=float))
    if len(pts) < 2:
        raise ValueError(f"a polyline needs at least 2 distinct points, got {len(pts)}")
    seg = np.diff(pts, axis=0)
    lens = np.hypot(seg[:, 0], seg[:, 1])
    dirs = seg / lens[:, None]
    corners = []
    for i in range(1, len(pts) - 1):  # a loop over corners
        u, w = dirs[i - 1], dirs[i]
        phi = math.atan2(u[0] * w[1] - u[1] * w[0], float(u @ w))  # signed turn, CCW positive
        if abs(phi) > math.radians(179.0):
            raise ValueError(f"polyline reverses at point {i} {pts[i].tolist()}: a corner of {math.degrees(abs(phi)):.0f} deg")
        room = min(lens[i - 1] * (1.0 if i == 1 else 0.5), lens[i] * (1.0 if i == len(pts) - 2 else 0.5))
        tan_half = math.tan(abs(phi) / 2)
        r = radius_m if tan_half < 1e-12 else min(radius_m, room / tan_half)
        corners.append((phi, r, r * tan_half))
    out: list[Primitive] = []
    cursor = pts[0]
    for i in range(1, len(pts) - 1):
        phi, r, t = corners[i - 1]
        u, w = dirs[i - 1], dirs[i]
        a = pts[i] - t * u
        if np.hypot(*(a - cursor)) > 1e-9:
            out.append(Leg(cursor, a))
        if abs(phi) > 1e-9 and r > 1e-9:
            normal = np.array([-u[1], u[0]]) * (1.0 if phi > 0 else -1.0)
            center = a + r * normal
            theta0 = heading_of(a - center)
            out.append(Turn(center, r, theta0, phi))
        cursor = pts[i] + t * w
    if np.hypot(*(pts[-1] - cursor)) > 1e-9:
        out.append(Leg(cursor, pts[-1]))
    return tuple(out)


def _dedupe(pts: np.ndarray) -> np.ndarray:
    keep = np.ones(len(pts), dtype=bool)
    keep[1:] = np.hypot(*np.diff(pts, axis=0).T) > 1e-6
    return pts[keep]


def dubins(p0: np.ndarray, psi0: float, p1: np.ndarray, psi1: float, radius_m: float, *,
           accept: Callable[[Path], bool] | None = None) -> Path | None:
    """The shortest accepted CSC Dubins path (LSL, RSR, LSR, RSL) from pose 0 to pose 1, or None.

    ``accept`` filters candidates (e.g. those that stay inside the area);
    zero-length pieces are dropped.
    """
    cands = []
    for s0 in (1.0, -1.0):
        for s1 in (1.0, -1.0):
            path = _csc(np.asarray(p0, float), psi0, np.asarray(p1, float), psi1, radius_m, s0, s1)
            if path is not None:
                cands.append(path)
    cands.sort(key=length)
    for path in cands:
        if accept is None or accept(path):
            return path
    return None


def _csc(p0: np.ndarray, psi0: float, p1: np.ndarray, psi1: float, r: float, s0: float, s1: float) -> Path | None:
    """One CSC path: turn ``s0`` (+1 left), straight, turn ``s1``; None when it does not exist."""
    c0 = p0 + s0 * r * np.array([-math.sin(psi0), math.cos(psi0)])
    c1 = p1 + s1 * r * np.array([-math.sin(psi1), math.cos(psi1)])
    d = c1 - c0
    dist = float(np.hypot(*d))
    if s0 == s1:  # outer tangent
        if dist < 1e-9:
            tang = np.array([math.cos(psi0), math.sin(psi0)])
            q0 = q1 = p0
        else:
            tang = d / dist
            normal = s0 * np.array([tang[1], -tang[0]])  # from the centre to the tangent point
            q0, q1 = c0 + r * normal, c1 + r * normal
    else:  # inner tangent
        if dist < 2 * r:
            return None
        alpha = math.acos(2 * r / dist)
        base = heading_of(d)
        ang = base - s0 * alpha  # polar angle of the tangent point on circle 0, from its centre
        q0 = c0 + r * np.array([math.cos(ang), math.sin(ang)])
        q1 = c1 - r * np.array([math.cos(ang), math.sin(ang)])
        tang = (q1 - q0) / max(float(np.hypot(*(q1 - q0))), 1e-12)
    psi_mid = heading_of(tang)
    sweep0 = _wrap_turn(psi_mid - psi0, s0)
    sweep1 = _wrap_turn(psi1 - psi_mid, s1)
    out: list[Primitive] = []
    if abs(sweep0) * r > 1e-6:
        out.append(Turn(c0, r, heading_of(p0 - c0), sweep0))
    if float(np.hypot(*(q1 - q0))) > 1e-6:
        out.append(Leg(q0, q1))
    if abs(sweep1) * r > 1e-6:
        out.append(Turn(c1, r, heading_of(q1 - c1), sweep1))
    return tuple(out) if out else None


def _wrap_turn(angle: float, sign: float) -> float:
    """``angle`` as a turn in direction ``sign`` (+1 CCW): in [0, 2 pi) times sign."""
    a = (sign * angle) % (2 * math.pi)
    if a > 2 * math.pi - 1e-9:
        a = 0.0
    return sign * a


def turn_to_point(p: np.ndarray, psi: float, goal: np.ndarray, radius_m: float, *,
                  accept: Callable[[Path], bool] | None = None) -> Path | None:
    """The shortest accepted turn-then-straight path from a pose to a point (final heading free), or None."""
    best: Path | None = None
    for s in (1.0, -1.0):
        c = p + s * radius_m * np.array([-math.sin(psi), math.cos(psi)])
        d = goal - c
        dist = float(np.hypot(*d))
        if dist < radius_m + 1e-6:
            continue
        # tangent from the circle to the goal: the point where the radius is perpendicular to the line
        beta = math.acos(radius_m / dist)
        ang = heading_of(d) - s * beta
        q = c + radius_m * np.array([math.cos(ang), math.sin(ang)])
        sweep = _wrap_turn(heading_of(goal - q) - psi, s)
        parts: list[Primitive] = []
        if abs(sweep) * radius_m > 1e-6:
            parts.append(Turn(c, radius_m, heading_of(p - c), sweep))
        if float(np.hypot(*(goal - q))) > 1e-6:
            parts.append(Leg(q, goal))
        path = tuple(parts)
        if path and (accept is None or accept(path)) and (best is None or length(path) < length(best)):
            best = path
    return best
