"""The control laws against the paper's formulas, case by case (eq. 12, 16-19, 24-27, 31-32)."""

import math

import numpy as np
import pytest

from smc.control import dubins1, dubins2, point_mass


def test_point_mass_moves_against_B_at_full_speed():
    ux, uy = point_mass(3.0, -4.0, 2.0)
    assert (ux, uy) == pytest.approx((-1.2, 1.6))
    assert point_mass(0.0, 0.0, 2.0) == (0.0, 0.0)


@pytest.mark.parametrize("Bx,By,theta,v,w", [
    (1.0, 0.0, 0.0, 5.0, -0.3),       # Gamma_v = 1 >= 0: v_min; Gamma_w = 0 >= 0: w_min
    (-1.0, 0.0, 0.0, 10.0, -0.3),     # Gamma_v < 0: v_max
    (0.0, 1.0, 0.0, 5.0, -0.3),       # Gamma_w = 1 >= 0: w_min
    (0.0, -1.0, 0.0, 5.0, 0.3),       # Gamma_w < 0: w_max
    (1.0, 1.0, math.pi, 10.0, 0.3),   # heading -x: Gamma_v = -1, Gamma_w = -1
])
def test_dubins1_bang_bang(Bx, By, theta, v, w):
    """v = v_min iff Gamma_v >= 0, omega = omega_min iff Gamma_w >= 0 (eq. 16-19)."""
    assert dubins1(Bx, By, theta, 5.0, 10.0, -0.3, 0.3) == pytest.approx((v, w))


def test_dubins2_switching_functions_by_hand():
    # Gamma_v = (c_v v + B.e) cos(alpha); Gamma_w = (c_w w + v B x e) cos(beta)  (eq. 26-27)
    Bx, By, v, th, w, al, be = 0.2, -0.5, 0.04, 0.3, 0.1, 0.2, -0.4
    c_v, c_w = 0.01, 0.25
    gv = (c_v * v + Bx * math.cos(th) + By * math.sin(th)) * math.cos(al)
    gw = (c_w * w - v * Bx * math.sin(th) + v * By * math.cos(th)) * math.cos(be)
    Fb, Tb = dubins2(Bx, By, v, th, w, al, be, c_v, c_w, -1.0, 2.0, -3.0, 4.0, False)
    assert Fb == (-1.0 if gv >= 0 else 2.0)
    assert Tb == (-3.0 if gw >= 0 else 4.0)
    # The boundary law (eq. 32) drops the factor v in Gamma_w: with c_w w small and
    # v tiny the two laws pick opposite torques here.
    Fb2, Tb2 = dubins2(0.0, 1.0, 1e-3, 0.0, -0.05, 0.0, 0.0, 0.0, c_w, -1.0, 2.0, -3.0, 4.0,
                       True)
    assert Tb2 == -3.0  # c_w w + across = -0.0125 + 1 >= 0
    Fb3, Tb3 = dubins2(0.0, 1.0, 1e-3, 0.0, -0.05, 0.0, 0.0, 0.0, c_w, -1.0, 2.0, -3.0, 4.0,
                       False)
    assert Tb3 == 4.0  # c_w w + v across = -0.0125 + 0.001 < 0


def test_boundary_control_turns_toward_the_middle():
    """Outside the region B := z - z_mid, so Gamma_w < 0 turns left when the middle is left."""
    # Vehicle east of the middle heading north: the middle is to its left (west).
    rel = np.array([1.0, 0.0])  # z - z_mid
    v, w = dubins1(rel[0], rel[1], math.pi / 2, 5.0, 10.0, -0.3, 0.3)
    assert w == 0.3  # counter-clockwise = towards -x
    assert v == 5.0  # heading across, Gamma_v = 0 -> v_min
