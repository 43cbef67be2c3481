"""The planner's rollout with the safety filter in the loop (smc.safety).

The fused kernel rolls the whole horizon out first. Only if a step of that nominal rollout
breaks a barrier is the horizon rolled again from that step one step at a time: the kernel
gives each step's SMC input and coverage update (which depends only on where the step
starts), the CBF-QP corrects the input, and the step is integrated with it here.
"""

from __future__ import annotations

import numpy as np

from smc import dynamics
from smc.domain import Region
from smc.rollout import PX, PY, SPEED, THETA, TURN, rollout
from smc.safety import SafetyFilter
from smc.vehicles import Limits, Model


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


def bounds(model: Model, limits: Limits, ks: np.ndarray, L: float, dt: float):
    """Box of the inputs reachable in one step from kernel state ks (N, 7)."""
    n = ks.shape[0]
    lim = limits
    if model == Model.POINT:
        return np.full((n, 2), -lim.v_max), np.full((n, 2), lim.v_max)
    lo = np.column_stack([np.full(n, lim.v_min), np.full(n, lim.w_min)])
    hi = np.column_stack([np.full(n, lim.v_max), np.full(n, lim.w_max)])
    if model == Model.DUBINS2:  # eq. 21: the speed moves at a bounded rate
        v0 = ks[:, 3] * L
        lo[:, 0] = np.maximum(lo[:, 0], v0 + lim.F_min * dt)
        hi[:, 0] = np.minimum(hi[:, 0], v0 + lim.F_max * dt)
    return lo, hi


def step_with(model: Model, limits: Limits, ks: np.ndarray, u: np.ndarray, L: float,
              dt: float):
    """Integrate one step from kernel state ks with inputs u (mission units) as the kernel
    does; returns the new kernel state and the record row of the step."""
    px, py, th, v0, w0, al, be = ks.T
    new = ks.copy()
    if model == Model.POINT:
        ux, uy = u[:, 0], u[:, 1]
        speed = np.hypot(ux, uy)
        over = speed > limits.v_max
        ux = np.where(over, ux * limits.v_max / np.maximum(speed, 1e-12), ux)
        uy = np.where(over, uy * limits.v_max / np.maximum(speed, 1e-12), uy)
        speed = np.minimum(speed, limits.v_max)
        th_new = np.where(speed > 0, np.arctan2(uy, ux), th)
        w = dynamics.turn_rate(th, th_new, dt)
        new[:, 0], new[:, 1] = dynamics.point_mass_step(px, py, ux / L, uy / L, dt)
        new[:, 2], new[:, 3], new[:, 4] = th_new, speed / L, w
        row = np.column_stack([px, py, th_new, speed / L, w])
    elif model == Model.DUBINS1:
        v, w = u[:, 0] / L, u[:, 1]
        new[:, 0], new[:, 1], new[:, 2] = dynamics.dubins1_step(px, py, th, v, w, dt)
        new[:, 3], new[:, 4] = v, w
        row = np.column_stack([px, py, th, v, w])
    else:
        v, w = u[:, 0] / L, u[:, 1]
        new[:, 0], new[:, 1], new[:, 2] = dynamics.dubins2_step(px, py, th, v0, w0, v, w, dt)
        new[:, 3], new[:, 4] = v, w
        # alpha, beta of eq. 22 that give this speed and yaw rate, on the branch they were on
        v_a, v_d = dynamics.centre_and_half_range(limits.v_min, limits.v_max)
        w_a, w_d = dynamics.centre_and_half_range(limits.w_min, limits.w_max)
        new[:, 5] = dynamics.to_angle(u[:, 0], v_a, v_d, near=al)
        new[:, 6] = dynamics.to_angle(u[:, 1], w_a, w_d, near=be)
        row = np.column_stack([px, py, th, v0, w0])
    new[:, 2] = dynamics.wrap(new[:, 2])
    row[:, 2] = dynamics.wrap(row[:, 2])
    return new, row


def filtered(safety: SafetyFilter, model: Model, limits: Limits, region: Region, dt: float,
             n: int, S: np.ndarray, kernel_args: tuple, ks: np.ndarray, record: np.ndarray,
             alt: tuple, inside: float) -> float:
    """Check the nominal rollout in `record` (made from S and ks, which hold the coverage
    and kernel state at the start of the horizon) and, from its first unsafe step on,
    correct it through the QP.

    A QP's input is kept for up to `safety.hold` steps while it stays safe, then SMC has
    the vehicles again: the rest of the horizon is rolled out fused and checked, up to its
    next unsafe step. Every step thus meets every barrier row (or is the QP's best with
    slack). S, ks end at the end of the horizon; `record` is overwritten from the first
    unsafe step. alt: the altitude track over the horizon (z, zdot, apart), as
    `SafetyFilter.altitudes` gives it. Returns the vehicle-time inside the region over the
    horizon."""
    st = safety.stats
    st.plans += 1
    st.steps += n
    L = region.scale
    mu, Lambda, ih, ax, ay, lim = kernel_args
    k0 = _first_unsafe(safety, model, region, record, alt)
    if k0 is None:
        return inside
    st.filtered_plans += 1
    inside = _fused(model, k0, dt, S, kernel_args, ks, record, 0)
    k = k0
    rec1 = np.empty((2,) + record.shape[1:])
    while k < n:
        u_safe = None
        for _ in range(safety.hold):  # the QP's input while it stays safe
            if k >= n:
                break
            ks0 = ks.copy()
            inside += rollout(int(model), 1, dt, S, mu, Lambda, ih, ax, ay, lim, ks, rec1)
            p, th, v0, u = controls(model, rec1, region)
            A, b = safety.rows(p, th, v0, *(a[k:k + 1] for a in alt))
            lo, hi = bounds(model, limits, ks0, L, dt)
            if u_safe is None or safety.broken(A, b, np.clip(u_safe, lo, hi)[None])[0]:
                u_safe = safety.solve(A[0], b[0], u[0], lo, hi, safety.backup(v0[0]))
            ks[:], record[k] = step_with(model, limits, ks0, np.clip(u_safe, lo, hi), L, dt)
            k += 1
        if k >= n:
            break
        # SMC again from here: roll the rest fused and find its next unsafe step
        S_try, ks_try, rest = S.copy(), ks.copy(), np.empty((n - k + 1,) + record.shape[1:])
        inside_rest = rollout(int(model), n - k, dt, S_try, mu, Lambda, ih, ax, ay, lim,
                              ks_try, rest)
        k1 = _first_unsafe(safety, model, region, rest, tuple(a[k:] for a in alt))
        if k1 is None:
            S[:], ks[:], record[k:] = S_try, ks_try, rest
            return inside + inside_rest
        inside += _fused(model, k1, dt, S, kernel_args, ks, record, k)
        k += k1
    record[n] = ks[:, :5]
    record[n, :, 2] = dynamics.wrap(record[n, :, 2])
    return inside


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

