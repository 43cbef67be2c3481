"""The adapted search prior of eq. 28-29, in coefficient space:

    mu_t = w_0 mu^0 + sum_i w_i G(x; x_i, P_i)

The cosine coefficients of each Gaussian, clipped to the region and renormalised there,
are computed in closed form per axis (the basis is separable and RLS keeps P diagonal),
with the Faddeeva function for numerical stability: no grid and no DCT per update. A
Gaussian with correlated covariance falls back to quadrature on the mission grid.
"""

from __future__ import annotations

import numpy as np

from smc.basis import Basis
from smc.domain import Grid, Region
from smc.prior import gaussian

SQRT2 = np.sqrt(2.0)


def clipped_gaussian_cosines(k: np.ndarray, m: float, s: float) -> np.ndarray:
    """c_k = int_0^1 cos(pi k u) N(u; m, s^2) du for every k (unit-interval frame).

    With t = pi k s and Phi the normal CDF extended to complex arguments,
    c_k = Re[exp(i pi k m) (F(b) - F(a))], a = -m/s, b = (1-m)/s,
    F(x) = exp(-t^2/2) Phi(x - i t), evaluated through w(z) = exp(-z^2) erfc(-iz) so that
    no intermediate overflows: for x <= 0, F(x) = exp(-x^2/2 + i x t) w((-t - i x)/sqrt2)/2,
    and for x > 0, F(x) = exp(-t^2/2) - conj(F(-x)).
    """
    if not s > 0:
        raise ValueError("s must be positive")
    t = np.pi * np.asarray(k, float) * s
    a, b = -m / s, (1.0 - m) / s
    return np.real(np.exp(1j * np.pi * k * m) * (_F(b, t) - _F(a, t)))


def _F(x: float, t: np.ndarray) -> np.ndarray:
    from scipy.special import wofz  # at the first belief: scipy.special is 0.1 s to import

    if x <= 0:
        return 0.5 * np.exp(-0.5 * x * x + 1j * x * t) * wofz((-t - 1j * x) / SQRT2)
    return np.exp(-0.5 * t * t) - np.conj(_F(-x, t))


def gaussian_coefficients(basis: Basis, region: Region, mean, cov,
                          grid: Grid | None = None) -> np.ndarray:
    """mu_k of G(x; mean, cov) clipped to the region and normalised to unit mass in it."""
    mean = np.asarray(mean, float)
    cov = np.asarray(cov, float)
    if abs(cov[0, 1]) > 1e-9 * np.sqrt(cov[0, 0] * cov[1, 1]):
        if grid is None:
            raise ValueError("a correlated covariance needs the grid for quadrature")
        X, Y = grid.mesh()
        return basis.decompose(gaussian(np.stack([X, Y], -1), mean, cov))
    u, v = region.to_unit(mean[0], mean[1])
    su = np.sqrt(cov[0, 0]) / region.width
    sv = np.sqrt(cov[1, 1]) / region.height
    cu = clipped_gaussian_cosines(basis.k, float(u), su)
    cv = clipped_gaussian_cosines(basis.k, float(v), sv)
    from scipy.special import ndtr

    mass = (ndtr((1 - u) / su) - ndtr(-u / su)) * (ndtr((1 - v) / sv) - ndtr(-v / sv))
    if mass <= 1e-12:  # a Gaussian entirely outside the region carries no search effort
        return np.zeros((basis.K + 1,) * 2)
    return np.outer(cu, cv) / basis.h / mass


def adapted(mu0: np.ndarray, w0: float, components: list[tuple[float, np.ndarray]],
            ) -> np.ndarray:
    """mu_t of eq. 28 from the initial prior's coefficients and (w_i, mu_i) pairs,
    renormalised so that mu_0 = 1 (a distribution over U)."""
    total = w0 * mu0
    mass = w0
    for w, mu_i in components:
        if w > 0 and mu_i[0, 0] > 0:
            total = total + w * mu_i
            mass += w * mu_i[0, 0]
    if mass <= 0:
        return mu0
    return total / mass


def of_tracks(basis: Basis, region: Region, grid: Grid, mu0: np.ndarray, w0: float,
              tracks) -> tuple[np.ndarray, list[tuple[int, str]]]:
    """mu_t of eq. 28 from fusion's tracks (TargetBelief: x, y, cov, weight), and the
    (track, reason) of each left out because its covariance is no Gaussian's."""
    comps, bad = [], []
    for b in tracks:
        if b.weight <= 0:
            continue
        cov = np.array([[b.cov[0], b.cov[1]], [b.cov[1], b.cov[2]]])
        try:
            np.linalg.cholesky(cov)  # a Gaussian needs a positive-definite covariance
            comps.append((b.weight, gaussian_coefficients(basis, region, (b.x, b.y), cov,
                                                          grid)))
        except (np.linalg.LinAlgError, ValueError) as e:
            bad.append((b.track, str(e)))
    return adapted(mu0, w0, comps), bad
