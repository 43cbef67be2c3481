"""The barriers of the safety filter (smc.safety): the backup manoeuvre's loiter circles,
the geofence and no-fly polygons, and each barrier's value h and row A u >= b.

Everything here is geometry, vectorised over steps and vehicles; the QP that meets the rows
is smc.safety.qp.
"""

from __future__ import annotations

import math

import numpy as np

from smc.domain import Region
from smc.geofence import fence_polygon
from smc.safety import kernel
from smc.scenario import SafetySpec
from smc.vehicles import Limits, Model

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
        # the kernel's arrays: fence half-planes, the zones' vertices end to end
        self._fence_n, self._fence_o = self.fence if self.fence is not None else \
            (np.zeros((0, 2)), np.zeros(0))
        self._polys = np.concatenate(self.no_fly) if self.no_fly else np.zeros((0, 2))
        self._poly_start = np.cumsum([0] + [len(z) for z in self.no_fly]).astype(np.int64)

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
        """The backup's loiter circles of vehicles at p (T, N, 2) heading theta at speed v0
        (T, N): centres c (T, N, 2) and radii r (T, N)."""
        f64 = np.float64
        lim = self.limits
        return kernel.circles(int(self.model), np.ascontiguousarray(p, dtype=f64),
                              np.ascontiguousarray(theta, dtype=f64),
                              np.ascontiguousarray(v0, dtype=f64), float(self.omega_b),
                              float(lim.v_min), float(lim.v_max), self.dt)

    def rows(self, p: np.ndarray, theta: np.ndarray, v0: np.ndarray, z: np.ndarray,
             zdot: np.ndarray, apart: np.ndarray | None = None):
        """Barrier rows A u >= b for steps of N vehicles, vectorised over steps.

        p: (T, N, 2) positions, theta, v0: (T, N) headings and speeds the steps start
        with, z, zdot: (T, N) altitudes and climb rates, mission frame; apart (T, P):
        pairs whose vertical separation stays >= min_separation (`altitudes`; default:
        those that are so far apart now and not closing). Returns A (T, R, N, 2) and
        b (T, R): row r asks sum_i A[r, i] . u_i >= b[r], in length/s.

        The backup's circle of a vehicle at p heading theta is c = p + r e_R (e_R the
        heading turned right), r = v0 / omega_b (DUBINS2), v_max / omega_b (DUBINS1), 0
        (the point mass, c = p); c' and r' are linear in the inputs, so each barrier h
        (pair: g |g| + dz^2 - D^2, g the discs' gap less the margin; fence edge and no-fly
        zone: the distance of c inside less r and the margin) gives one row of
        h' >= -gamma h (`kernel.barrier_rows`).
        """
        return self._barriers(p, theta, v0, z, zdot, apart)[:2]

    def values(self, p: np.ndarray, theta: np.ndarray, v0: np.ndarray, z: np.ndarray):
        """The barriers h (T, R) themselves, in `rows` order (>= 0: safe; for checks)."""
        return self._barriers(p, theta, v0, z, np.zeros_like(z))[2]

    def _barriers(self, p, theta, v0, z, zdot, apart=None):
        T, N = np.shape(theta)
        f64 = np.float64
        p, theta, v0, z, zdot = (np.ascontiguousarray(a, dtype=f64)
                                 for a in (p, theta, v0, z, zdot))
        if apart is None:
            i, j = np.triu_indices(N, 1)
            dz, dzdot = z[:, i] - z[:, j], zdot[:, i] - zdot[:, j]
            apart = (np.abs(dz) >= self.D) & (dz * dzdot >= 0)
        apart = np.ascontiguousarray(np.broadcast_to(apart, (T, N * (N - 1) // 2)))
        return kernel.barrier_rows(int(self.model), p, theta, v0, z, zdot, apart,
                                   *self.kernel_args)

    @property
    def kernel_args(self) -> tuple:
        """The barriers' parameters as `kernel.barrier_rows` takes them after the states."""
        lim = self.limits
        return (float(self.D), float(self.gamma), float(self.spec.margin), self.dt,
                float(self.omega_b), float(lim.v_min), float(lim.v_max), self._fence_n,
                self._fence_o, self._polys, self._poly_start)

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


def min_distance_to_polygon(x, y, poly) -> np.ndarray:
    """Signed distance (positive outside) of points to a polygon, for checks and reports."""
    x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
    d = kernel.outside_distances(np.ascontiguousarray(x.ravel()),
                                 np.ascontiguousarray(y.ravel()),
                                 np.ascontiguousarray(poly, dtype=float))
    return d.reshape(x.shape)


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
