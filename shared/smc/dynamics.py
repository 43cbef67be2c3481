"""The vehicle models of sec. II.B, one integration step each (eq. 10, 14, 20), eq. 22's
change of variables between (alpha, beta) and the bounded speed and yaw rate, and headings
wrapped to [-pi, pi).

One definition for the compiled rollout kernel and the numpy code: each function is plain
Python that works on numbers and, elementwise, on numpy arrays, and numba compiles it where
a kernel calls it (`register_jitable`). The steps are inlined into the kernel at numba IR
level, so its fastmath flags apply to them as to its own code; `wrap` is compiled apart,
without fastmath. Each expression keeps the order the kernel had: reordering one changes
the results in their last bits.
numba checks only the kernel's own file for a stale cache: after editing this one, delete
shared/smc/__pycache__/rollout.*.nbi (and .nbc) or the kernel runs the old steps.
"""

from __future__ import annotations

import math

import numpy as np
from numba.extending import register_jitable


@register_jitable
def wrap(a):
    """Angle a (rad) wrapped to [-pi, pi) (a hair below an odd multiple of pi may round to
    pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@register_jitable(inline="always")
def point_mass_step(px, py, ux, uy, dt):
    """Position after dt under the velocity (ux, uy): z' = u (eq. 10), Euler."""
    return px + ux * dt, py + uy * dt


@register_jitable(inline="always")
def turn_rate(th0, th1, dt):
    """The yaw rate that turns heading th0 into th1 in dt, the short way round (the point
    mass's, whose heading is that of its velocity)."""
    return wrap(th1 - th0) / dt


@register_jitable(inline="always")
def dubins1_step(px, py, th, v, w, dt):
    """Pose (x, y, theta) after dt at speed v and yaw rate w (eq. 14): the heading at the
    step's middle moves the position; theta is not wrapped."""
    tm = th + 0.5 * w * dt
    return px + v * np.cos(tm) * dt, py + v * np.sin(tm) * dt, th + w * dt


@register_jitable(inline="always")
def dubins2_step(px, py, th, v0, w0, v, w, dt):
    """Pose (x, y, theta) after dt of the second-order Dubins model (eq. 20) whose speed and
    yaw rate go from v0, w0 to v, w over the step: trapezoidal in theta, the position moved
    at the mean speed along the mean heading; theta is not wrapped."""
    th_new = th + 0.5 * (w0 + w) * dt
    tm = 0.5 * (th + th_new)
    vm = 0.5 * (v0 + v)
    return px + vm * np.cos(tm) * dt, py + vm * np.sin(tm) * dt, th_new


@register_jitable(inline="always")
def centre_and_half_range(lo, hi):
    """(v_a, v_d) of eq. 22 for the bounds v_min, v_max (omega_a, omega_d likewise)."""
    return 0.5 * (lo + hi), 0.5 * (hi - lo)


@register_jitable(inline="always")
def from_angle(angle, centre, half_range):
    """Eq. 22: v = v_a + v_d sin(alpha) (omega = omega_a + omega_d sin(beta) likewise)."""
    return centre + half_range * np.sin(angle)


@register_jitable
def to_angle_near(x, centre, half_range, near):
    """`to_angle` of one number (for kernels): on the branch of the angle `near`."""
    a = math.asin(min(max((x - centre) / half_range, -1.0), 1.0))
    return a if math.cos(near) >= 0 else math.pi - a


def to_angle(x, centre, half_range, near=None):
    """The inverse of `from_angle` (numpy only): arcsin((x - v_a) / v_d), its argument
    clipped into [-1, 1] (the initial conditions of eq. 22); on the branch of the angle
    `near` if given (pi - arcsin where cos(near) < 0), so that alpha moves on continuously."""
    a = np.arcsin(np.clip((x - centre) / half_range, -1.0, 1.0))
    if near is None:
        return a
    return np.where(np.cos(near) >= 0, a, math.pi - a)
