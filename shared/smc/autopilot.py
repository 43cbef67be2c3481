"""The simulated vehicles' flight model, which vehicle-sim and the MAVLink simulator
(smc_services.mavlink_sim) both fly: a trajectory-tracking autopilot of higher fidelity than
the planner's Dubins model (DESIGN.md: the planner must not simulate itself).

Horizontal: position and velocity feedback with feed-forward of the commanded trajectory's
acceleration, a turn-rate limit on the ground track, an acceleration limit, and a
first-order lag between commanded and achieved acceleration. The vehicle's air-relative
velocity is integrated; wind (mean plus Ornstein-Uhlenbeck gusts) adds to it. Vertical:
altitude hold with a climb-rate limit. Compiled: one call integrates one state period.

The airframe ([vehicle_sim] airframe) bounds what is flown, not only what is asked: the
achieved acceleration's lateral part is held to the turn-rate limit too (the lag alone let
the ground track turn at 0.76 rad/s against a limit of 0.6), and to g tan(bank_max) for a
fixed wing, whose airspeed never falls below stall_speed. A helicopter hovers: it has no
least speed (tracking a command at the planner's v_min it slows below it to take up
along-track error and gusts: to 3 ft/s in bimodal).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Kernel state columns
X, Y, Z, VX, VY, VZ, AX, AY, GX, GY, HEADING = range(11)
STATE_SIZE = 11

# Kernel modes
TRACK, GOTO, HOLD_VELOCITY = 0, 1, 2


def command_reference(t, x, y, heading, speed, turn_rate):
    """Arrays (t, x, y, vx, vy, ax, ay) the kernel tracks, from a trajectory command (eq. 33).

    The feed-forward acceleration is dv/dt e + v omega n (along-track and centripetal).
    """
    t = np.asarray(t, float)
    h = np.asarray(heading, float)
    v = np.asarray(speed, float)
    w = np.asarray(turn_rate, float)
    c, s = np.cos(h), np.sin(h)
    dv = np.zeros_like(v)
    if len(t) > 1:  # one-sided differences at the ends, central inside
        d = np.diff(v) / np.diff(t)
        dv[0], dv[-1] = d[0], d[-1]
        dv[1:-1] = 0.5 * (d[:-1] + d[1:])
    ax = dv * c - v * w * s
    ay = dv * s + v * w * c
    return (t, np.asarray(x, float), np.asarray(y, float), v * c, v * s, ax, ay)


def params_vector(spec) -> np.ndarray:
    """Kernel parameters from a VehicleSimSpec, the airframe's limits last."""
    fixed_wing = spec.airframe == "fixed-wing"
    v_stall = spec.stall_speed if fixed_wing else 0.0
    lat_max = spec.gravity * math.tan(math.radians(spec.bank_max)) if fixed_wing else math.inf
    return np.array([spec.kp, spec.kd, spec.lag, spec.accel_max, spec.turn_rate_max,
                     spec.speed_max, spec.climb_rate_max, spec.kz, spec.gust_tau,
                     spec.gust_sigma, v_stall, lat_max, spec.hover_speed])


@njit(cache=True, inline="always")
def _turn_limited(ax, ay, vgx, vgy, w_max, lat_max, v_hover):
    """(ax, ay) with its part lateral to the ground velocity within min(w_max |v_g|,
    lat_max); unchanged near hover (|v_g| <= v_hover), where the track has no direction."""
    vg = math.hypot(vgx, vgy)
    if vg <= v_hover:
        return ax, ay
    nx, ny = -vgy / vg, vgx / vg
    lat = ax * nx + ay * ny
    lim = min(w_max * vg, lat_max)
    if abs(lat) <= lim:
        return ax, ay
    corr = lat - math.copysign(lim, lat)
    return ax - corr * nx, ay - corr * ny


