"""Constraint functions of the control points, with analytic Jacobians.

Dynamics (thesis eq. 3.4-3.13, docs/maths.md): with ``D1 = x'`` and
``D2 = x''`` as BPs, ``V^2 = |x'|^2`` is a BP of degree ``2n - 2`` and the cross
product ``x' y'' - x'' y'`` one of degree ``2n - 3``. Both are quadratic forms in
the control points, so we precompute, for ``t_f = 1`` and after elevation to
degree ``M``, tensors ``Q`` and ``S`` ``(M + 1, n + 1, n + 1)`` with

    V2_k    = (Px^T Q_k Px + Py^T Q_k Py) / t_f^2
    cross_k = (Px^T S_k Py) / t_f^3.

Speed is certified by ``v_min^2 <= V2_k <= v_max^2`` and the turn rate by the
weight-free form ``omega_max V2_k -/+ cross_k >= 0`` (docs/maths.md#flat-outputs-speed-and-turn-rate), both for every
control point ``k``, hence (convex hull) for every instant.

Obstacles: ``dist(curve, centre) - radius >= safety`` (eq. 3.20 with its sign
slip corrected), the minimum over t found by sampling, a parabola and Newton
refinement, its gradient from the envelope theorem.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from planner.curves import bernstein, geometry
from planner.curves.bernstein import binomial, dynamics_tensors

SPEED_FLOOR_M_S = 0.2  # lower speed bound whenever the turn rate is bounded


@dataclass(frozen=True)
class Dynamics:
    """Speed and turn-rate constraint rows for degree ``n`` at hull degree ``m``."""

    degree: int
    hull_degree: int
    v_min_m_s: float
    v_max_m_s: float
    omega_max_rad_s: float | None
    margin: float = 1e-4  # relative; the solver aims inside the limits so the certificate holds
    q: np.ndarray = field(init=False, repr=False)
    s: np.ndarray = field(init=False, repr=False)
    # q and s flattened for the row evaluations, and the row coefficients (c0, cv, cc) of rows()
    _q2: np.ndarray = field(init=False, repr=False, compare=False)
    _s2: np.ndarray = field(init=False, repr=False, compare=False)
    _st2: np.ndarray = field(init=False, repr=False, compare=False)
    _blocks: tuple[np.ndarray, np.ndarray, np.ndarray] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        q, s = dynamics_tensors(self.degree, self.hull_degree)
        object.__setattr__(self, "q", q)
        object.__setattr__(self, "s", s)
        k, n1, _ = q.shape
        object.__setattr__(self, "_q2", q.reshape(k * n1, n1))
        object.__setattr__(self, "_s2", s.reshape(k * n1, n1))
        object.__setattr__(self, "_st2", s.transpose(0, 2, 1).reshape(k * n1, n1))
        # per-row coefficients of g = c0 + cv V2 + cc cross, in the order documented in rows()
        scale = 1.0 / self.v_max_m_s**2
        c0 = [np.full(k, (self.v_max_m_s * (1 - self.margin)) ** 2 * scale)]
        cv = [np.full(k, -scale)]
        cc = [np.zeros(k)]
        # With a turn-rate limit, V^2 stays above a small floor (docs/maths.md#flat-outputs-speed-and-turn-rate): the rational hull of
        # omega needs positive weights, and a vehicle that stops has no heading for its camera.
        v_floor = max(self.v_min_m_s, SPEED_FLOOR_M_S if self.omega_max_rad_s is not None else 0.0)
        if v_floor > 0:
            c0.append(np.full(k, -((v_floor * (1 + self.margin)) ** 2) * scale))
            cv.append(np.full(k, scale))
            cc.append(np.zeros(k))
        omega = self._turn_limit
        if omega is not None:
            w = omega * (1 - self.margin)
            cscale = scale / max(omega, 1e-9)
            for sign in (1.0, -1.0):
                c0.append(np.zeros(k))
                cv.append(np.full(k, w * cscale))
                cc.append(np.full(k, -sign * cscale))
        object.__setattr__(self, "_blocks", (np.concatenate(c0), np.concatenate(cv), np.concatenate(cc)))

    def v2_and_cross(self, cpts: np.ndarray, duration_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Control points of V^2 (m^2/s^2) and of the cross product (m^2/s^3), ``(M + 1,)``."""
        px, py = cpts[:, 0], cpts[:, 1]
        v2 = (np.einsum("kab,a,b->k", self.q, px, px) + np.einsum("kab,a,b->k", self.q, py, py)) / duration_s**2
        cross = np.einsum("kab,a,b->k", self.s, px, py) / duration_s**3
        return v2, cross

    def rows(self, cpts: np.ndarray, duration_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Constraint values ``g >= 0`` (scaled to order 1), ``dg/dP`` ``(r, n + 1, 2)``, ``dg/dt_f`` ``(r,)``.

        Row blocks of ``M + 1`` rows each: ``v_max^2 - V2_k``; ``V2_k - v_floor^2`` (when
        there is a floor); ``w V2_k - cross_k`` and ``w V2_k + cross_k`` (turn rate).
        Every block is ``c0 + cv V2_k + cc cross_k``, so all rows come from one
        evaluation of V2 and cross. This is the readable form; the solver
        evaluates the same rows as quadratic forms in its variables
        (:meth:`in_variables`), and a test holds the two equal.
        """
        c0, cv, cc = self._blocks
        k, n1 = self.q.shape[0], self.q.shape[1]
        px, py = cpts[:, 0], cpts[:, 1]
        tf = duration_s
        qx = (self._q2 @ px).reshape(k, n1)
        qy = (self._q2 @ py).reshape(k, n1)
        v2 = (qx @ px + qy @ py) / tf**2
        dv2 = np.empty((k, n1, 2))
        dv2[:, :, 0] = qx
        dv2[:, :, 1] = qy
        dv2 *= 2.0 / tf**2
        blocks = len(c0) // k
        values = c0 + cv * np.tile(v2, blocks)
        grads = cv[:, None, None] * np.tile(dv2, (blocks, 1, 1))
        dts = cv * np.tile(-2.0 * v2 / tf, blocks)
        if self._has_turn:
            sy = (self._s2 @ py).reshape(k, n1)
            sx = (self._st2 @ px).reshape(k, n1)
            cross = (sy @ px) / tf**3
            dcross = np.empty((k, n1, 2))
            dcross[:, :, 0] = sy
            dcross[:, :, 1] = sx
            dcross /= tf**3
            values += cc * np.tile(cross, blocks)
            grads += cc[:, None, None] * np.tile(dcross, (blocks, 1, 1))
            dts += cc * np.tile(-3.0 * cross / tf, blocks)
        return values, grads, dts

    @property
    def _turn_limit(self) -> float | None:
        """The turn-rate limit (rad/s) when there are turn-rate rows: a limit, and degree >= 2."""
        return self.omega_max_rad_s if self.degree >= 2 else None

    @property
    def _has_turn(self) -> bool:
        return self._turn_limit is not None

    def in_variables(self, a: np.ndarray, b: np.ndarray) -> DynamicsInZ:
        """These rows as functions of solver variables ``z`` with ``vec(P) = a @ z + b`` (see :class:`DynamicsInZ`)."""
        k, n1, _ = self.q.shape
        eye = np.eye(2)
        qf = np.einsum("kab,de->kadbe", self.q, eye).reshape(k, 2 * n1, 2 * n1)
        forms = [qf]
        if self._has_turn:
            sf5 = np.zeros((k, n1, 2, n1, 2))
            sf5[:, :, 0, :, 1] = self.s  # Px^T S Py
            sf = sf5.reshape(k, 2 * n1, 2 * n1)
            forms.append(0.5 * (sf + sf.transpose(0, 2, 1)))
        m = np.concatenate(forms)  # (f k, 2 n1, 2 n1), symmetric
        h = np.einsum("ip,kij,jq->kpq", a, m, a, optimize=True)
        lin = 2.0 * np.einsum("ip,kij,j->kp", a, m, b, optimize=True)
        const = np.einsum("i,kij,j->k", b, m, b, optimize=True)
        c0, cv, cc = self._blocks
        blocks = len(c0) // k
        return DynamicsInZ(
            k=k, nz=a.shape[1], h2=np.ascontiguousarray(h.reshape(-1, a.shape[1])), lin=lin, const=const,
            c0=c0, cv=cv.reshape(blocks, k), cc=cc.reshape(blocks, k), turn=self._has_turn,
        )


@dataclass(frozen=True)
class DynamicsInZ:
    """:meth:`Dynamics.rows` composed with the affine layout: quadratic forms in ``z``.

    ``V2_k = z^T H_k z + h_k . z + e_k`` (and the same for the cross product),
    so the values and the Jacobian of every row come from one matrix-vector
    product: ``grad_k = 2 H_k z + h_k`` and ``V2_k = (grad_k + h_k) . z / 2 + e_k``.
    """

    k: int
    nz: int
    h2: np.ndarray  # (f k nz, nz): the stacked H_k, V^2 first then the cross product
    lin: np.ndarray  # (f k, nz)
    const: np.ndarray  # (f k,)
    c0: np.ndarray  # (r,)
    cv: np.ndarray  # (blocks, k)
    cc: np.ndarray  # (blocks, k)
    turn: bool

    def at_duration(self, duration_s: float) -> FixedDurationRows:
        """The rows for one fixed ``t_f``: each row is then a single quadratic form in ``z``."""
        tf = duration_s
        k = self.k
        h = self.h2.reshape(-1, self.nz, self.nz)
        scale_v = self.cv / tf**2  # (blocks, k)
        h_rows = scale_v[:, :, None, None] * h[None, :k]
        lin = scale_v[:, :, None] * self.lin[None, :k]
        const = self.c0.reshape(scale_v.shape) + scale_v * self.const[None, :k]
        if self.turn:
            scale_c = self.cc / tf**3
            h_rows = h_rows + scale_c[:, :, None, None] * h[None, k:]
            lin = lin + scale_c[:, :, None] * self.lin[None, k:]
            const = const + scale_c * self.const[None, k:]
        return FixedDurationRows(
            nz=self.nz, h2=np.ascontiguousarray(h_rows.reshape(-1, self.nz)), lin=lin.reshape(-1, self.nz),
            const=const.ravel(),
        )

    def rows(self, zp: np.ndarray, duration_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Values ``(r,)``, Jacobian ``(r, nz)`` and ``d/dt_f`` ``(r,)`` of the rows, ``zp`` the point variables."""
        k, tf = self.k, duration_s
        grad = 2.0 * (self.h2 @ zp).reshape(-1, self.nz) + self.lin
        val = 0.5 * ((grad + self.lin) @ zp) + self.const
        inv2 = 1.0 / (tf * tf)
        v2, dv2 = val[:k] * inv2, grad[:k] * inv2
        values = self.c0 + (self.cv * v2).ravel()
        jac = self.cv[:, :, None] * dv2
        dts = (self.cv * (-2.0 / tf) * v2).ravel()
        if self.turn:
            inv3 = inv2 / tf
            cross, dcross = val[k:] * inv3, grad[k:] * inv3
            values += (self.cc * cross).ravel()
            jac = jac + self.cc[:, :, None] * dcross
            dts += (self.cc * (-3.0 / tf) * cross).ravel()
        return values, jac.reshape(-1, self.nz), dts


@dataclass(frozen=True)
class FixedDurationRows:
    """Every dynamics row at a fixed ``t_f`` as ``g_r = z^T H_r z + h_r . z + e_r`` (three array operations)."""

    nz: int
    h2: np.ndarray  # (r nz, nz)
    lin: np.ndarray  # (r, nz)
    const: np.ndarray  # (r,)

    def rows(self, zp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Values ``(r,)`` and Jacobian ``(r, nz)``."""
        jac = 2.0 * (self.h2 @ zp).reshape(-1, self.nz) + self.lin
        return 0.5 * ((jac + self.lin) @ zp) + self.const, jac


@dataclass(frozen=True)
class Clearance:
    """Obstacle clearance rows: one per obstacle, ``min_t dist - safety >= 0`` (scaled by 1/10 m).

    ``outside`` holds the convex parts of a polygon area's box that are not the area: one row
    per part, ``min_t dist >= 0`` (the area's edge needs no safety distance, as a rectangle's
    does not), the same rows the certificate's in-area check bounds.
    """

    degree: int
    circles: np.ndarray  # (k, 3)
    polygons: tuple[np.ndarray, ...]
    safety_m: float
    outside: tuple[np.ndarray, ...] = ()
    samples: int = 129
    minima: int = 2  # circle rows per obstacle: its lowest local minima of the distance
    margin_m: float = 5e-3  # the solver aims this far outside so the certificate holds
    basis: np.ndarray = field(init=False, repr=False)
    s_grid: np.ndarray = field(init=False, repr=False)

    SCALE = 0.1

    def __post_init__(self) -> None:
        s = np.linspace(0.0, 1.0, self.samples)
        object.__setattr__(self, "s_grid", s)
        object.__setattr__(self, "basis", bernstein.basis_matrix(self.degree, s))

    @property
    def count(self) -> int:
        return len(self.circles) + len(self.polygons) + len(self.outside)

    def rows(self, cpts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Values ``(k,)`` and gradients ``(k, n + 1, 2)`` w.r.t. the control points."""
        values = []
        grads = []
        if len(self.circles):
            d, g = circle_min_distance(cpts, self.circles, basis=self.basis, s_grid=self.s_grid, minima=self.minima)
            value = (d - (self.circles[:, 2] + self.safety_m + self.margin_m)[:, None]).ravel() * self.SCALE
            grad = g.reshape(-1, *cpts.shape) * self.SCALE
            if not self.polygons and not self.outside:
                return value, grad
            values.append(value)
            grads.append(grad)
        for poly in self.polygons:
            dp, gp = polygon_min_distance(cpts, poly, basis=self.basis, s_grid=self.s_grid)
            values.append(np.array([dp - self.safety_m - self.margin_m]) * self.SCALE)
            grads.append(gp[None] * self.SCALE)
        for part in self.outside:
            dp, gp = polygon_min_distance(cpts, part, basis=self.basis, s_grid=self.s_grid)
            values.append(np.array([dp - self.margin_m]) * self.SCALE)
            grads.append(gp[None] * self.SCALE)
        if not values:
            return np.zeros(0), np.zeros((0, *cpts.shape))
        return np.concatenate(values), np.concatenate(grads)


@lru_cache(maxsize=64)
def bernstein_to_power(n: int) -> np.ndarray:
    """``(n + 1, n + 1)`` matrix M with power coefficients ``a = M @ P`` (``C(s) = sum_k a_k s^k``)."""
    k = np.arange(n + 1)[:, None]
    i = np.arange(n + 1)[None, :]
    m = np.where(k >= i, (-1.0) ** (k - i) * binomial(n, k) * binomial(k, i), 0.0)
    m.setflags(write=False)
    return m


def circle_min_distance(
    cpts: np.ndarray, circles: np.ndarray, *, basis: np.ndarray, s_grid: np.ndarray, minima: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """The ``minima`` lowest local minima over ``s`` of ``|C(s) - c|`` per circle centre, lowest first.

    Returns distances ``(k, minima)`` and gradients ``(k, minima, n + 1, 2)``.
    Each minimum is bracketed on ``s_grid``, placed by the parabola through
    the three samples around it and polished by one Newton step on
    ``f(s) = |C(s) - c|^2`` (the curve and its derivatives in power form),
    kept within one sample of the bracket; by the envelope theorem the
    gradient is ``u(s*) b_i(s*)`` with ``u`` the unit vector from the
    centre to the curve. On the thesis's curves the value is within 0.1 mm of
    the true minimum (the solver aims 5 mm outside; the certificate bounds the
    clearance rigorously by subdivision).

    A path that wraps round an obstacle touches it at several places; one
    row per local minimum keeps every touch a smooth constraint, where a
    single global-minimum row would jump between them. With fewer local
    minima than ``minima`` the spare rows hold the distance at the farthest
    samples: true constraints too, and far from active.
    """
    n = cpts.shape[0] - 1
    k = len(circles)
    samples = len(s_grid)
    centres = circles[:, :2]
    pts = basis @ cpts  # (S, 2)
    d2 = (pts[:, 0] - centres[:, 0:1]) ** 2 + (pts[:, 1] - centres[:, 1:2]) ** 2  # (k, S)
    h = s_grid[1] - s_grid[0]
    lo, hi = 0.0, 1.0
    if minima == 1:
        idx = d2.argmin(axis=1)
        at = idx + np.arange(k) * samples
        centre = centres
    else:
        rise = np.diff(d2, axis=1) > 0.0  # (k, S - 1): d2 grows from sample i to i + 1
        is_min = np.ones(d2.shape, dtype=bool)
        is_min[:, 1:] &= ~rise  # not above the sample before
        is_min[:, :-1] &= rise  # below the sample after
        top = 2.0 * float(d2.max()) + 1.0  # spare rows: the farthest samples, which stay inactive
        idx = np.argsort(np.where(is_min, d2, top - d2), axis=1)[:, :minima].ravel()
        at = idx + np.repeat(np.arange(k) * samples, minima)
        centre = np.repeat(centres, minima, axis=0)
    # parabola through three samples around the best one, then one Newton step on
    # f'(s) = 2 (C - c) . C'; both kept within one sample of the best sample
    inner = np.minimum(np.maximum(idx, 1), samples - 2)
    three = d2.ravel()[(at + (inner - idx))[:, None] + np.arange(-1, 2)]  # (k s, 3)
    curv = three[:, 0] - 2.0 * three[:, 1] + three[:, 2]
    s0 = s_grid[idx]
    s = s_grid[inner] + 0.5 * h * (three[:, 0] - three[:, 2]) / np.where(curv > 0.0, curv, np.inf)
    ev = (s[:, None] ** np.arange(n + 1)) @ (_power_derivatives(n) @ cpts).reshape(3, n + 1, 2)  # C, C', C''
    c = ev[0] - centre
    fp = (c * ev[1]).sum(axis=1)
    fpp = (ev[1] * ev[1] + c * ev[2]).sum(axis=1)
    s = np.minimum(np.maximum(s - fp / np.where(fpp > 1e-12, fpp, np.inf), np.maximum(s0 - h, lo)), np.minimum(s0 + h, hi))
    b = bernstein.basis_matrix(n, s)  # (k * minima, n + 1)
    c = b @ cpts - centre
    d2_s = (c * c).sum(axis=1)
    worse = d2_s > d2.ravel()[at]  # keep the best sample if the polish did not improve on it
    if worse.any():
        s = np.where(worse, s0, s)
        b = bernstein.basis_matrix(n, s)
        c = b @ cpts - centre
        d2_s = (c * c).sum(axis=1)
    dist = np.sqrt(d2_s)
    unit = c / np.maximum(dist, 1e-12)[:, None]
    grad = b[:, :, None] * unit[:, None, :]
    return dist.reshape(k, minima), grad.reshape(k, minima, n + 1, 2)


@lru_cache(maxsize=64)
def _power_derivatives(n: int) -> np.ndarray:
    """``(3 (n + 1), n + 1)``: power coefficients of C, C' and C'' (zero padded) from the control points."""
    m = bernstein_to_power(n)
    k = np.arange(n + 1, dtype=float)
    d1 = np.zeros_like(m)
    d1[:-1] = k[1:, None] * m[1:]
    d2 = np.zeros_like(m)
    d2[:-2] = (k[2:] * (k[2:] - 1))[:, None] * m[2:]
    out = np.concatenate([m, d1, d2])
    out.setflags(write=False)
    return out


_ZOOM_POINTS = 17  # samples per bracket and round: a bracket shrinks 8-fold a round
_ZOOM_ROUNDS = 4  # from two grid steps (1/64 of s) to 4e-6 of s


def polygon_min_distance(
    cpts: np.ndarray, polygon: np.ndarray, *, basis: np.ndarray, s_grid: np.ndarray
) -> tuple[float, np.ndarray]:
    """Minimum signed distance from the curve to a convex polygon and its gradient ``(n + 1, 2)``.

    Negative when the curve enters the polygon (then it is minus the deepest
    penetration, which still gives the solver a direction out). The distance
    has kinks where the nearest feature switches between an edge and a vertex,
    so every sampled local minimum within one sample step of the best is
    refined on its neighbouring interval by a zoom that needs no smoothness
    (all brackets sampled at once, each shrunk round its best sample); the
    gradient is the envelope-theorem one at the best.
    """
    n = cpts.shape[0] - 1
    pts = basis @ cpts
    sd = geometry.polygon_signed_distance(pts, polygon)
    step = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).max())
    left = np.concatenate([[np.inf], sd[:-1]])
    right = np.concatenate([sd[1:], [np.inf]])
    local = np.nonzero((sd <= left) & (sd <= right) & (sd <= sd.min() + step))[0]
    best_s, best_d = float(s_grid[int(sd.argmin())]), float(sd.min())
    last = len(s_grid) - 1
    cand = local[:8]  # a handful of candidate minima, refined together
    if len(cand):
        lo = s_grid[np.maximum(cand - 1, 0)]
        hi = s_grid[np.minimum(cand + 1, last)]
        u = np.linspace(0.0, 1.0, _ZOOM_POINTS)
        rows = np.arange(len(cand))
        for _ in range(_ZOOM_ROUNDS):  # each round samples every bracket and shrinks it round its best
            ss = lo[:, None] + (hi - lo)[:, None] * u
            f = geometry.polygon_signed_distance(bernstein.evaluate(cpts, ss.ravel()), polygon).reshape(ss.shape)
            k = f.argmin(axis=1)
            if f[rows, k].min() < best_d:
                at = int(f[rows, k].argmin())
                best_s, best_d = float(ss[at, k[at]]), float(f[at, k[at]])
            width = (hi - lo) / (_ZOOM_POINTS - 1)
            centre = ss[rows, k]
            lo, hi = np.maximum(centre - width, lo), np.minimum(centre + width, hi)
    p = bernstein.evaluate(cpts, np.array([best_s]))
    grad_pt = _polygon_distance_gradient(p[0], polygon)
    bvec = bernstein.basis_matrix(n, np.array([best_s]))[0]
    return best_d, bvec[:, None] * grad_pt[None, :]


def _polygon_distance_gradient(point: np.ndarray, polygon: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """Gradient of the signed distance to a convex polygon at one point (central differences).

    The signed distance is 1-Lipschitz and piecewise smooth; central
    differences of this cheap closed form are exact to O(eps^2) away from the
    medial axis.
    """
    offsets = np.array([[eps, 0.0], [-eps, 0.0], [0.0, eps], [0.0, -eps]])
    f = geometry.polygon_signed_distance(point[None] + offsets, polygon)
    return np.array([f[0] - f[1], f[2] - f[3]]) / (2 * eps)
