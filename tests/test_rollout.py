"""The compiled rollout kernel against the plain-numpy oracle, for every model."""

import numpy as np
import pytest

from smc.basis import Basis
from smc.reference import rollout_numpy
from smc.rollout import rollout
from smc.vehicles import Limits


@pytest.mark.parametrize("model", [0, 1, 2])
def test_kernel_matches_numpy_reference(model):
    b = Basis(20)
    rng = np.random.default_rng(model)
    mu = b.decompose(rng.uniform(0.2, 1.0, (30, 30)))
    ih = 1 / np.sqrt(np.where(b.k == 0, 1.0, 0.5))
    N, n = 5, 60
    state = np.zeros((N, 7))
    state[:, 0] = rng.uniform(-0.1, 1.0, N)  # some start outside (boundary control)
    state[0, 0] = -0.05
    state[:, 1] = rng.uniform(0.0, 0.6, N)
    state[:, 2] = rng.uniform(-3, 3, N)
    state[:, 3] = 0.0375
    lim = Limits().scaled(200.0)
    S0 = rng.normal(scale=2.0, size=mu.shape)
    out = []
    for fn in (rollout, rollout_numpy):
        S, st, rec = S0.copy(), state.copy(), np.empty((n + 1, N, 5))
        t_in = fn(model, n, 0.05, S, mu, b.Lambda, ih, 1.0, 0.6, lim, st, rec)
        out.append((S, st, rec, t_in))
    (S1, st1, r1, t1), (S2, st2, r2, t2) = out
    np.testing.assert_allclose(r1, r2, atol=1e-9)
    np.testing.assert_allclose(st1, st2, atol=1e-9)
    np.testing.assert_allclose(S1, S2, atol=1e-8)
    assert t1 == pytest.approx(t2)
    assert t1 < N * n * 0.05  # somebody was outside for a while
