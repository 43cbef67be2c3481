"""The cosine basis, prior coefficients and reconstruction: the bugs public SMC codes carry
(wrong h_k on axis modes, |k| in place of |k|^2, DCT scaling) are each pinned here."""

import numpy as np
import pytest
import scipy.fft

from smc.basis import Basis, dct2
from smc.rollout import coverage_gradient


def midpoint_grid(n):
    c = (np.arange(n) + 0.5) / n
    return np.meshgrid(c, c, indexing="ij")


def test_f_k_orthonormal_on_unit_square():
    b = Basis(8)
    n = 400
    U, V = midpoint_grid(n)
    F = b.values(U.ravel(), V.ravel()).reshape(n * n, -1)
    gram = F.T @ F / (n * n)
    np.testing.assert_allclose(gram, np.eye(b.n_modes), atol=1e-10)


def test_axis_modes_have_unit_norm():
    """h_k of (k, 0) and (0, k) is 1/sqrt(2), not 1/2 (a bug seen in public codes)."""
    b = Basis(5)
    assert b.h[0, 0] == 1.0
    np.testing.assert_allclose(b.h[3, 0], np.sqrt(0.5))
    np.testing.assert_allclose(b.h[0, 4], np.sqrt(0.5))
    np.testing.assert_allclose(b.h[2, 3], 0.5)


def test_lambda_uses_squared_wavenumber():
    b = Basis(4)
    assert b.Lambda[0, 0] == 1.0
    np.testing.assert_allclose(b.Lambda[1, 0], (1 + np.pi**2) ** -1.5)
    np.testing.assert_allclose(b.Lambda[2, 3], (1 + np.pi**2 * 13) ** -1.5)


@pytest.mark.parametrize("shape", [(50, 50), (37, 23), (20, 31)])
def test_mu_0_is_one(shape):
    rng = np.random.default_rng(1)
    mu = Basis(50).decompose(rng.uniform(0, 3, shape))
    assert mu[0, 0] == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("shape,K", [((50, 50), 50), ((20, 31), 50), ((500, 500), 50),
                                     ((64, 64), 10), ((7, 9), 40)])
def test_dct_equals_direct_quadrature(shape, K):
    """Including modes beyond the grid's Nyquist index, where the DCT is extended."""
    rng = np.random.default_rng(2)
    d = rng.uniform(0, 1, shape)
    b = Basis(K)
    np.testing.assert_allclose(b.decompose(d), b.decompose_quadrature(d), atol=1e-12)


@pytest.mark.parametrize("shape", [(1, 1), (1, 2), (2, 3), (7, 9), (37, 23), (50, 50),
                                   (64, 64), (200, 199), (500, 500)])
def test_dct_is_scipy_fft_bit_for_bit(shape):
    """numpy's DCT-II (smc.basis.dct2) against scipy.fft's, which decompose() used: the same
    bits, or every seeded mission would fly otherwise (a DCT by Makhoul's FFT, within 2e-16,
    changed the point-mass ideal bimodal run's trajectory)."""
    rng = np.random.default_rng(6)
    d = rng.uniform(0, 1, shape) * 10.0 ** rng.integers(-5, 5)
    for axis in (0, 1):
        assert np.array_equal(dct2(d, axis), scipy.fft.dct(d, type=2, axis=axis))
    assert np.array_equal(dct2(dct2(d, 0), 1), scipy.fft.dctn(d, type=2, norm=None))


def test_dct_is_scipy_fft_bit_for_bit_at_every_length_to_300():
    rng = np.random.default_rng(7)
    for n in range(1, 301):
        x = rng.normal(size=(3, n))
        assert np.array_equal(dct2(x, 1), scipy.fft.dct(x, type=2, axis=1)), n


def test_decompose_reconstruct_round_trip_is_exact_with_enough_modes():
    rng = np.random.default_rng(3)
    d = rng.uniform(0, 1, (50, 50))
    b = Basis(50)  # modes 0..50 >= the 50 DCT modes of a 50-cell grid
    back = b.reconstruct(b.decompose(d), 50, 50)
    np.testing.assert_allclose(back, d / d.mean(), atol=1e-10)


def test_reconstruct_smooth_prior_with_fewer_modes():
    n = 200
    U, V = midpoint_grid(n)
    # Flat at the edges (Neumann-compatible), so the cosine series converges spectrally.
    d = np.exp(-((U - 0.5) ** 2 + (V - 0.45) ** 2) / (2 * 0.08**2))
    b = Basis(30)
    back = b.reconstruct(b.decompose(d), n, n)
    ref = d / d.mean()
    assert np.abs(back - ref).max() < 1e-6 * ref.max()


def test_mu_of_a_single_mode_picks_it_out():
    n = 64
    U, V = midpoint_grid(n)
    b = Basis(10)
    d = 1.0 + 0.5 * np.cos(3 * np.pi * U) * np.cos(2 * np.pi * V)
    mu = b.decompose(d)
    expected = np.zeros_like(mu)
    expected[0, 0] = 1.0
    expected[3, 2] = 0.5 * b.h[3, 2]  # <0.5 cos cos, cos cos / h> = 0.5 h^2 / h
    np.testing.assert_allclose(mu, expected, atol=1e-12)


def test_gradient_of_f_k_against_finite_differences():
    b = Basis(12)
    rng = np.random.default_rng(4)
    u, v = rng.uniform(0.05, 0.95, 20), rng.uniform(0.05, 0.95, 20)
    g = b.gradient(u, v)
    eps = 1e-6
    fd_u = (b.values(u + eps, v) - b.values(u - eps, v)) / (2 * eps)
    fd_v = (b.values(u, v + eps) - b.values(u, v - eps)) / (2 * eps)
    np.testing.assert_allclose(g[:, 0], fd_u, atol=1e-6)
    np.testing.assert_allclose(g[:, 1], fd_v, atol=1e-6)


def test_kernel_gradient_equals_sum_over_modes():
    """The compiled B (eq. 13) equals sum_k Lambda_k S_k grad f_k done the slow way."""
    b = Basis(50)
    rng = np.random.default_rng(5)
    S = rng.normal(size=(51, 51))
    ih = 1 / np.sqrt(np.where(b.k == 0, 1.0, 0.5))
    for u, v in rng.uniform(0, 1, (10, 2)):
        ref = np.einsum("k,dk->d", (b.Lambda * S).ravel(),
                        b.gradient(u, v)[0].reshape(2, -1))
        np.testing.assert_allclose(coverage_gradient(S, b.Lambda, ih, u, v), ref, rtol=1e-10,
                                   atol=1e-12)


def test_decompose_rejects_bad_density():
    b = Basis(5)
    with pytest.raises(ValueError, match="zero everywhere"):
        b.decompose(np.zeros((10, 10)))
    with pytest.raises(ValueError, match="finite"):
        b.decompose(np.full((10, 10), np.nan))
    with pytest.raises(ValueError, match="2-D"):
        b.decompose(np.ones(10))
