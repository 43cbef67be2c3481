"""The barriers of the safety filter (smc.safety): the backup manoeuvre's loiter circles,
the geofence and no-fly polygons, and each barrier's value h and row A u >= b.

Everything here is geometry, vectorised over steps and vehicles; the QP that meets the rows
is smc.safety.qp.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from smc.domain import Region
from smc.scenario import SafetySpec
from smc.vehicles import Limits, Model

if TYPE_CHECKING:
    from matplotlib.path import Path as MplPath

TOL = 1e-9  # a barrier row is broken if short by more than this (length/s)


class Barriers:
    """The barriers of N vehicles of one model: pairs kept `min_separation` apart in 3D,
    each vehicle inside the convex geofence and out of the no-fly polygons, all built on
    the backup manoeuvre (clockwise at the full rate omega_b; the point mass stops)."""

    def __init__(self, spec: SafetySpec, region: Region, model: Model, limits: Limits,
                 dt: float, climb_rate: float):
        self.spec = spec
        self.region = region
        self.model = Model(model)
        self.limits = limits
        self.dt = float(dt)
        self.climb_rate = float(climb_rate)
        self.D = spec.min_separation
        self.gamma = spec.gamma
        if self.model == Model.POINT:
            self.omega_b, self.r_max = math.inf, 0.0  # the backup: stop (r = 0, c = p)
        else:
            if limits.w_min >= 0:
                raise ValueError("safety filter: the backup manoeuvre turns clockwise, "
                                 f"but the smallest turn rate is {limits.w_min} >= 0")
            self.omega_b = -limits.w_min
            self.r_max = limits.v_max / self.omega_b
        self.fence = _fence(spec, region, self.r_max + spec.margin)  # (normals, offsets)
        self.no_fly = [np.asarray(z.polygon, dtype=float) for z in spec.no_fly]
        from matplotlib.path import Path as MplPath  # matplotlib (~0.3 s): with the filter

        self._no_fly_paths = [MplPath(p) for p in self.no_fly]

    def n_rows(self, n: int) -> int:
        pairs = n * (n - 1) // 2 if self.D > 0 else 0
        fence = n * len(self.fence[1]) if self.fence is not None else 0
        return pairs + fence + n * len(self.no_fly)

    def row_blocks(self, n: int) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """The rows of `rows` in order, in blocks of one kind ("pair", "fence" per edge,
        "no_fly" per zone): (kind, i1, i2), the vehicles of each row (the same twice for
        a one-vehicle row)."""
        blocks = []
        if self.D > 0 and n > 1:
            a, b = np.triu_indices(n, 1)
            blocks.append(("pair", a, b))
        edges = len(self.fence[1]) if self.fence is not None else 0
        for kind in ["fence"] * edges + ["no_fly"] * len(self.no_fly):
            blocks.append((kind, np.arange(n), np.arange(n)))
        return blocks

    def circles(self, p: np.ndarray, theta: np.ndarray, v0: np.ndarray):
        """The backup's loiter circles and how the inputs move them, vectorised.

        p (..., 2), theta, v0 (...) the speed a step starts with. Returns the centres c
        (..., 2), radii r (...), and c' = Gc u + gc, r' = gr . u + kr for inputs u:
        Gc (..., 2, 2), gc (..., 2), gr (..., 2), kr (...)."""
        shape = theta.shape
        e = np.stack([np.cos(theta), np.sin(theta)], axis=-1)
        e_r = np.stack([e[..., 1], -e[..., 0]], axis=-1)  # the heading turned right
        Gc, gc = np.zeros(shape + (2, 2)), np.zeros(shape + (2,))
        gr, kr = np.zeros(shape + (2,)), np.zeros(shape)
        if self.model == Model.POINT:  # c = p, c' = u
            Gc[:] = np.eye(2)
            return p.copy(), np.zeros(shape), Gc, gc, gr, kr
        wb = self.omega_b
        if self.model == Model.DUBINS1:
            # the speed is an input: r = v_max / omega_b (a slower circle lies inside it),
            # c' = (v + r omega) e, zero for the backup (v_max, -omega_b)
            r = np.full(shape, self.r_max)
            Gc[..., 0], Gc[..., 1] = e, r[..., None] * e
        else:
            # the speed is a state, u = (v at the step's end, omega): r = v0 / omega_b,
            # c' = v0 (1 + omega / omega_b) e + (v - v0) / (dt omega_b) e_R
            v0 = np.clip(v0, self.limits.v_min, self.limits.v_max)
            r = v0 / wb
            k = 1.0 / (self.dt * wb)
            Gc[..., 0], Gc[..., 1] = k * e_r, (v0 / wb)[..., None] * e
            gc = v0[..., None] * e - (k * v0)[..., None] * e_r
            gr[..., 0], kr = k, -k * v0
        return p + r[..., None] * e_r, r, Gc, gc, gr, kr

    def rows(self, p: np.ndarray, theta: np.ndarray, v0: np.ndarray, z: np.ndarray,
             zdot: np.ndarray, apart: np.ndarray | None = None):
        """Barrier rows A u >= b for steps of N vehicles, vectorised over steps.

        p: (T, N, 2) positions, theta, v0: (T, N) headings and speeds the steps start
        with, z, zdot: (T, N) altitudes and climb rates, mission frame; apart (T, P):
        pairs whose vertical separation stays >= min_separation (`altitudes`; default:
        those that are so far apart now and not closing). Returns A (T, R, N, 2) and
        b (T, R): row r asks sum_i A[r, i] . u_i >= b[r], in length/s.
        """
        return self._barriers(p, theta, v0, z, zdot, apart)[:2]

    def values(self, p: np.ndarray, theta: np.ndarray, v0: np.ndarray, z: np.ndarray):
        """The barriers h (T, R) themselves, in `rows` order (>= 0: safe; for checks)."""
        return self._barriers(p, theta, v0, z, np.zeros_like(z))[2]

    def _barriers(self, p, theta, v0, z, zdot, apart=None):
        T, N = theta.shape
        c, r, Gc, gc, gr, kr = self.circles(p, theta, v0)
        m = self.spec.margin
        A_parts, b_parts, h_parts = [], [], []
        if self.D > 0 and N > 1:
            i, j = np.triu_indices(N, 1)
            dc = c[:, i] - c[:, j]  # (T, P, 2)
            dz = z[:, i] - z[:, j]
            dist = np.maximum(np.linalg.norm(dc, axis=-1), 1e-9)
            nrm = dc / dist[..., None]
            g = dist - r[:, i] - r[:, j] - m  # the discs' gap less the margin
            h = g * np.abs(g) + dz ** 2 - self.D ** 2
            # h' = 2 |g| g' + 2 dz dz', g' = n . (c_i' - c_j') - r_i' - r_j'; the row is
            # divided by 2 max(|g|, 1) (well scaled; at g = 0 only the climbs are in it)
            k = 2.0 * np.maximum(np.abs(g), 1.0)
            w = 2.0 * np.abs(g) / k
            P = np.arange(len(i))
            A = np.zeros((T, len(i), N, 2))
            A[:, P, i] = w[..., None] * (np.einsum("tpa,tpab->tpb", nrm, Gc[:, i]) - gr[:, i])
            A[:, P, j] = -w[..., None] * (np.einsum("tpa,tpab->tpb", nrm, Gc[:, j])
                                          + gr[:, j])
            const = w * (np.einsum("tpa,tpa->tp", nrm, gc[:, i] - gc[:, j])
                         - kr[:, i] - kr[:, j])
            dzdot = zdot[:, i] - zdot[:, j]
            b = (-self.gamma * h - 2 * dz * dzdot) / k - const
            # vertically at least D apart from now on: safe whatever either does, so the
            # row is left out (else the barrier would turn them for nothing)
            if apart is None:
                apart = (np.abs(dz) >= self.D) & (dz * dzdot >= 0)
            A[apart] = 0.0
            b[apart] = -1.0
            A_parts.append(A)
            b_parts.append(b)
            h_parts.append(np.where(apart, np.inf, h))
        V = np.arange(N)
        zones = []
        if self.fence is not None:
            normals, offsets = self.fence  # inward, h = n . c - o - r - margin per edge
            for n_e, o_e in zip(normals, offsets, strict=True):
                zones.append((c @ n_e - o_e, np.broadcast_to(n_e, c.shape)))
        for poly, path in zip(self.no_fly, self._no_fly_paths, strict=True):
            d, away = _outside_distance(c, poly, path)  # signed, positive outside
            zones.append((d, away))
        for d, n_in in zones:
            h = d - r - m
            A = np.zeros((T, N, N, 2))
            A[:, V, V] = np.einsum("tna,tnab->tnb", n_in, Gc) - gr
            const = np.einsum("tna,tna->tn", n_in, gc) - kr
            A_parts.append(A)
            b_parts.append(-self.gamma * h - const)
            h_parts.append(h)
        if not A_parts:
            return np.zeros((T, 0, N, 2)), np.zeros((T, 0)), np.zeros((T, 0))
        return tuple(np.concatenate(x, axis=1) for x in (A_parts, b_parts, h_parts))

    def broken(self, A: np.ndarray, b: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Per step: does u (T, N, 2) break any barrier row?"""
        if A.shape[1] == 0:
            return np.zeros(A.shape[0], dtype=bool)
        lhs = np.einsum("trnb,tnb->tr", A, u)
        return ~(lhs >= b - TOL).all(axis=1)  # NaN anywhere: broken, never waved through

    def backup(self, v0: np.ndarray) -> np.ndarray:
        """The backup manoeuvre's inputs (N, 2) for vehicles at speeds v0 (N,): clockwise
        at the full rate holding the speed (DUBINS2), at full speed (DUBINS1, whose circle
        r = v_max / omega_b is), or stopped (the point mass). It keeps every barrier where
        it is, so it is the answer when the QP has none."""
        v0 = np.asarray(v0, dtype=float)
        if self.model == Model.POINT:
            return np.zeros((len(v0), 2))
        v = np.clip(v0, self.limits.v_min, self.limits.v_max)
        if self.model == Model.DUBINS1:
            v = np.full(len(v0), self.limits.v_max)
        return np.column_stack([v, np.full(len(v0), -self.omega_b)])

    def altitudes(self, z0: np.ndarray, z_target: np.ndarray, t: np.ndarray):
        """Predicted altitude and climb rate of each vehicle at times t after now: straight
        to its layer at the climb-rate limit; and, per pair, whether its vertical
        separation stays >= min_separation from each time on. Returns z, zdot (len(t), N)
        and apart (len(t), P), pairs in np.triu_indices order."""
        z0, z_target = np.asarray(z0, float), np.asarray(z_target, float)
        dz = z_target - z0
        reach = np.abs(dz) / self.climb_rate
        rate = np.sign(dz) * self.climb_rate

        def at(k, tau):  # altitude of vehicles k at times tau (same shape)
            return np.where(tau < reach[k], z0[k] + rate[k] * tau, z_target[k])

        tt = np.asarray(t, float)
        n = np.arange(len(z0))
        z = at(n, tt[:, None])
        zdot = np.where(tt[:, None] < reach, rate, 0.0)
        # a pair's dz is piecewise linear with kinks where either reaches its layer: its
        # smallest size from t on is at t or at one of those later times, unless it changes
        # sign (passing through zero) on the way
        i, j = np.triu_indices(len(z0), 1)
        now = np.broadcast_to(tt[:, None], (len(tt), len(i)))
        gaps = np.stack([at(i, c) - at(j, c) for c in
                         (now, np.maximum(now, reach[i]), np.maximum(now, reach[j]))])
        same_sign = (np.sign(gaps) == np.sign(gaps[0])).all(axis=0)
        apart = same_sign & (np.abs(gaps).min(axis=0) >= self.D)
        return z, zdot, apart


