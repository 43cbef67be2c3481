"""Neumann cosine basis on the unit square, prior coefficients and reconstruction (eq. 2-5).

f_k(u, v) = cos(pi k1 u) cos(pi k2 v) / h_k, with h_k chosen so that ||f_k||_2 = 1 on the
unit square: h_k^2 = a_k1 a_k2, a_0 = 1, a_k = 1/2 otherwise. Modes k1, k2 = 0..K.
Lambda_k = (1 + pi^2 (k1^2 + k2^2))^(-3/2): the H^{-3/2} Sobolev weight of eq. 3 with the
wave-number vector pi (k1, k2) of the unit square.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.fft


@dataclass(frozen=True)
class Basis:
    """Everything that depends only on the modes, computed once (K = 50 in the paper)."""

    K: int
    k: np.ndarray = field(init=False, repr=False)  # (K+1,) mode numbers 0..K
    Lambda: np.ndarray = field(init=False, repr=False)  # (K+1, K+1) eq. 3
    h: np.ndarray = field(init=False, repr=False)  # (K+1, K+1) normalisers h_k

    def __post_init__(self) -> None:
        if self.K < 1:
            raise ValueError("K must be at least 1")
        k = np.arange(self.K + 1, dtype=float)
        k1, k2 = np.meshgrid(k, k, indexing="ij")
        a = np.where(k == 0, 1.0, 0.5)
        object.__setattr__(self, "k", k)
        object.__setattr__(self, "Lambda", (1.0 + np.pi**2 * (k1**2 + k2**2)) ** -1.5)
        object.__setattr__(self, "h", np.sqrt(np.outer(a, a)))

    @property
    def n_modes(self) -> int:
        return (self.K + 1) ** 2

    # -- evaluation ---------------------------------------------------------------------
    def values(self, u, v) -> np.ndarray:
        """f_k at points (u, v) of the unit square: shape (n, K+1, K+1)."""
        cu, cv = self._cos(u), self._cos(v)
        return cu[:, :, None] * cv[:, None, :] / self.h

    def gradient(self, u, v) -> np.ndarray:
        """Gradient of f_k in the unit frame: shape (n, 2, K+1, K+1)."""
        pk = np.pi * self.k
        cu, cv = self._cos(u), self._cos(v)
        su = np.sin(np.outer(np.atleast_1d(u), pk))
        sv = np.sin(np.outer(np.atleast_1d(v), pk))
        du = -(pk * su)[:, :, None] * cv[:, None, :] / self.h
        dv = -cu[:, :, None] * (pk * sv)[:, None, :] / self.h
        return np.stack([du, dv], axis=1)

    def _cos(self, u) -> np.ndarray:
        return np.cos(np.outer(np.atleast_1d(np.asarray(u, dtype=float)), np.pi * self.k))

    # -- decomposition ------------------------------------------------------------------
    def decompose(self, density: np.ndarray) -> np.ndarray:
        """mu_k = <mu, f_k> of a cell-centred density grid (nx, ny), by a 2-D DCT-II.

        The density is first normalised to integrate to one over the region, so mu_0 = 1.
        The DCT-II sum equals the midpoint quadrature on cell centres exactly; modes at or
        beyond the grid's Nyquist index follow from the DCT's symmetry X_{2n-m} = -X_m.
        """
        d = _normalised(density)
        nx, ny = d.shape
        X = scipy.fft.dctn(d, type=2, norm=None)  # 2^2 * sum d cos cos
        X = _extend_dct(_extend_dct(X, self.K + 1, axis=0), self.K + 1, axis=1)
        return X / (4.0 * nx * ny) / self.h

    def decompose_quadrature(self, density: np.ndarray) -> np.ndarray:
        """The same mu_k by direct midpoint quadrature: the reference for decompose()."""
        d = _normalised(density)
        nx, ny = d.shape
        cx = np.cos(np.pi * np.outer(self.k, (np.arange(nx) + 0.5) / nx))
        cy = np.cos(np.pi * np.outer(self.k, (np.arange(ny) + 0.5) / ny))
        return cx @ d @ cy.T / (nx * ny) / self.h

    def reconstruct(self, coeffs: np.ndarray, nx: int, ny: int) -> np.ndarray:
        """sum_k coeffs_k f_k on the cell centres of an nx x ny grid (the inverse of decompose)."""
        cx = np.cos(np.pi * np.outer(self.k, (np.arange(nx) + 0.5) / nx))
        cy = np.cos(np.pi * np.outer(self.k, (np.arange(ny) + 0.5) / ny))
        return cx.T @ (coeffs / self.h) @ cy


def _normalised(density: np.ndarray) -> np.ndarray:
    d = np.asarray(density, dtype=float)
    if d.ndim != 2:
        raise ValueError(f"density must be a 2-D grid, got shape {d.shape}")
    if not np.isfinite(d).all() or (d < 0).any():
        raise ValueError("density must be finite and non-negative")
    total = d.mean()
    if total <= 0:
        raise ValueError("density is zero everywhere")
    return d / total


def _extend_dct(X: np.ndarray, m: int, axis: int) -> np.ndarray:
    """DCT-II coefficients 0..m-1 along an axis, from the n computed ones.

    X_n = 0 and X_{2n-j} = -X_j, X_{2n+j} = X_j (period 4n up to sign): the cosines of a
    grid of n cell centres alias exactly, so this is still the midpoint quadrature.
    """
    n = X.shape[axis]
    j = np.arange(m) % (4 * n)
    sign = np.ones(m)
    idx = j.copy()
    upper = (j > n) & (j < 3 * n)
    idx[upper] = np.abs(2 * n - j[upper])
    sign[upper] = -1.0
    tail = j >= 3 * n
    idx[tail] = 4 * n - j[tail]
    zero = (j == n) | (j == 3 * n)
    idx[zero] = 0
    out = np.take(X, idx, axis=axis)
    shape = [1] * X.ndim
    shape[axis] = m
    out = out * sign.reshape(shape)
    if zero.any():
        sl = [slice(None)] * X.ndim
        sl[axis] = np.flatnonzero(zero)
        out[tuple(sl)] = 0.0
    return out
