"""SMC feedback laws for the three vehicle models and the boundary control (sec. II.B, III.A).

Scalar, compiled functions of one vehicle: the rollout kernel calls them per vehicle-step,
and tests call them directly. B = (B_x, B_y) is the coverage gradient of eq. 13 in the
scaled frame; outside the region the rollout passes z - z_mid in its place (eq. 31-32).
"""

from __future__ import annotations

import math

from numba import njit


@njit(cache=True)
def point_mass(Bx, By, v_max):
    """u = -v_max B / ||B|| (eq. 12); at rest while B = 0 (the first instant of a mission)."""
    n = math.hypot(Bx, By)
    if n == 0.0:
        return 0.0, 0.0
    return -v_max * Bx / n, -v_max * By / n


@njit(cache=True)
def dubins1(Bx, By, theta, v_min, v_max, w_min, w_max):
    """Bang-bang speed and yaw rate of the first-order Dubins model (eq. 16-19)."""
    c, s = math.cos(theta), math.sin(theta)
    gamma_v = Bx * c + By * s  # eq. 18
    gamma_w = -Bx * s + By * c  # eq. 19
    v = v_min if gamma_v >= 0.0 else v_max
    w = w_min if gamma_w >= 0.0 else w_max
    return v, w


@njit(cache=True)
def dubins2(Bx, By, v, theta, w, alpha, beta, c_v, c_w, Fb_min, Fb_max, Tb_min, Tb_max,
            boundary):
    """Bang-bang normalised thrust and torque of the second-order Dubins model.

    Coverage: eq. 24-27. Boundary (eq. 31-32): the same switching with (z - z_mid) for B
    and without the factor v in Gamma_omega. Returns (F_bar, T_bar).
    """
    c, s = math.cos(theta), math.sin(theta)
    along = Bx * c + By * s
    across = -Bx * s + By * c
    gamma_v = (c_v * v + along) * math.cos(alpha)  # eq. 26 / 31
    if boundary:
        gamma_w = (c_w * w + across) * math.cos(beta)  # eq. 32
    else:
        gamma_w = (c_w * w + v * across) * math.cos(beta)  # eq. 27
    Fb = Fb_min if gamma_v >= 0.0 else Fb_max  # eq. 24
    Tb = Tb_min if gamma_w >= 0.0 else Tb_max  # eq. 25
    return Fb, Tb
