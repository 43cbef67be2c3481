"""Neumann cosine basis on the unit square, prior coefficients and reconstruction (eq. 2-5).

f_k(u, v) = cos(pi k1 u) cos(pi k2 v) / h_k, with h_k chosen so that ||f_k||_2 = 1 on the
unit square: h_k^2 = a_k1 a_k2, a_0 = 1, a_k = 1/2 otherwise. Modes k1, k2 = 0..K.
Lambda_k = (1 + pi^2 (k1^2 + k2^2))^(-3/2): the H^{-3/2} Sobolev weight of eq. 3 with the
wave-number vector pi (k1, k2) of the unit square.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np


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
        X = dct2(dct2(d, axis=0), axis=1)  # 2^2 * sum d cos cos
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


def dct2(x: np.ndarray, axis: int) -> np.ndarray:
    """The unnormalised DCT-II along an axis, X_k = 2 sum_n x_n cos(pi k (2n + 1) / 2N):
    scipy.fft.dct(x, type=2, axis=axis), the same bits, without importing scipy.fft (0.13 s
    of `smc sim`'s start-up, most of it scipy's array-API layer). It is pocketfft's
    algorithm, as scipy runs it, on numpy's pocketfft: one real backward FFT of length N
    between a butterfly and a twiddle (any other rounding would change seeded missions
    downstream; tests/test_basis.py holds it to scipy.fft bit for bit)."""
    c = np.moveaxis(np.asarray(x, dtype=float), axis, -1)
    N = c.shape[-1]
    m, half = (N - 1) // 2, (N + 1) // 2
    # c[0] and (N even) c[N-1] doubled; each pair (c[k], c[k+1]), k odd, k < N-1, becomes
    # (c[k+1] + c[k], c[k+1] - c[k]); read as FFTPACK's half-complex r0, r1, i1, r2, ...
    Z = np.zeros(c.shape[:-1] + (N // 2 + 1,), dtype=complex)
    np.multiply(c[..., 0], 2.0, out=Z.real[..., 0])
    a, b = c[..., 2:2 * m + 1:2], c[..., 1:2 * m:2]
    np.add(a, b, out=Z.real[..., 1:m + 1])
    np.subtract(a, b, out=Z.imag[..., 1:m + 1])
    if N % 2 == 0 and N > 1:
        np.multiply(c[..., N - 1], 2.0, out=Z.real[..., N // 2])
    r = np.fft.irfft(Z, n=N, axis=-1, norm="forward")  # unscaled, as pocketfft's exec
    tw = _twiddles(N)
    k = np.arange(1, half)
    w, wc = tw[k - 1], tw[N - k - 1]  # the twiddles of k and of N - k
    rk, rkc = r[..., 1:half], r[..., N - 1:N - half:-1]
    t1 = w * rkc
    t1 += wc * rk
    t2 = w * rk
    t2 -= wc * rkc
    np.add(t1, t2, out=rk)
    rk *= 0.5
    np.subtract(t1, t2, out=rkc)
    rkc *= 0.5
    if N % 2 == 0:
        r[..., half] *= tw[half - 1]
    return np.moveaxis(r, -1, axis)


_PI = np.longdouble("3.141592653589793238462643383279502884197")


@lru_cache(maxsize=16)
def _twiddles(N: int) -> np.ndarray:
    """cos(2 pi i / 4N) for i = 1..N, rounded as pocketfft's sincos_2pibyn(4N) rounds
    them: cos and sin of multiples of pi / 16N (libm, by octant), then the product of a
    fine and a coarse table entry."""
    n = 4 * N
    ang = float(np.longdouble(0.25) * _PI / np.longdouble(n))
    nval = (n + 2) // 2
    shift = 1
    while (1 << shift) * (1 << shift) < nval:
        shift += 1
    mask = (1 << shift) - 1
    fine = [(1.0, 0.0)] + [_unity_root(i, n, ang) for i in range(1, mask + 1)]
    coarse = [(1.0, 0.0)] + [_unity_root(i * (mask + 1), n, ang)
                             for i in range(1, (nval + mask) // (mask + 1))]
    out = np.empty(N)
    for i in range(1, N + 1):
        (ar, ai), (br, bi) = fine[i & mask], coarse[i >> shift]
        out[i - 1] = ar * br - ai * bi
    return out


def _unity_root(x: int, n: int, ang: float) -> tuple[float, float]:
    """(cos, sin) of 2 pi x / n from the octant's own cos or sin (ang = pi / 4n)."""
    x <<= 3
    if x < 4 * n:
        if x < 2 * n:
            if x < n:
                return math.cos(x * ang), math.sin(x * ang)
            return math.sin((2 * n - x) * ang), math.cos((2 * n - x) * ang)
        x -= 2 * n
        if x < n:
            return -math.sin(x * ang), math.cos(x * ang)
        return -math.cos((2 * n - x) * ang), math.sin((2 * n - x) * ang)
    x = 8 * n - x
    if x < 2 * n:
        if x < n:
            return math.cos(x * ang), -math.sin(x * ang)
        return math.sin((2 * n - x) * ang), -math.cos((2 * n - x) * ang)
    x -= 2 * n
    if x < n:
        return -math.sin(x * ang), -math.cos(x * ang)
    return -math.cos((2 * n - x) * ang), -math.sin((2 * n - x) * ang)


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
