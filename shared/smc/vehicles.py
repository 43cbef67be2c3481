"""Vehicle abstractions of the planner (sec. II.B): limits and state.

`Limits` holds the bounds of eq. 11, 15 and 21 and the damping coefficients of eq. 23 in
the mission frame; `Limits.scaled` gives them in the scaled frame of the dynamics
(lengths divided by the region's reference length L, times and angles unchanged).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np


class Model(IntEnum):
    """The three vehicle abstractions of sec. II.B."""

    POINT = 0  # point mass, eq. 10-12
    DUBINS1 = 1  # first-order Dubins, eq. 14-19
    DUBINS2 = 2  # second-order Dubins, eq. 20-27

    @classmethod
    def parse(cls, name: str) -> Model:
        names = {"point": cls.POINT, "dubins1": cls.DUBINS1, "dubins2": cls.DUBINS2}
        try:
            return names[name]
        except KeyError:
            raise ValueError(f"unknown model {name!r}; expected one of {sorted(names)}") from None

    @property
    def label(self) -> str:
        return {0: "point", 1: "dubins1", 2: "dubins2"}[int(self)]


@dataclass(frozen=True)
class Limits:
    """Speed, yaw-rate, acceleration bounds and damping (eq. 11, 15, 21, 23), mission units."""

    v_min: float = 5.0
    v_max: float = 10.0
    w_min: float = -0.3
    w_max: float = 0.3
    F_min: float = -7.0
    F_max: float = 7.0
    T_min: float = -0.5
    T_max: float = 0.5
    c_v: float = 0.01
    c_w: float = 0.25

    def __post_init__(self) -> None:
        for lo, hi in (("v_min", "v_max"), ("w_min", "w_max"), ("F_min", "F_max"),
                       ("T_min", "T_max")):
            a, b = getattr(self, lo), getattr(self, hi)
            if not (np.isfinite(a) and np.isfinite(b)) or a >= b:
                raise ValueError(f"{lo} must be below {hi} (got {a} and {b})")
        if self.v_min < 0:
            raise ValueError("v_min must be non-negative")
        if self.F_min >= 0 or self.F_max <= 0 or self.T_min >= 0 or self.T_max <= 0:
            raise ValueError("acceleration bounds must straddle zero")
        if self.c_v < 0 or self.c_w < 0:
            raise ValueError("damping coefficients must be non-negative")

    @property
    def turning_radius(self) -> float:
        """v_max / max |omega|: the tightest circle flown at full speed (the fences' unit)."""
        return self.v_max / max(abs(self.w_min), abs(self.w_max))

    def scaled(self, L: float) -> np.ndarray:
        """Kernel parameter vector in the scaled frame (lengths / L)."""
        return np.array([
            self.v_min / L, self.v_max / L, self.w_min, self.w_max,
            self.F_min / L, self.F_max / L, self.T_min, self.T_max, self.c_v, self.c_w,
        ])


@dataclass
class TeamState:
    """Planar state of N vehicles in the mission frame (the Dubins part of S(t), sec. III.B)."""

    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    turn_rate: np.ndarray

    def __post_init__(self) -> None:
        arrays = [np.atleast_1d(np.asarray(a, dtype=float)).copy()
                  for a in (self.x, self.y, self.heading, self.speed, self.turn_rate)]
        n = arrays[0].shape
        if any(a.shape != n or a.ndim != 1 for a in arrays):
            raise ValueError("vehicle state arrays must be 1-D and of equal length")
        for name, a in zip(("x", "y", "heading", "speed", "turn_rate"), arrays, strict=True):
            if not np.isfinite(a).all():
                raise ValueError(f"vehicle state {name} must be finite")
            setattr(self, name, a)

    @property
    def n(self) -> int:
        return len(self.x)
