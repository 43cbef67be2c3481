"""The vehicle models' steps and eq. 22's change of variables (smc.dynamics): the round trip
alpha -> v -> alpha on both branches, wrap's range, and each function compiled (as the
rollout kernel has it, fastmath included) against its plain numpy self."""

import math

import numpy as np
import pytest
from numba import njit

from smc import dynamics as dy

FASTMATH = {"reassoc", "contract"}  # the rollout kernel's flags


@pytest.mark.parametrize("branch", [0.0, math.pi])
def test_eq22_round_trip_on_either_branch(branch):
    """v = v_a + v_d sin(alpha) and back: arcsin on alpha's branch gives alpha again, for
    alpha around 0 (cos > 0) and around pi (cos < 0), in the speed's and the yaw rate's
    bounds."""
    rng = np.random.default_rng(1)
    alpha = branch + rng.uniform(-1.4, 1.4, 1000)  # |cos alpha| > 0.17: arcsin well posed
    for lo, hi in ((5.0, 10.0), (-0.3, 0.3)):
        c, d = dy.centre_and_half_range(lo, hi)
        assert (c, d) == pytest.approx(((lo + hi) / 2, (hi - lo) / 2))
        v = dy.from_angle(alpha, c, d)
        assert (v >= lo).all() and (v <= hi).all()
        np.testing.assert_allclose(dy.to_angle(v, c, d, near=alpha), alpha, atol=1e-12)
        if branch == 0.0:  # the initial condition of eq. 22 is this branch
            np.testing.assert_allclose(dy.to_angle(v, c, d), alpha, atol=1e-12)
    # out of bounds: clipped to the end of the range, never NaN
    assert dy.to_angle(np.array([11.0, 4.0]), 7.5, 2.5) == pytest.approx([math.pi / 2,
                                                                         -math.pi / 2])


def test_wrap_range_and_turns():
    rng = np.random.default_rng(2)
    a = np.concatenate([rng.uniform(-1e3, 1e3, 10000), [-math.pi, math.pi, 0.0, 3 * math.pi]])
    w = dy.wrap(a)
    assert (w >= -math.pi).all() and (w < math.pi).all()
    turns = (a - w) / (2 * math.pi)
    np.testing.assert_allclose(turns, np.round(turns), atol=1e-9)
    assert dy.wrap(math.pi) == -math.pi and dy.wrap(-math.pi) == -math.pi
    assert isinstance(dy.wrap(1.0), float)  # plain floats stay plain (the coordinator's)


@njit(fastmath=FASTMATH)
def _compiled(a, b, c, d, e, f, g, h):
    """Each function of smc.dynamics, compiled, element by element."""
    n = a.shape[0]
    out = np.empty((12, n))
    for i in range(n):
        out[0, i] = dy.wrap(a[i])
        out[1, i], out[2, i] = dy.point_mass_step(a[i], b[i], c[i], d[i], h[i])
        out[3, i] = dy.turn_rate(a[i], b[i], h[i])
        out[4, i], out[5, i], out[6, i] = dy.dubins1_step(a[i], b[i], c[i], d[i], e[i], h[i])
        out[7, i], out[8, i], out[9, i] = dy.dubins2_step(a[i], b[i], c[i], d[i], e[i], f[i],
                                                          g[i], h[i])
        mid, half = dy.centre_and_half_range(f[i], f[i] + g[i] ** 2)
        out[10, i] = dy.from_angle(a[i], mid, half)
        out[11, i] = dy.from_angle(b[i], c[i], d[i])
    return out


def _plain(a, b, c, d, e, f, g, h):
    return np.array([
        dy.wrap(a), *dy.point_mass_step(a, b, c, d, h), dy.turn_rate(a, b, h),
        *dy.dubins1_step(a, b, c, d, e, h), *dy.dubins2_step(a, b, c, d, e, f, g, h),
        dy.from_angle(a, *dy.centre_and_half_range(f, f + g ** 2)), dy.from_angle(b, c, d),
    ])


def test_compiled_and_numpy_agree():
    rng = np.random.default_rng(3)
    n = 5000
    args = [rng.uniform(-10.0, 10.0, n) for _ in range(7)] + [rng.uniform(0.01, 0.5, n)]
    got, want = _compiled(*args), _plain(*args)
    np.testing.assert_array_equal(got[0], want[0])  # wrap: compiled apart, no fastmath
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-13)
