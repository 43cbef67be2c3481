"""Search priors mu(x) on the grid (sec. II.A, IV.1): uniform, Gaussian mixtures,
zero-prior zones (polygons) for non-convex domains, and grids loaded from .npy files.

Every builder returns a non-negative density of shape (nx, ny), indexed [ix, iy], on the
grid's cell centres; `Basis.decompose` normalises it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from smc.domain import Grid


def uniform(grid: Grid) -> np.ndarray:
    return np.ones(grid.shape)


def gaussian_mixture(grid: Grid, means: Sequence, covs: Sequence, weights: Sequence) -> np.ndarray:
    """sum_i w_i G(x; m_i, P_i), each Gaussian normalised over the plane, then restricted to
    the region (as Fig. 4a: 'restricted to the green square box')."""
    X, Y = grid.mesh()
    pts = np.stack([X, Y], axis=-1)
    density = np.zeros(grid.shape)
    for m, P, w in zip(means, covs, weights, strict=True):
        density += w * gaussian(pts, np.asarray(m, float), np.asarray(P, float))
    return density


def gaussian(pts: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Bivariate normal density G(x; mean, cov) at points (..., 2) (eq. 29)."""
    d = pts - mean
    inv = np.linalg.inv(cov)
    q = np.einsum("...i,ij,...j->...", d, inv, d)
    return np.exp(-0.5 * q) / (2 * np.pi * np.sqrt(np.linalg.det(cov)))


def zone_mask(grid: Grid, polygons: Sequence[Sequence[Sequence[float]]]) -> np.ndarray:
    """True on cells whose centre lies inside any of the polygons (mission frame)."""
    from matplotlib.path import Path  # imports matplotlib (~0.3 s): only where zones are

    X, Y = grid.mesh()
    pts = np.column_stack([X.ravel(), Y.ravel()])
    mask = np.zeros(X.size, dtype=bool)
    for poly in polygons:
        mask |= Path(np.asarray(poly, dtype=float)).contains_points(pts)
    return mask.reshape(grid.shape)


def in_zones(x, y, polygons) -> np.ndarray:
    """True for points (mission frame) inside any of the polygons."""
    from matplotlib.path import Path

    pts = np.column_stack([np.ravel(x), np.ravel(y)])
    inside = np.zeros(len(pts), dtype=bool)
    for poly in polygons:
        inside |= Path(np.asarray(poly, dtype=float)).contains_points(pts)
    return inside.reshape(np.shape(x))


def load_grid(path, grid: Grid) -> np.ndarray:
    """A density saved with numpy.save, shape (nx, ny) indexed [ix, iy]."""
    density = np.load(path, allow_pickle=False)
    if density.shape != grid.shape:
        raise ValueError(f"grid file has shape {density.shape}, expected {grid.shape}")
    if not np.issubdtype(density.dtype, np.number):
        raise ValueError(f"grid file holds {density.dtype}, expected numbers")
    density = density.astype(float)
    if not np.isfinite(density).all() or (density < 0).any():
        raise ValueError("grid file must hold finite, non-negative values")
    return density
