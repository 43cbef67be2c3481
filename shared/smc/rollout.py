"""The fused planner kernel: coverage update (eq. 8-9), gradient (eq. 13) and control law,
integrated together for every vehicle over a horizon.

Per vehicle-step it evaluates 2(K+1) cosines and sines by the angle-addition recurrence
and does three (K+1)^2 contractions (B_x, B_y and the update of S_k); nothing loops over
modes in Python. The vehicle models' steps are smc.dynamics' (inlined here), the control
laws smc.control's. `coverage_gradient` exposes the gradient alone for tests.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from smc.control import dubins1, dubins2, point_mass
from smc.dynamics import (
    centre_and_half_range,
    dubins1_step,
    dubins2_step,
    from_angle,
    point_mass_step,
    turn_rate,
    wrap,
)

# Columns of the rollout record.
PX, PY, THETA, SPEED, TURN = range(5)


@njit(cache=True, inline="always")
def _cos_sin(a, out_c, out_s):
    """cos(k a), sin(k a) for k = 0..K by the angle-addition recurrence."""
    c1, s1 = math.cos(a), math.sin(a)
    out_c[0] = 1.0
    out_s[0] = 0.0
    if out_c.shape[0] > 1:
        out_c[1] = c1
        out_s[1] = s1
    for k in range(2, out_c.shape[0]):
        out_c[k] = 2.0 * c1 * out_c[k - 1] - out_c[k - 2]
        out_s[k] = 2.0 * c1 * out_s[k - 1] - out_s[k - 2]


@njit(cache=True, fastmath={"reassoc", "contract"})
def _gradient(A, cuh, su, cvh, sv, ih, pk, H):
    """(B_u, B_v) = sum_k A_k grad f_k in the unit frame, A = Lambda_k S_k (eq. 13).

    cuh, cvh: cos(pi k u) / sqrt(a_k) (the separable 1/h_k already applied)."""
    K1 = A.shape[0]
    for k2 in range(K1):
        H[k2] = 0.0
    bu = 0.0
    for k1 in range(K1):
        g = 0.0
        c = cuh[k1]
        for k2 in range(K1):
            a = A[k1, k2]
            g += a * cvh[k2]
            H[k2] += c * a
        bu -= pk[k1] * su[k1] * ih[k1] * g
    bv = 0.0
    for k2 in range(K1):
        bv -= pk[k2] * sv[k2] * ih[k2] * H[k2]
    return bu, bv


@njit(cache=True)
def coverage_gradient(S, Lambda, ih, u, v):
    """B in the unit frame for one point (u, v): sum_k Lambda_k S_k grad f_k (eq. 13)."""
    K1 = S.shape[0]
    pk = np.pi * np.arange(K1)
    cu, su, cv, sv = np.empty(K1), np.empty(K1), np.empty(K1), np.empty(K1)
    _cos_sin(math.pi * u, cu, su)
    _cos_sin(math.pi * v, cv, sv)
    return _gradient(Lambda * S, cu * ih, su, cv * ih, sv, ih, pk, np.empty(K1))


@njit(cache=True, fastmath={"reassoc", "contract"})
def rollout(model, n_steps, dt, S, mu, Lambda, ih, ax, ay, lim, state, record):
    """Integrate N vehicles under SMC for n_steps of dt, updating S_k in place.

    model: 0 point mass, 1 first-order Dubins, 2 second-order Dubins.
    S, mu, Lambda: (K+1, K+1); ih: (K+1,) with 1/h_k = ih[k1] ih[k2].
    ax, ay: the region's extent in the scaled frame. lim: Limits.scaled().
    state: (N, 7) px, py, theta, v, omega, alpha, beta in the scaled frame, updated.
    record: (n_steps + 1, N, 5) px, py, theta, v, omega at each sample time.
    Returns the vehicle-time spent inside the region (the increment of N t).
    """
    N = state.shape[0]
    K1 = S.shape[0]
    pk = np.pi * np.arange(K1)
    v_min, v_max, w_min, w_max, F_min, F_max, T_min, T_max, c_v, c_w = (
        lim[0], lim[1], lim[2], lim[3], lim[4], lim[5], lim[6], lim[7], lim[8], lim[9])
    v_a, v_d = centre_and_half_range(v_min, v_max)
    w_a, w_d = centre_and_half_range(w_min, w_max)
    Fb_min, Fb_max, Tb_min, Tb_max = F_min / v_d, F_max / v_d, T_min / w_d, T_max / w_d

    cu = np.empty((N, K1))
    cv = np.empty((N, K1))
    su = np.empty(K1)
    sv = np.empty(K1)
    H = np.empty(K1)
    A = np.empty((K1, K1))
    inside = np.empty(N, dtype=np.bool_)
    inside_time = 0.0

    for step in range(n_steps):
        for i in range(K1):
            for k in range(K1):
                A[i, k] = Lambda[i, k] * S[i, k]
        for j in range(N):
            px, py, th, v, w, al, be = (state[j, 0], state[j, 1], state[j, 2], state[j, 3],
                                        state[j, 4], state[j, 5], state[j, 6])
            inside[j] = (px >= 0.0) and (px <= ax) and (py >= 0.0) and (py <= ay)
            _cos_sin(math.pi * px / ax, cu[j], su)
            _cos_sin(math.pi * py / ay, cv[j], sv)
            for k in range(K1):  # fold in the separable normaliser 1/h_k = ih[k1] ih[k2]
                cu[j, k] *= ih[k]
                cv[j, k] *= ih[k]
            if inside[j]:
                bu, bv = _gradient(A, cu[j], su, cv[j], sv, ih, pk, H)
                Bx, By = bu / ax, bv / ay  # chain rule: unit frame -> scaled frame
            else:
                Bx, By = px - 0.5 * ax, py - 0.5 * ay  # boundary control, eq. 31-32

            if model == 0:
                ux, uy = point_mass(Bx, By, v_max)
                v = math.hypot(ux, uy)
                th_new = math.atan2(uy, ux) if v > 0.0 else th
                w = turn_rate(th, th_new, dt)
                th = th_new
                _record(record, step, j, px, py, th, v, w)
                px, py = point_mass_step(px, py, ux, uy, dt)
            elif model == 1:
                v, w = dubins1(Bx, By, th, v_min, v_max, w_min, w_max)
                _record(record, step, j, px, py, th, v, w)
                px, py, th = dubins1_step(px, py, th, v, w, dt)
            else:
                _record(record, step, j, px, py, th, v, w)
                Fb, Tb = dubins2(Bx, By, v, th, w, al, be, c_v, c_w,
                                 Fb_min, Fb_max, Tb_min, Tb_max, not inside[j])
                al += Fb * dt  # eq. 22
                be += Tb * dt
                v_new = from_angle(al, v_a, v_d)
                w_new = from_angle(be, w_a, w_d)
                px, py, th = dubins2_step(px, py, th, v, w, v_new, w_new, dt)
                v, w = v_new, w_new
            state[j, 0] = px
            state[j, 1] = py
            state[j, 2] = wrap(th)
            state[j, 3] = v
            state[j, 4] = w
            state[j, 5] = al
            state[j, 6] = be
        # Coverage update with the positions at the start of the step (eq. 9); time
        # outside the region is not coverage of it and does not count in N t.
        n_in = 0
        for j in range(N):
            if not inside[j]:
                continue
            n_in += 1
            for k1 in range(K1):
                c = dt * cu[j, k1]
                for k2 in range(K1):
                    S[k1, k2] += c * cv[j, k2]
        if n_in:
            inside_time += dt * n_in
            w = dt * n_in
            for k1 in range(K1):
                for k2 in range(K1):
                    S[k1, k2] -= w * mu[k1, k2]
    for j in range(N):
        _record(record, n_steps, j, state[j, 0], state[j, 1], state[j, 2], state[j, 3],
                state[j, 4])
    return inside_time


@njit(cache=True, inline="always")
def _record(record, step, j, px, py, th, v, w):
    record[step, j, PX] = px
    record[step, j, PY] = py
    record[step, j, THETA] = wrap(th)
    record[step, j, SPEED] = v
    record[step, j, TURN] = w