def fence_polygon(spec: SafetySpec, region: Region) -> np.ndarray | None:
    """The geofence's vertices (for plots and checks), or None."""
    if spec.geofence:
        return np.asarray(spec.geofence, dtype=float)
    if spec.geofence_margin is not None:
        m = spec.geofence_margin
        x0, x1, y0, y1 = region.x_min - m, region.x_max + m, region.y_min - m, region.y_max + m
        return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    return None


def min_distance_to_polygon(x, y, poly) -> np.ndarray:
    """Signed distance (positive outside) of points to a polygon, for checks and reports."""
    q = np.stack([np.asarray(x, float), np.asarray(y, float)], axis=-1)
    poly = np.asarray(poly, dtype=float)
    from matplotlib.path import Path as MplPath

    return _outside_distance(q, poly, MplPath(poly))[0]


def min_pair_distance(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """The smallest 3D distance between any two vehicles at each time; arrays (T, N)."""
    N = x.shape[1]
    if N < 2:
        return np.full(x.shape[0], math.inf)
    i, j = np.triu_indices(N, 1)
    d = np.sqrt((x[:, i] - x[:, j]) ** 2 + (y[:, i] - y[:, j]) ** 2 + (z[:, i] - z[:, j]) ** 2)
    return d.min(axis=1)


def _fence(spec: SafetySpec, region: Region, rho: float):
    """The convex geofence as half-planes n_e . x >= o_e (inward unit normals (E, 2),
    offsets (E,)); None without a fence. It must hold a disc of radius rho (the largest
    loiter circle and the margin), or no vehicle could fly the backup inside it."""
    poly = fence_polygon(spec, region)
    if poly is None:
        return None
    area2 = np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
    if area2 < 0:
        poly = poly[::-1]  # counter-clockwise: the left normal points inward
    edge = np.roll(poly, -1, axis=0) - poly
    nrm = np.column_stack([-edge[:, 1], edge[:, 0]]) / np.linalg.norm(edge, axis=1)[:, None]
    off = np.einsum("ea,ea->e", nrm, poly)
    # the largest disc inside (Chebyshev centre, an LP): max r, n_e . x - r >= o_e
    from scipy.optimize import linprog

    lp = linprog(c=[0.0, 0.0, -1.0], A_ub=np.column_stack([-nrm, np.ones(len(off))]),
                 b_ub=-off, bounds=[(None, None), (None, None), (0.0, None)])
    if not lp.success or -lp.fun < rho:
        inside = -lp.fun if lp.success else 0.0
        raise ValueError(f"geofence: its largest inner disc ({inside:.3g}) is smaller than "
                         f"the vehicles' loiter circle and margin ({rho:.3g})")
    return nrm, off


def _outside_distance(q: np.ndarray, poly: np.ndarray, path: MplPath):
    """Signed distance of points q (..., 2) to a polygon (positive outside) and the unit
    direction in which it grows (away from the nearest boundary point)."""
    a = poly
    e = np.roll(poly, -1, axis=0) - poly
    rel = q[..., None, :] - a  # (..., E, 2)
    s = np.clip(np.einsum("...ea,ea->...e", rel, e) / np.einsum("ea,ea->e", e, e), 0.0, 1.0)
    diff = rel - s[..., None] * e  # from the nearest point of each edge to q
    dist = np.linalg.norm(diff, axis=-1)
    k = dist.argmin(axis=-1)
    d = np.take_along_axis(dist, k[..., None], axis=-1)[..., 0]
    vec = np.take_along_axis(diff, k[..., None, None], axis=-2)[..., 0, :]
    inside = path.contains_points(q.reshape(-1, 2)).reshape(q.shape[:-1])
    sign = np.where(inside, -1.0, 1.0)
    nrm = sign[..., None] * vec / np.maximum(d, 1e-9)[..., None]
    return sign * d, nrm
