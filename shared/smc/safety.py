"""Safety filter of the planner: a control-barrier-function QP (CBF-QP) per planner step.

SMC alone keeps vehicles apart only by their altitude layers (eq. 33). When vehicles share
a layer, or climb through each other's, this filter changes each step's command as little
as possible so that every pair stays `min_separation` apart in 3D, every vehicle inside the
geofence and out of the no-fly polygons.

Vehicle pairs: the barrier acts on a point a distance l ahead of each Dubins vehicle,
q = p + l e(theta), whose velocity q' = v e + l omega e_perp is linear in the inputs
(v, omega), so a QP over them can steer as well as slow. As |p_i - p_j|_xy >=
|q_i - q_j| - 2 l, h = max(0, |q_i - q_j| - 2 l - margin)^2 + dz^2 - D^2 >= 0 keeps a 3D
distance of at least D with `margin` to spare horizontally (for tracking error), and
vanishes for vehicles on layers at least D apart; the altitudes follow their predicted
climbs. Geofence (convex, corners rounded) and no-fly polygons: a fixed-wing vehicle cannot
stop, so the barrier is the distance left once it has turned back at full rate,
h = d - margin - R (1 - cos a) with a the heading's outward angle. Every step asks
h' >= -gamma h of every barrier, softened by a heavily weighted slack: with bounded inputs
a QP may have no exact answer, and the filter must always give one (FilterStats counts).

The QP is built once per team size with cvxpy parameters (DPP), so a solve only maps new
parameter values. It is solved only where the SMC command breaks a barrier (elsewhere the
command is already its solution), its input is kept for `period` while it stays safe, and
a horizon no step of which breaks a barrier is rolled out by the fused kernel as before.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from matplotlib.path import Path as MplPath

from smc.domain import Region
from smc.scenario import SafetySpec
from smc.vehicles import Limits, Model

log = logging.getLogger(__name__)

# Cost of a unit (length/s) of barrier violation, against ~1 for the whole command. With
# bounded inputs not every barrier can always be met; then vehicles and no-fly zones come
# before the geofence (measured on `crowded`: with equal weights two vehicles squeezed into
# a fence corner collided; with these the fence yields a few feet instead).
SLACK_WEIGHT = {"pair": 1e5, "no_fly": 1e5, "fence": 1e4}
# The keep-out barriers leave room to turn back at this many times the smallest turn radius:
# two vehicles side by side must both turn back in time without crossing, and at 1x a
# crowded mission's QPs had to choose between the fence and a pair (measured on `crowded`).
KEEP_OUT_TURN_FACTOR = 2.0
TOL = 1e-9  # a barrier row is broken if short by more than this (length/s)
HOLD_MARGIN = 0.2  # the QP asks this much more of each row (length/s), so its input stays
#                    safe for the next steps as the geometry moves


@dataclass
class FilterStats:
    """What the filter did: steps looked at, QPs solved, steps where even the QP had to
    break a barrier (slack > 0), and the time spent."""

    steps: int = 0
    solves: int = 0
    slack_steps: int = 0
    max_slack: float = 0.0
    failures: int = 0
    plans: int = 0
    filtered_plans: int = 0
    solve_times: deque = field(default_factory=lambda: deque(maxlen=10000))  # latest, in s


class SafetyFilter:
    """CBF-QP over the inputs of N vehicles: (v, omega) for the Dubins models, the velocity
    (u_x, u_y) for the point mass (l = 0 there: it is fully actuated)."""

    def __init__(self, spec: SafetySpec, region: Region, model: Model, limits: Limits,
                 dt: float, climb_rate: float):
        self.spec = spec
        self.region = region
        self.model = Model(model)
        self.limits = limits
        self.dt = float(dt)
        self.climb_rate = float(climb_rate)
        self.ell = 0.0 if self.model == Model.POINT else spec.lookahead
        self.D = spec.min_separation
        self.gamma = spec.gamma
        self.hold = max(1, int(round(spec.period / dt)))  # steps a QP's input is kept
        self.turn_radius = 0.0 if self.model == Model.POINT else limits.v_max / max(
            abs(limits.w_min), abs(limits.w_max))
        self.keep_out_radius = KEEP_OUT_TURN_FACTOR * self.turn_radius
        # corners rounded to rho = R + margin + s0: the level lines of the distance to the
        # fence are circles of radius sd round the inner corner, and their curvature 1 / sd
        # is capped at 1 / s0 only where sd < s0, i.e. further than R + margin from the
        # fence, where h > 0 whatever the heading
        self.fence_s0 = 0.5 * self.keep_out_radius
        self.fence_rho = self.keep_out_radius + spec.margin + self.fence_s0
        self.fence = _fence(spec, region, self.fence_rho)  # (inner polygon, its path) or None
        self.no_fly = [np.asarray(z.polygon, dtype=float) for z in spec.no_fly]
        self._no_fly_paths = [MplPath(p) for p in self.no_fly]
        lim = limits
        if self.model == Model.POINT:
            self._w = np.array([1.0, 1.0]) / lim.v_max
        else:
            self._w = np.array([1.0 / (lim.v_max - lim.v_min), 1.0 / (lim.w_max - lim.w_min)])
        self._qp: dict[int, tuple] = {}
        self.stats = FilterStats()

    # -- barriers ------------------------------------------------------------------------
    def n_rows(self, n: int) -> int:
        pairs = n * (n - 1) // 2 if self.D > 0 else 0
        fence = n if self.fence is not None else 0
        return pairs + fence + n * len(self.no_fly)

    def rows(self, p: np.ndarray, theta: np.ndarray, z: np.ndarray, zdot: np.ndarray):
        """Barrier rows A u >= b for steps of N vehicles, vectorised over steps.

        p: (T, N, 2) positions, theta: (T, N), z, zdot: (T, N) altitudes and climb rates,
        mission frame. Returns A (T, R, N, 2) and b (T, R): row r asks
        sum_i A[r, i] . u_i >= b[r], in length/s.
        """
        T, N = theta.shape
        c, s = np.cos(theta), np.sin(theta)
        G = np.empty((T, N, 2, 2))  # q' = G u
        if self.model == Model.POINT:
            G[:] = np.eye(2)
        else:
            G[..., 0, 0], G[..., 1, 0] = c, s
            G[..., 0, 1], G[..., 1, 1] = -self.ell * s, self.ell * c
        q = p + self.ell * np.stack([c, s], axis=-1)
        A_parts, b_parts = [], []
        if self.D > 0 and N > 1:
            i, j = np.triu_indices(N, 1)
            dq = q[:, i] - q[:, j]  # (T, P, 2)
            dz = z[:, i] - z[:, j]
            r = np.maximum(np.linalg.norm(dq, axis=-1), 1e-9)
            nrm = dq / r[..., None]
            gap = np.maximum(r - 2 * self.ell - self.spec.margin, 0.0)  # |dp_xy| - margin
            h = gap ** 2 + dz ** 2 - self.D ** 2
            # d/dt h = 2 gap (n . dq') + 2 dz dz' >= -gamma h, divided by max(2 gap, 1)
            scale = 1.0 / np.maximum(2 * gap, 1.0)
            A = np.zeros((T, len(i), N, 2))
            P = np.arange(len(i))
            a = (2 * gap * scale)[..., None] * nrm
            A[:, P, i] = np.einsum("tpa,tpab->tpb", a, G[:, i])
            A[:, P, j] = -np.einsum("tpa,tpab->tpb", a, G[:, j])
            dzdot = zdot[:, i] - zdot[:, j]
            b = (-self.gamma * h - 2 * dz * dzdot) * scale
            # layers at least D apart and not closing: safe whatever either does, so the
            # row is left out (else the barrier would slow their approach for nothing)
            apart = (np.abs(dz) >= self.D) & (dz * dzdot >= 0)
            A[apart] = 0.0
            b[apart] = -1.0
            A_parts.append(A)
            b_parts.append(b)
        V = np.arange(N)
        if self.fence is not None:
            # the fence with corners rounded to radius rho: one normal per vehicle, turning
            # continuously round a corner, so no two edges ask for opposite turns
            inner, path = self.fence
            sd, nrm, corner = _outside_distance(p, inner, path)
            # round a corner the level lines of d curve toward the vehicle: curvature 1 / sd
            kappa = np.where(corner & (sd > 0), 1.0 / np.maximum(sd, self.fence_s0), 0.0)
            A_f, b_f = self._keep_out(self.fence_rho - sd, nrm, c, s,
                                      self.keep_out_radius, kappa)
            A = np.zeros((T, N, N, 2))
            A[:, V, V] = A_f
            A_parts.append(A)
            b_parts.append(b_f)
        for poly, path in zip(self.no_fly, self._no_fly_paths, strict=True):
            d, nrm, corner = _outside_distance(p, poly, path)  # signed, positive outside
            # round an obstacle's corner the boundary curves away: curvature -1 / d
            kappa = np.where(corner & (d > 0), -1.0 / np.maximum(d, 1e-9), 0.0)
            A_z, b_z = self._keep_out(d, -nrm, c, s, self.keep_out_radius, kappa)
            A = np.zeros((T, N, N, 2))
            A[:, V, V] = A_z
            A_parts.append(A)
            b_parts.append(b_z)
        if not A_parts:
            return np.zeros((T, 0, N, 2)), np.zeros((T, 0))
        return np.concatenate(A_parts, axis=1), np.concatenate(b_parts, axis=1)

    def _keep_out(self, d, n_out, c, s, radius, kappa):
        """Rows keeping a vehicle at distance d (..., >= margin) from a boundary whose
        forbidden side is n_out (..., 2), headings cos c, sin s, the boundary's curvature
        kappa (..., 0 along an edge; the normal turns as the vehicle moves round a corner).

        A Dubins vehicle heading out at sin(a) = n_out . e can still turn back within
        R (1 - cos a), so h = d - margin - R (1 - cos a) for a > 0. With R twice the
        smallest turn radius, turning back at full rate makes h' >= 0 along an edge and
        round a corner of radius >= R, so the QP has an answer for one boundary alone. The
        point mass stops at once: h = d - margin. Returns coefficients (..., 2) and b."""
        if self.model == Model.POINT:
            h = d - self.spec.margin
            return -n_out, -self.gamma * h
        out = n_out[..., 0] * c + n_out[..., 1] * s  # sin a: heading's outward part
        across = -n_out[..., 0] * s + n_out[..., 1] * c  # n_out . e_perp
        sgn = np.where(across >= 0, 1.0, -1.0)  # turning against it takes the heading in
        pos = np.maximum(out, 0.0)
        h = d - self.spec.margin - radius * (1 - np.sqrt(np.maximum(1 - pos ** 2, 0)))
        # h' = -v sin a - R (sin a / cos a) d(sin a)/dt while heading out, with
        # d(sin a)/dt = kappa v cos^2 a + omega (n_out . e_perp) and cos a = |n_out . e_perp|
        A = np.stack([-out - radius * pos * np.abs(across) * kappa, -radius * pos * sgn], axis=-1)
        return A, -self.gamma * h

    def broken(self, A: np.ndarray, b: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Per step: does u (T, N, 2) break any barrier row?"""
        if A.shape[1] == 0:
            return np.zeros(A.shape[0], dtype=bool)
        lhs = np.einsum("trnb,tnb->tr", A, u)
        return (lhs < b - TOL).any(axis=1)

    # -- the QP --------------------------------------------------------------------------
    def solve(self, A: np.ndarray, b: np.ndarray, u_nom: np.ndarray, lo: np.ndarray,
              hi: np.ndarray) -> np.ndarray:
        """The input closest to u_nom (weighted) within [lo, hi] meeting A u >= b, rows
        softened by a heavily weighted slack so a crowded step still gets an answer.

        A: (R, N, 2), b: (R,), u_nom, lo, hi: (N, 2). Returns u (N, 2)."""
        N = u_nom.shape[0]
        prob, par = self._problem(N)
        i1, i2 = self._row_vehicles(N)
        R = len(b)
        C = np.concatenate([A[np.arange(R), i1], A[np.arange(R), i2]], axis=1)
        C[i1 == i2, 2:] = 0.0  # a one-vehicle row
        par["C"].value = C
        par["b"].value = b + HOLD_MARGIN
        par["u_nom"].value = u_nom.ravel()
        par["lo"].value = np.minimum(lo, hi).ravel()
        par["hi"].value = hi.ravel()
        t0 = time.perf_counter()
        try:
            prob.solve(solver="CLARABEL")
            ok = prob.status in ("optimal", "optimal_inaccurate")
        except Exception as e:  # a solver failure must not stop the planner
            ok = False
            if self.stats.failures == 0:
                log.warning("safety QP failed (%s); keeping the SMC command, clipped", e)
        dt = time.perf_counter() - t0
        st = self.stats
        st.solves += 1
        st.solve_times.append(dt)
        if not ok:
            st.failures += 1
            return np.clip(u_nom, lo, hi)
        slack = float(par["slack"].value.max()) if len(b) else 0.0
        if slack > 1e-6:
            st.slack_steps += 1
            st.max_slack = max(st.max_slack, slack)
        return np.clip(par["u"].value.reshape(N, 2), lo, hi)

    def warm_up(self, n: int) -> None:
        """Compile the QP of a team of n now (the first solve of a size canonicalises it)."""
        if self.n_rows(n) == 0:
            return
        R = self.n_rows(n)
        u = np.ones((n, 2))
        self.solve(np.zeros((R, n, 2)), np.full(R, -1.0), u, u - 1, u + 1)
        self.stats = FilterStats()

    def _row_vehicles(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The vehicles each barrier row of `rows` involves (the same twice for one)."""
        return self._row_layout(n)[:2]

    def _row_layout(self, n: int):
        """Vehicles of each row (i1, i2) and its slack weight, in `rows` order."""
        i1, i2, w = [], [], []
        if self.D > 0 and n > 1:
            a, b = np.triu_indices(n, 1)
            i1.append(a)
            i2.append(b)
            w.append(np.full(len(a), SLACK_WEIGHT["pair"]))
        kinds = ["fence"] * (self.fence is not None) + ["no_fly"] * len(self.no_fly)
        for kind in kinds:
            i1.append(np.arange(n))
            i2.append(np.arange(n))
            w.append(np.full(n, SLACK_WEIGHT[kind]))
        return np.concatenate(i1), np.concatenate(i2), np.concatenate(w)

    def _problem(self, n: int):
        """The QP of a team of n, built once (DPP): each barrier row is four coefficients
        (the inputs of its two vehicles) times those inputs, so a solve maps few values."""
        if n not in self._qp:
            import cvxpy as cp

            i1, i2, slack_w = self._row_layout(n)
            R = len(i1)
            u = cp.Variable(2 * n)
            slack = cp.Variable(R, nonneg=True)
            par = {"C": cp.Parameter((R, 4)), "b": cp.Parameter(R),
                   "u_nom": cp.Parameter(2 * n), "lo": cp.Parameter(2 * n),
                   "hi": cp.Parameter(2 * n)}
            U = cp.vstack([u[2 * i1], u[2 * i1 + 1], u[2 * i2], u[2 * i2 + 1]]).T  # (R, 4)
            lhs = cp.sum(cp.multiply(par["C"], U), axis=1)
            w = np.tile(self._w, n)
            cost = cp.sum_squares(cp.multiply(w, u - par["u_nom"])) + slack_w @ slack
            prob = cp.Problem(cp.Minimize(cost), [lhs + slack >= par["b"],
                                                  u >= par["lo"], u <= par["hi"]])
            assert prob.is_dcp(dpp=True)
            par["u"], par["slack"] = u, slack
            self._qp[n] = (prob, par)
        return self._qp[n]

    # -- altitudes -------------------------------------------------------------------------
    def altitudes(self, z0: np.ndarray, z_target: np.ndarray, t: np.ndarray):
        """Predicted altitude and climb rate of each vehicle at times t after now: straight
        to its layer at the climb-rate limit. Returns z, zdot of shape (len(t), N)."""
        dz = np.asarray(z_target, float) - np.asarray(z0, float)
        reach = np.abs(dz) / self.climb_rate
        tt = np.asarray(t, float)[:, None]
        climbing = tt < reach
        z = np.where(climbing, z0 + np.sign(dz) * self.climb_rate * tt, z_target)
        return z, np.where(climbing, np.sign(dz) * self.climb_rate, 0.0)


def _fence(spec: SafetySpec, region: Region, rho: float):
    """The convex geofence shrunk by rho (the rounded fence is it grown by a disc of rho),
    counter-clockwise, and its matplotlib Path; None without a fence."""
    poly = _fence_polygon(spec, region)
    if poly is None:
        return None
    area2 = np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
    if area2 < 0:
        poly = poly[::-1]  # counter-clockwise: the left normal points inward
    edge = np.roll(poly, -1, axis=0) - poly
    nrm = np.column_stack([-edge[:, 1], edge[:, 0]]) / np.linalg.norm(edge, axis=1)[:, None]
    off = np.einsum("ea,ea->e", nrm, poly) + rho  # the edges moved inward by rho
    prev = np.roll(np.arange(len(off)), 1)
    M = np.stack([nrm[prev], nrm], axis=1)  # vertex k: on edges k-1 and k
    inner = np.linalg.solve(M, np.stack([off[prev], off], axis=1)[..., None])[..., 0]
    e2 = np.roll(inner, -1, axis=0) - inner
    if (np.einsum("ea,ea->e", e2, edge) <= 0).any():
        raise ValueError(f"geofence: too small for the vehicles' turn radius {rho:.3g}")
    return inner, MplPath(inner)


def _fence_polygon(spec: SafetySpec, region: Region) -> np.ndarray | None:
    """The geofence's vertices (for plots and checks), or None."""
    if spec.geofence:
        return np.asarray(spec.geofence, dtype=float)
    if spec.geofence_margin is not None:
        m = spec.geofence_margin
        x0, x1, y0, y1 = region.x_min - m, region.x_max + m, region.y_min - m, region.y_max + m
        return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    return None


def _outside_distance(q: np.ndarray, poly: np.ndarray, path: MplPath):
    """Signed distance of points q (..., 2) to a polygon (positive outside), the unit
    direction in which it grows (away from the nearest boundary point), and whether that
    point is a vertex."""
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
    t = np.take_along_axis(s, k[..., None], axis=-1)[..., 0]
    return sign * d, nrm, (t <= 0.0) | (t >= 1.0)


def min_distance_to_polygon(x, y, poly) -> np.ndarray:
    """Signed distance (positive outside) of points to a polygon, for checks and reports."""
    q = np.stack([np.asarray(x, float), np.asarray(y, float)], axis=-1)
    poly = np.asarray(poly, dtype=float)
    return _outside_distance(q, poly, MplPath(poly))[0]


def min_pair_distance(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """The smallest 3D distance between any two vehicles at each time; arrays (T, N)."""
    N = x.shape[1]
    if N < 2:
        return np.full(x.shape[0], math.inf)
    i, j = np.triu_indices(N, 1)
    d = np.sqrt((x[:, i] - x[:, j]) ** 2 + (y[:, i] - y[:, j]) ** 2 + (z[:, i] - z[:, j]) ** 2)
    return d.min(axis=1)
