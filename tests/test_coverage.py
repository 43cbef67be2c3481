"""The shared coverage state (eq. 8-9) and the metric (eq. 2-3, 7)."""

import numpy as np
import pytest

from smc.basis import Basis
from smc.coverage import CoverageState
from smc.domain import Region
from smc.metric import phi, phi_from_coefficients, potential


@pytest.fixture
def setup():
    region = Region(10.0, 60.0, -20.0, 80.0)  # not square, not at the origin
    b = Basis(20)
    rng = np.random.default_rng(0)
    mu = b.decompose(rng.uniform(0.5, 1.5, (30, 40)))
    return region, b, mu


def test_S_equals_time_average_definition(setup):
    """S_k = (c_k - mu_k) N t with c_k the time average of f_k along the paths (eq. 4, 8)."""
    region, b, mu = setup
    rng = np.random.default_rng(1)
    x = rng.uniform(region.x_min, region.x_max, (200, 3))
    y = rng.uniform(region.y_min, region.y_max, (200, 3))
    cov = CoverageState(b, region, mu)
    dt = 0.1
    for i in range(200):
        cov.add_samples(x[i], y[i], dt)
    u, v = region.to_unit(x.ravel(), y.ravel())
    c = b.values(u, v).mean(axis=0)
    Nt = 3 * 200 * dt
    np.testing.assert_allclose(cov.S, (c - mu) * Nt, atol=1e-9)
    assert cov.vehicle_time == pytest.approx(Nt)
    assert cov.phi == pytest.approx(phi_from_coefficients(c, mu, b.Lambda), rel=1e-10)
    assert potential(cov.S, b.Lambda) == pytest.approx(0.5 * Nt**2 * cov.phi**2, rel=1e-10)


def test_batch_and_stepwise_updates_agree(setup):
    region, b, mu = setup
    rng = np.random.default_rng(2)
    x = rng.uniform(region.x_min, region.x_max, (50, 2))
    y = rng.uniform(region.y_min, region.y_max, (50, 2))
    a, c = CoverageState(b, region, mu), CoverageState(b, region, mu)
    a.add_samples(x, y, 0.05)
    for i in range(50):
        c.add_samples(x[i], y[i], 0.05)
    np.testing.assert_allclose(a.S, c.S, atol=1e-10)
    assert a.t == pytest.approx(c.t)


def test_time_outside_region_is_not_coverage(setup):
    region, b, mu = setup
    cov = CoverageState(b, region, mu)
    cov.add_samples([region.x_min - 5.0, 30.0], [0.0, 0.0], 1.0)
    assert cov.vehicle_time == pytest.approx(1.0)
    assert cov.t == pytest.approx(1.0)


def test_phi_is_zero_when_coverage_matches_prior():
    b = Basis(10)
    S = np.zeros((11, 11))
    assert phi(S, 5.0, b.Lambda) == 0.0
    assert np.isnan(phi(S, 0.0, b.Lambda))


def test_set_prior_keeps_what_was_flown(setup):
    """Changing mu_k keeps c_k N t: S_k + mu_k N t is invariant."""
    region, b, mu = setup
    cov = CoverageState(b, region, mu)
    rng = np.random.default_rng(3)
    cov.add_samples(rng.uniform(10, 60, (20, 2)), rng.uniform(-20, 80, (20, 2)), 0.5)
    flown = cov.S + mu * cov.vehicle_time
    new_mu = b.decompose(rng.uniform(0, 1, (30, 40)))
    cov.set_prior(new_mu)
    np.testing.assert_allclose(cov.S + new_mu * cov.vehicle_time, flown, atol=1e-9)


def test_add_samples_rejects_nan(setup):
    region, b, mu = setup
    cov = CoverageState(b, region, mu)
    with pytest.raises(ValueError, match="finite"):
        cov.add_samples([np.nan], [1.0], 0.1)
    assert cov.vehicle_time == 0.0
