"""The planner's rollout with the safety filter in the loop (smc.safety).

The fused kernel rolls the whole horizon out first. Only if a step of that nominal rollout
breaks a barrier is the horizon rolled again from that step one step at a time: the kernel
gives each step's SMC input and coverage update (which depends only on where the step
starts), the CBF-QP corrects the input, and the step is integrated with it here.

The steps between QPs (SMC's input checked against the rows, or the QP's input kept while
it stays safe) run compiled (`_advance`), so only a step that needs a QP comes back to
Python.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from smc.domain import Region
from smc.dynamics import (
    centre_and_half_range,
    dubins1_step,
    dubins2_step,
    point_mass_step,
    to_angle_near,
    turn_rate,
    wrap,
)
from smc.rollout import PX, PY, SPEED, THETA, TURN, rollout
from smc.safety import SafetyFilter
from smc.safety.barriers import TOL
from smc.safety.kernel import barrier_rows
from smc.vehicles import Limits, Model

POINT, DUBINS1 = int(Model.POINT), int(Model.DUBINS1)


def controls(model: Model, rec: np.ndarray, region: Region):
    """Positions, headings, speeds and inputs of each step of a kernel record (T + 1, N, 5),
    in the mission frame: p (T, N, 2), theta, v0 (T, N) as the step starts, u (T, N, 2)
    with u = (v, omega) for the Dubins models (for DUBINS2 the speed and yaw rate the step
    ends with) and the velocity for the point mass."""
    L = region.scale
    x, y = region.from_scaled(rec[:-1, :, PX], rec[:-1, :, PY])
    p = np.stack([x, y], axis=-1)
    th = rec[:-1, :, THETA]
    v0 = rec[:-1, :, SPEED] * L
    if model == Model.POINT:
        u = np.stack([v0 * np.cos(th), v0 * np.sin(th)], axis=-1)
    elif model == Model.DUBINS1:
        u = np.stack([v0, rec[:-1, :, TURN]], axis=-1)
    else:
        u = np.stack([rec[1:, :, SPEED] * L, rec[1:, :, TURN]], axis=-1)
    return p, th, v0, u


def step_with(model: Model, limits: Limits, ks: np.ndarray, u: np.ndarray, L: float,
              dt: float):
    """Integrate one step from kernel state ks with inputs u (mission units) as the kernel
    does; returns the new kernel state and the record row of the step."""
    new, row = np.empty_like(ks), np.empty((ks.shape[0], 5))
    _step(int(model), _limits(limits), np.ascontiguousarray(ks, dtype=float),
          np.ascontiguousarray(u, dtype=float), float(L), float(dt), new, row)
    return new, row


def filtered(safety: SafetyFilter, model: Model, limits: Limits, region: Region, dt: float,
             n: int, S: np.ndarray, kernel_args: tuple, ks: np.ndarray, record: np.ndarray,
             alt: tuple, inside: float) -> float:
    """Check the nominal rollout in `record` (made from S and ks, which hold the coverage
    and kernel state at the start of the horizon) and, from its first unsafe step on,
    correct it through the QP.

    A QP's input is kept for up to `safety.hold` steps while it stays safe, then SMC has
    the vehicles again, each of its steps checked, up to its next unsafe step. Every step
    thus meets every barrier row (or is the QP's best with slack). S, ks end at the end of
    the horizon; `record` is overwritten from the first unsafe step. alt: the altitude
    track over the horizon (z, zdot, apart), as `SafetyFilter.altitudes` gives it.
    Returns the vehicle-time inside the region over the horizon."""
    st = safety.stats
    st.plans += 1
    st.steps += n
    k0 = _first_unsafe(safety, model, region, record, alt)
    if k0 is None:
        return inside
    st.filtered_plans += 1
    inside = _fused(model, k0, dt, S, kernel_args, ks, record, 0)
    N = ks.shape[0]
    L = region.scale
    lim = _limits(limits)
    z, zdot, apart = (np.ascontiguousarray(a) for a in alt)
    R = safety.n_rows(N)
    ks0, u_safe = np.empty_like(ks), np.zeros((N, 2))
    A, b = np.empty((R, N, 2)), np.empty(R)
    u_nom, lo, hi, v0 = np.empty((N, 2)), np.empty((N, 2)), np.empty((N, 2)), np.empty(N)
    k, left, held = k0, 0, False
    while k < n:
        k, left, more, need_qp = _advance(
            int(model), k, n, left, held, dt, S, *kernel_args, ks, record, u_safe, L,
            region.x_min, region.y_min, lim, z, zdot, apart, *safety.kernel_args,
            ks0, A, b, u_nom, lo, hi, v0)
        inside += more
        if not need_qp:
            break
        if left == 0:  # SMC's input breaks a row: the QP's inputs for `hold` steps
            left = safety.hold
        u_safe[:] = safety.solve(A, b, u_nom, lo, hi, safety.backup(v0))
        _step(int(model), lim, ks0, np.clip(u_safe, lo, hi), L, dt, ks, record[k])
        k, left, held = k + 1, left - 1, True
    record[n] = ks[:, :5]
    record[n, :, 2] = wrap(record[n, :, 2])
    return inside


def _limits(limits: Limits) -> np.ndarray:
    """The bounds `_bounds` and `_step` use, mission units."""
    return np.array([limits.v_min, limits.v_max, limits.w_min, limits.w_max, limits.F_min,
                     limits.F_max], dtype=float)


def _first_unsafe(safety, model, region, rec, alt) -> int | None:
    """The first step of a record whose SMC input breaks a barrier row, or None."""
    p, th, v0, u = controls(model, rec, region)
    T = p.shape[0]
    A, b = safety.rows(p, th, v0, *(a[:T] for a in alt))
    broken = safety.broken(A, b, u)
    return int(np.argmax(broken)) if broken.any() else None


def _fused(model, n_steps, dt, S, kernel_args, ks, record, k) -> float:
    """Roll n_steps with the fused kernel from step k, writing record[k:k + n_steps]."""
    if n_steps <= 0:
        return 0.0
    head = np.empty((n_steps + 1,) + record.shape[1:])
    inside = rollout(int(model), n_steps, dt, S, *kernel_args, ks, head)
    record[k:k + n_steps] = head[:-1]
    return inside


@njit(cache=True)
def _advance(model, k, n, left, held, dt, S, mu, Lambda, ih, ax, ay, klim, ks, record,
             u_safe, L, x0, y0, lim, z, zdot, apart, D, gamma, margin, dt_b, omega_b,
             v_min, v_max, fence_n, fence_o, polys, poly_start, ks0, A_out, b_out, u_out,
             lo, hi, v0_out):
    """Steps from k on, each rolled by the kernel (its SMC input and coverage update),
    while they need no QP: with `left` == 0, SMC's input where it meets every row; else,
    the QP's input u_safe (clipped to the step's bounds) where it still does (`left` steps
    more at most). Stops at the first step that needs a QP, with ks0 its starting state
    and A_out, b_out, u_out (SMC's input), lo, hi, v0_out the QP's data. Returns
    (k, left, vehicle-time inside, whether a QP is needed)."""
    N = ks.shape[0]
    rec1 = np.empty((2, N, 5))
    p, th, v0 = np.empty((1, N, 2)), np.empty((1, N)), np.empty((1, N))
    u, uc = np.empty((N, 2)), np.empty((N, 2))
    inside = 0.0
    while k < n:
        ks0[:] = ks
        inside += rollout(model, 1, dt, S, mu, Lambda, ih, ax, ay, klim, ks, rec1)
        for j in range(N):  # `controls` of the step
            p[0, j, 0], p[0, j, 1] = rec1[0, j, PX] * L + x0, rec1[0, j, PY] * L + y0
            th[0, j], v0[0, j] = rec1[0, j, THETA], rec1[0, j, SPEED] * L
            if model == POINT:
                u[j, 0], u[j, 1] = v0[0, j] * math.cos(th[0, j]), v0[0, j] * math.sin(th[0, j])
            elif model == DUBINS1:
                u[j, 0], u[j, 1] = v0[0, j], rec1[0, j, TURN]
            else:
                u[j, 0], u[j, 1] = rec1[1, j, SPEED] * L, rec1[1, j, TURN]
        A, b, _ = barrier_rows(model, p, th, v0, z[k:k + 1], zdot[k:k + 1], apart[k:k + 1],
                               D, gamma, margin, dt_b, omega_b, v_min, v_max, fence_n,
                               fence_o, polys, poly_start)
        _bounds(model, ks0, L, dt, lim, lo, hi)
        if left == 0:
            if _meets(A[0], b[0], u):  # SMC's step stands
                record[k] = rec1[0]
                k += 1
                continue
        elif held:
            for j in range(N):
                for a in range(2):
                    uc[j, a] = min(max(u_safe[j, a], lo[j, a]), hi[j, a])
            if _meets(A[0], b[0], uc):  # the QP's input still does
                _step(model, lim, ks0, uc, L, dt, ks, record[k])
                k += 1
                left -= 1
                continue
        A_out[:], b_out[:], u_out[:], v0_out[:] = A[0], b[0], u, v0[0]
        return k, left, inside, True
    return k, left, inside, False


@njit(cache=True)
def _meets(A, b, u):
    """Does u (N, 2) meet every row A u >= b (A (R, N, 2))? NaN anywhere: no."""
    for r in range(b.shape[0]):
        lhs = 0.0
        for j in range(u.shape[0]):
            lhs += A[r, j, 0] * u[j, 0] + A[r, j, 1] * u[j, 1]
        if not lhs >= b[r] - TOL:
            return False
    return True


@njit(cache=True)
def _bounds(model, ks, L, dt, lim, lo, hi):
    """Box [lo, hi] (N, 2) of the inputs reachable in one step from kernel state ks."""
    v_min, v_max, w_min, w_max, F_min, F_max = lim[0], lim[1], lim[2], lim[3], lim[4], lim[5]
    for j in range(ks.shape[0]):
        if model == POINT:
            lo[j, 0], lo[j, 1], hi[j, 0], hi[j, 1] = -v_max, -v_max, v_max, v_max
            continue
        lo[j, 0], lo[j, 1], hi[j, 0], hi[j, 1] = v_min, w_min, v_max, w_max
        if model != DUBINS1:  # eq. 21: the speed moves at a bounded rate
            v0 = ks[j, 3] * L
            lo[j, 0] = max(lo[j, 0], v0 + F_min * dt)
            hi[j, 0] = min(hi[j, 0], v0 + F_max * dt)


@njit(cache=True)
def _step(model, lim, ks, u, L, dt, new, row):
    """One step of each vehicle from kernel state ks (N, 7) with inputs u (N, 2, mission
    units), as the kernel integrates it: the new state and the step's record row."""
    v_max = lim[1]
    v_a, v_d = centre_and_half_range(lim[0], lim[1])
    w_a, w_d = centre_and_half_range(lim[2], lim[3])
    for j in range(ks.shape[0]):
        px, py, th, v0, w0, al, be = ks[j, 0], ks[j, 1], ks[j, 2], ks[j, 3], ks[j, 4], \
            ks[j, 5], ks[j, 6]
        new[j, 5], new[j, 6] = al, be
        if model == POINT:
            ux, uy = u[j, 0], u[j, 1]
            speed = math.hypot(ux, uy)
            if speed > v_max:
                ux, uy = ux * v_max / max(speed, 1e-12), uy * v_max / max(speed, 1e-12)
                speed = v_max
            th_new = math.atan2(uy, ux) if speed > 0 else th
            w = turn_rate(th, th_new, dt)
            new[j, 0], new[j, 1] = point_mass_step(px, py, ux / L, uy / L, dt)
            new[j, 2], new[j, 3], new[j, 4] = th_new, speed / L, w
            row[j, 0], row[j, 1], row[j, 2], row[j, 3], row[j, 4] = px, py, th_new, \
                speed / L, w
        elif model == DUBINS1:
            v, w = u[j, 0] / L, u[j, 1]
            new[j, 0], new[j, 1], new[j, 2] = dubins1_step(px, py, th, v, w, dt)
            new[j, 3], new[j, 4] = v, w
            row[j, 0], row[j, 1], row[j, 2], row[j, 3], row[j, 4] = px, py, th, v, w
        else:
            v, w = u[j, 0] / L, u[j, 1]
            new[j, 0], new[j, 1], new[j, 2] = dubins2_step(px, py, th, v0, w0, v, w, dt)
            new[j, 3], new[j, 4] = v, w
            # alpha, beta of eq. 22 that give this speed and yaw rate, on their branch
            new[j, 5] = to_angle_near(u[j, 0], v_a, v_d, al)
            new[j, 6] = to_angle_near(u[j, 1], w_a, w_d, be)
            row[j, 0], row[j, 1], row[j, 2], row[j, 3], row[j, 4] = px, py, th, v0, w0
        new[j, 2] = wrap(new[j, 2])
        row[j, 2] = wrap(row[j, 2])