@njit(cache=True)
def fly(state, n_sub, dt, t0, mode, ct, cx, cy, cvx, cvy, cax, cay, goal_x, goal_y,
        goal_speed, z_ref, wind_x, wind_y, noise, params):
    """Integrate one vehicle for n_sub steps of dt from mission time t0 (state updated).

    mode TRACK follows the reference arrays; GOTO flies to (goal_x, goal_y) at up to
    goal_speed and holds there; HOLD_VELOCITY commands zero acceleration.
    noise: (n_sub, 2) standard normals driving the gusts.
    """
    kp, kd, lag, a_max, w_max, v_max, climb, kz, g_tau, g_sigma, v_stall, lat_max = (
        params[0], params[1], params[2], params[3], params[4], params[5], params[6],
        params[7], params[8], params[9], params[10], params[11])
    v_hover = params[12]
    g_gain = g_sigma * math.sqrt(2.0 * dt / g_tau)
    idx = 0
    n_ref = ct.shape[0]
    for i in range(n_sub):
        t = t0 + i * dt
        x, y = state[X], state[Y]
        gx_, gy_ = state[GX], state[GY]
        vgx = state[VX] + wind_x + gx_  # ground velocity
        vgy = state[VY] + wind_y + gy_
        if mode == TRACK and n_ref > 1:
            while idx < n_ref - 2 and ct[idx + 1] <= t:
                idx += 1
            f = (t - ct[idx]) / (ct[idx + 1] - ct[idx])
            f = min(max(f, 0.0), 1.0)
            rx = cx[idx] + f * (cx[idx + 1] - cx[idx])
            ry = cy[idx] + f * (cy[idx + 1] - cy[idx])
            rvx = cvx[idx] + f * (cvx[idx + 1] - cvx[idx])
            rvy = cvy[idx] + f * (cvy[idx + 1] - cvy[idx])
            rax = cax[idx] + f * (cax[idx + 1] - cax[idx])
            ray = cay[idx] + f * (cay[idx + 1] - cay[idx])
            acx = rax + kp * (rx - x) + kd * (rvx - vgx)
            acy = ray + kp * (ry - y) + kd * (rvy - vgy)
        elif mode == GOTO:
            ex, ey = goal_x - x, goal_y - y
            d = math.hypot(ex, ey)
            # desired ground velocity towards the goal, slowing down inside 2 s of it
            vd = min(goal_speed, kp * d / kd) if d > 0 else 0.0
            dvx = vd * ex / d if d > 0 else 0.0
            dvy = vd * ey / d if d > 0 else 0.0
            acx = kd * (dvx - vgx)
            acy = kd * (dvy - vgy)
        else:
            acx, acy = 0.0, 0.0
        # turn-rate limit on the ground track: |lateral acceleration| <= w_max |v_g|
        acx, acy = _turn_limited(acx, acy, vgx, vgy, w_max, lat_max, v_hover)
        a = math.hypot(acx, acy)
        if a > a_max:
            acx *= a_max / a
            acy *= a_max / a
        # first-order lag of the achieved acceleration
        k = dt / lag
        state[AX] += (acx - state[AX]) * k
        state[AY] += (acy - state[AY]) * k
        state[VX] += state[AX] * dt
        state[VY] += state[AY] * dt
        sp = math.hypot(state[VX], state[VY])
        if sp > v_max:
            state[VX] *= v_max / sp
            state[VY] *= v_max / sp
        elif sp < v_stall:  # a fixed wing flies on at its stall speed, on its heading
            if sp > 1e-9:
                state[VX] *= v_stall / sp
                state[VY] *= v_stall / sp
            else:
                state[VX] = v_stall * math.cos(state[HEADING])
                state[VY] = v_stall * math.sin(state[HEADING])
        # gusts: Ornstein-Uhlenbeck, exact in distribution for the step
        state[GX] += -gx_ * dt / g_tau + g_gain * noise[i, 0]
        state[GY] += -gy_ * dt / g_tau + g_gain * noise[i, 1]
        vgx = state[VX] + wind_x + state[GX]
        vgy = state[VY] + wind_y + state[GY]
        state[X] += vgx * dt
        state[Y] += vgy * dt
        if math.hypot(vgx, vgy) > v_hover:
            state[HEADING] = math.atan2(vgy, vgx)
        # the achieved acceleration within the limit too, on the track now flown: the lag
        # must not turn it faster than the airframe can
        state[AX], state[AY] = _turn_limited(state[AX], state[AY], vgx, vgy, w_max, lat_max,
                                             v_hover)
        # altitude hold with a climb-rate limit
        vz_cmd = min(max(kz * (z_ref - state[Z]), -climb), climb)
        state[VZ] += (vz_cmd - state[VZ]) * k
        state[Z] += state[VZ] * dt
