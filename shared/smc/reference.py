"""A plain-numpy rollout, vectorised over vehicles: the independent oracle the compiled
kernel (rollout.py) is tested against, and the baseline `make bench` compares it with.

Same equations, same step order: gradient B from S(t) (eq. 13), boundary control outside
(eq. 31-32), the control law (eq. 12, 16-19, 24-27), then S(t + dt) = S(t) + dt W(t) (eq. 9).
It integrates the models itself, not with smc.dynamics (an oracle sharing the kernel's steps
would prove nothing); only the angle wrap is shared.
"""

from __future__ import annotations

import numpy as np

from smc.dynamics import wrap


def rollout_numpy(model, n_steps, dt, S, mu, Lambda, ih, ax, ay, lim, state, record):
    """Drop-in equivalent of smc.rollout.rollout (same arguments, same in-place updates)."""
    v_min, v_max, w_min, w_max, F_min, F_max, T_min, T_max, c_v, c_w = lim
    v_a, v_d = (v_min + v_max) / 2, (v_max - v_min) / 2
    w_a, w_d = (w_min + w_max) / 2, (w_max - w_min) / 2
    pk = np.pi * np.arange(S.shape[0])
    px, py, th, v, w, al, be = (state[:, i].copy() for i in range(7))
    inside_time = 0.0
    for step in range(n_steps):
        inside = (px >= 0) & (px <= ax) & (py >= 0) & (py <= ay)
        au, av = np.outer(px / ax, pk), np.outer(py / ay, pk)
        cu, su, cv, sv = np.cos(au) * ih, np.sin(au) * ih, np.cos(av) * ih, np.sin(av) * ih
        A = Lambda * S
        Bx = -np.einsum("jk,kl,jl->j", su * pk, A, cv) / ax
        By = -np.einsum("jk,kl,jl->j", cu, A, sv * pk) / ay
        Bx = np.where(inside, Bx, px - ax / 2)
        By = np.where(inside, By, py - ay / 2)
        c, s = np.cos(th), np.sin(th)
        if model == 0:
            n = np.hypot(Bx, By)
            safe = np.where(n > 0, n, 1.0)
            ux = np.where(n > 0, -v_max * Bx / safe, 0.0)
            uy = np.where(n > 0, -v_max * By / safe, 0.0)
            v = np.hypot(ux, uy)
            th_new = np.where(v > 0, np.arctan2(uy, ux), th)
            w = wrap(th_new - th) / dt
            th = th_new
            _record(record, step, px, py, th, v, w)
            px, py = px + ux * dt, py + uy * dt
        elif model == 1:
            v = np.where(Bx * c + By * s >= 0, v_min, v_max)
            w = np.where(-Bx * s + By * c >= 0, w_min, w_max)
            _record(record, step, px, py, th, v, w)
            tm = th + 0.5 * w * dt
            px, py, th = px + v * np.cos(tm) * dt, py + v * np.sin(tm) * dt, th + w * dt
        else:
            _record(record, step, px, py, th, v, w)
            across = -Bx * s + By * c
            gv = (c_v * v + Bx * c + By * s) * np.cos(al)
            gw = (c_w * w + np.where(inside, v, 1.0) * across) * np.cos(be)
            al = al + np.where(gv >= 0, F_min, F_max) / v_d * dt
            be = be + np.where(gw >= 0, T_min, T_max) / w_d * dt
            v_new, w_new = v_a + v_d * np.sin(al), w_a + w_d * np.sin(be)
            th_new = th + 0.5 * (w + w_new) * dt
            tm, vm = 0.5 * (th + th_new), 0.5 * (v + v_new)
            px, py = px + vm * np.cos(tm) * dt, py + vm * np.sin(tm) * dt
            th, v, w = th_new, v_new, w_new
        th = wrap(th)
        S += dt * (cu[inside].T @ cv[inside] - inside.sum() * mu)
        inside_time += dt * inside.sum()
    state[:] = np.column_stack([px, py, th, v, w, al, be])
    _record(record, n_steps, px, py, th, v, w)
    return inside_time


def _record(record, step, px, py, th, v, w):
    record[step] = np.column_stack([px, py, wrap(th), v, w])
