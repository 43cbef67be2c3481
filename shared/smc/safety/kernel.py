"""The barrier rows as one compiled kernel (numba): the backup's loiter circles, then each
pair's, fence edge's and no-fly zone's h and row A u >= b, for T steps of N vehicles.

The geometry is the module docstring's of smc.safety; smc.safety.barriers documents it
row by row and calls this. Compiled, a planner step's rows take microseconds where the
same code as numpy array expressions took a millisecond of call overhead (`make bench`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

POINT, DUBINS1, DUBINS2 = 0, 1, 2  # smc.vehicles.Model


@njit(cache=True)
def _circle(model, x, y, th, v0, omega_b, v_min, v_max, dt, out):
    """The backup circle of one vehicle and how the inputs move it:
    out = (cx, cy, r, Gc00, Gc01, Gc10, Gc11, gcx, gcy, gr0, gr1, kr), c' = Gc u + gc,
    r' = gr . u + kr."""
    out[:] = 0.0
    if model == POINT:  # c = p, c' = u
        out[0], out[1] = x, y
        out[3], out[6] = 1.0, 1.0
        return
    ex, ey = math.cos(th), math.sin(th)
    erx, ery = ey, -ex  # the heading turned right
    if model == DUBINS1:  # r = v_max / omega_b, c' = (v + r omega) e
        r = v_max / omega_b
        out[3], out[5] = ex, ey
        out[4], out[6] = r * ex, r * ey
    else:  # c' = v0 (1 + omega / omega_b) e + (v - v0) / (dt omega_b) e_R
        v = min(max(v0, v_min), v_max)
        r = v / omega_b
        k = 1.0 / (dt * omega_b)
        out[3], out[5] = k * erx, k * ery
        out[4], out[6] = r * ex, r * ey
        out[7], out[8] = v * ex - k * v * erx, v * ey - k * v * ery
        out[9], out[11] = k, -k * v
    out[0], out[1], out[2] = x + r * erx, y + r * ery, r


@njit(cache=True)
def _outside(qx, qy, poly):
    """Signed distance of a point to a polygon (positive outside) and the unit direction
    in which it grows (away from the nearest boundary point)."""
    E = poly.shape[0]
    best, vx, vy = math.inf, 0.0, 0.0
    inside = False
    for e in range(E):
        ax, ay = poly[e, 0], poly[e, 1]
        bx, by = poly[(e + 1) % E, 0], poly[(e + 1) % E, 1]
        ex, ey = bx - ax, by - ay
        s = ((qx - ax) * ex + (qy - ay) * ey) / (ex * ex + ey * ey)
        s = min(max(s, 0.0), 1.0)
        dx, dy = qx - ax - s * ex, qy - ay - s * ey
        d = math.hypot(dx, dy)
        if d < best:
            best, vx, vy = d, dx, dy
        if (ay > qy) != (by > qy) and qx < ax + (qy - ay) * ex / ey:  # a crossing
            inside = not inside
    sign = -1.0 if inside else 1.0
    scale = sign / max(best, 1e-9)
    return sign * best, vx * scale, vy * scale


@njit(cache=True)
def barrier_rows(model, p, theta, v0, z, zdot, apart, D, gamma, margin, dt, omega_b,
                 v_min, v_max, fence_n, fence_o, polys, poly_start):
    """A (T, R, N, 2), b (T, R) and h (T, R) of every barrier, rows in
    `Barriers.row_blocks` order: pairs (np.triu_indices), then per fence edge and per
    no-fly zone a block of N. apart (T, P) bool: pairs kept D apart vertically (rows left
    out, h = inf); polys (V, 2) the zones' vertices, zone k's from poly_start[k] to
    poly_start[k + 1]."""
    T, N = theta.shape
    P = N * (N - 1) // 2 if (D > 0 and N > 1) else 0
    E = fence_o.shape[0]
    Z = poly_start.shape[0] - 1
    R = P + N * E + N * Z
    A = np.zeros((T, R, N, 2))
    b = np.zeros((T, R))
    h = np.zeros((T, R))
    C = np.empty((N, 12))
    for t in range(T):
        for n in range(N):
            _circle(model, p[t, n, 0], p[t, n, 1], theta[t, n], v0[t, n], omega_b, v_min,
                    v_max, dt, C[n])
        q = 0
        for i in range(N if P > 0 else 0):
            for j in range(i + 1, N):
                if apart[t, q]:  # vertically D apart from now on: safe, left out
                    b[t, q] = -1.0
                    h[t, q] = math.inf
                    q += 1
                    continue
                dcx, dcy = C[i, 0] - C[j, 0], C[i, 1] - C[j, 1]
                dz = z[t, i] - z[t, j]
                dist = max(math.hypot(dcx, dcy), 1e-9)
                nx, ny = dcx / dist, dcy / dist
                g = dist - C[i, 2] - C[j, 2] - margin  # the discs' gap less the margin
                h[t, q] = g * abs(g) + dz * dz - D * D
                # h' = 2 |g| g' + 2 dz dz', g' = n . (c_i' - c_j') - r_i' - r_j', the row
                # divided by 2 max(|g|, 1) (at g = 0 only the climbs are in it)
                k = 2.0 * max(abs(g), 1.0)
                w = 2.0 * abs(g) / k
                for a in range(2):
                    A[t, q, i, a] = w * (nx * C[i, 3 + a] + ny * C[i, 5 + a] - C[i, 9 + a])
                    A[t, q, j, a] = -w * (nx * C[j, 3 + a] + ny * C[j, 5 + a] + C[j, 9 + a])
                const = w * (nx * (C[i, 7] - C[j, 7]) + ny * (C[i, 8] - C[j, 8])
                             - C[i, 11] - C[j, 11])
                b[t, q] = (-gamma * h[t, q] - 2.0 * dz * (zdot[t, i] - zdot[t, j])) / k - const
                q += 1
        for e in range(E + Z):
            for n in range(N):
                row = P + e * N + n
                if e < E:  # inward, h = n . c - o - r - margin
                    nx, ny = fence_n[e, 0], fence_n[e, 1]
                    d = C[n, 0] * nx + C[n, 1] * ny - fence_o[e]
                else:
                    k0, k1 = poly_start[e - E], poly_start[e - E + 1]
                    d, nx, ny = _outside(C[n, 0], C[n, 1], polys[k0:k1])
                h[t, row] = d - C[n, 2] - margin
                for a in range(2):
                    A[t, row, n, a] = nx * C[n, 3 + a] + ny * C[n, 5 + a] - C[n, 9 + a]
                b[t, row] = -gamma * h[t, row] - (nx * C[n, 7] + ny * C[n, 8] - C[n, 11])
    return A, b, h


@njit(cache=True)
def outside_distances(x, y, poly):
    """Signed distance (positive outside) of points (x, y) to a polygon (for reports)."""
    d = np.empty(x.shape[0])
    for n in range(x.shape[0]):
        d[n] = _outside(x[n], y[n], poly)[0]
    return d


@njit(cache=True)
def circles(model, p, theta, v0, omega_b, v_min, v_max, dt):
    """The backup's circles of T steps of N vehicles: centres (T, N, 2), radii (T, N)."""
    T, N = theta.shape
    c, r = np.empty((T, N, 2)), np.empty((T, N))
    out = np.empty(12)
    for t in range(T):
        for n in range(N):
            _circle(model, p[t, n, 0], p[t, n, 1], theta[t, n], v0[t, n], omega_b, v_min,
                    v_max, dt, out)
            c[t, n, 0], c[t, n, 1], r[t, n] = out[0], out[1], out[2]
    return c, r
