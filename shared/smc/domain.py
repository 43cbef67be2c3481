"""The search region U and its grid (paper sec. IV, eq. 34).

Three frames are used and named consistently:

- *mission* frame: the scenario's own units and origin (feet in the paper);
- *unit* frame (u, v) in [0, 1]^2: the region scaled per axis to the unit square. The
  Fourier basis and the metric (eq. 2-3) live here, so phi has no unit of length and does
  not depend on where the region's origin is;
- *scaled* frame p = (x - x_min, y - y_min) / L with L = max(Lx, Ly): lengths in units of
  the region's size, angles and times unchanged. Vehicle dynamics and control laws run
  here so that the same scenario in feet or in metres gives the same trajectory up to scale.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Region:
    """Axis-aligned rectangular search region [x_min, x_max] x [y_min, y_max]."""

    x_min: float
    x_max: float
    y_min: float
    y_max: float

    def __post_init__(self) -> None:
        if not (np.isfinite([self.x_min, self.x_max, self.y_min, self.y_max]).all()):
            raise ValueError("region bounds must be finite")
        if self.x_max <= self.x_min or self.y_max <= self.y_min:
            raise ValueError("region bounds must satisfy min < max on both axes")

    @property
    def width(self) -> float:
        return self.x_max - self.x_min

    @property
    def height(self) -> float:
        return self.y_max - self.y_min

    @property
    def scale(self) -> float:
        """Reference length L that maps the mission frame to the scaled frame."""
        return max(self.width, self.height)

    @property
    def extent(self) -> tuple[float, float]:
        """Size of the region in the scaled frame, (Lx / L, Ly / L); the longer side is 1."""
        return self.width / self.scale, self.height / self.scale

    @property
    def centre(self) -> np.ndarray:
        return np.array([(self.x_min + self.x_max) / 2, (self.y_min + self.y_max) / 2])

    def contains(self, x, y) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        return (x >= self.x_min) & (x <= self.x_max) & (y >= self.y_min) & (y <= self.y_max)

    def to_unit(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Mission frame to the unit square (u, v) of the basis."""
        return (
            (np.asarray(x, dtype=float) - self.x_min) / self.width,
            (np.asarray(y, dtype=float) - self.y_min) / self.height,
        )

    def to_scaled(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Mission frame to the scaled frame of the dynamics."""
        L = self.scale
        return (
            (np.asarray(x, dtype=float) - self.x_min) / L,
            (np.asarray(y, dtype=float) - self.y_min) / L,
        )

    def from_scaled(self, px, py) -> tuple[np.ndarray, np.ndarray]:
        """Scaled frame back to the mission frame."""
        L = self.scale
        return np.asarray(px) * L + self.x_min, np.asarray(py) * L + self.y_min


@dataclass(frozen=True)
class Grid:
    """Uniform nx x ny grid of cells over a region (eq. 34); arrays are indexed [ix, iy]."""

    region: Region
    nx: int
    ny: int

    def __post_init__(self) -> None:
        if self.nx < 2 or self.ny < 2:
            raise ValueError("grid needs at least 2 cells per axis")

    @property
    def shape(self) -> tuple[int, int]:
        return self.nx, self.ny

    @property
    def x_edges(self) -> np.ndarray:
        return np.linspace(self.region.x_min, self.region.x_max, self.nx + 1)

    @property
    def y_edges(self) -> np.ndarray:
        return np.linspace(self.region.y_min, self.region.y_max, self.ny + 1)

    @property
    def x_centres(self) -> np.ndarray:
        e = self.x_edges
        return (e[:-1] + e[1:]) / 2

    @property
    def y_centres(self) -> np.ndarray:
        e = self.y_edges
        return (e[:-1] + e[1:]) / 2

    @property
    def cell_area(self) -> float:
        return (self.region.width / self.nx) * (self.region.height / self.ny)

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """Cell-centre coordinates X, Y of shape (nx, ny), indexed [ix, iy]."""
        return np.meshgrid(self.x_centres, self.y_centres, indexing="ij")
