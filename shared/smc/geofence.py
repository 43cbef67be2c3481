"""A convex geofence as half-planes: membership of many points at once, and the same fence
grown by a margin (each edge moved out), for the vehicle's own fence and the plausibility
gates (smc.gates)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from smc.domain import Region
    from smc.scenario import SafetySpec


def fence_polygon(spec: SafetySpec, region: Region) -> np.ndarray | None:
    """The [safety] geofence's vertices (mission frame; for the planner's barriers, plots
    and checks), or None without one: its polygon, or the region grown by its margin."""
    if spec.geofence:
        return np.asarray(spec.geofence, dtype=float)
    if spec.geofence_margin is not None:
        m = spec.geofence_margin
        x0, x1, y0, y1 = region.x_min - m, region.x_max + m, region.y_min - m, region.y_max + m
        return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    return None


@dataclass(frozen=True)
class ConvexFence:
    """n . p <= c for every edge (unit outward normals n, offsets c), mission frame."""

    vertices: np.ndarray  # (V, 2), either orientation
    normals: np.ndarray  # (V, 2)
    offsets: np.ndarray  # (V,)

    @classmethod
    def from_vertices(cls, vertices) -> ConvexFence:
        v = np.asarray(vertices, dtype=float)
        if v.ndim != 2 or v.shape[1] != 2 or len(v) < 3 or not np.isfinite(v).all():
            raise ValueError("a fence: expected at least 3 finite (x, y) vertices")
        edge = np.roll(v, -1, axis=0) - v
        area2 = float(np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1]))
        if area2 == 0.0:
            raise ValueError("a fence: expected a polygon of nonzero area")
        # outward normal of each edge: right of the edge for a counter-clockwise polygon
        n = np.column_stack([edge[:, 1], -edge[:, 0]]) * np.sign(area2)
        length = np.hypot(n[:, 0], n[:, 1])
        if (length == 0).any():
            raise ValueError("a fence: expected no repeated vertices")
        n = n / length[:, None]
        c = np.einsum("ij,ij->i", n, v)
        if (np.einsum("ij,kj->ik", n, v) - c[:, None] > 1e-9 * (1 + np.abs(c[:, None]))).any():
            raise ValueError("a fence: expected a convex polygon")
        return cls(v, n, c)

    @classmethod
    def rectangle(cls, x_min: float, x_max: float, y_min: float, y_max: float) -> ConvexFence:
        return cls.from_vertices([(x_min, y_min), (x_max, y_min), (x_max, y_max),
                                  (x_min, y_max)])

    def grown(self, margin: float) -> ConvexFence:
        """Every edge moved out by `margin` (a superset of the points within margin)."""
        return ConvexFence(self.vertices, self.normals, self.offsets + margin)

    def outside(self, x, y) -> np.ndarray | float:
        """How far each point is beyond the fence (its largest edge excess; <= 0 inside).
        NaN stays NaN, which no comparison passes: a NaN point is never inside."""
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        d = (self.normals[:, 0] * x[..., None] + self.normals[:, 1] * y[..., None]
             - self.offsets)
        return d.max(axis=-1)

    def contains(self, x, y) -> np.ndarray | bool:
        """Inside or on the fence (elementwise)."""
        return self.outside(x, y) <= 0.0

    def contains_point(self, x: float, y: float) -> bool:
        """contains() for one point, in plain Python (a gate checks one per message: numpy
        would cost ten times as much). NaN is never inside."""
        for nx, ny, c in self._rows:
            if not nx * x + ny * y <= c:
                return False
        return True

    def pulled_in(self, x: float, y: float) -> tuple[float, float]:
        """(x, y) if it is inside, else the point nearest to it, on the way to the vertex
        centroid, that is (bisection: where to hold or loiter from)."""
        if self.contains_point(x, y):
            return (x, y)
        cx, cy = self.vertices.mean(axis=0)  # inside a convex fence
        lo, hi = 0.0, 1.0  # fraction of the way to the centre: hi inside, lo not
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if self.contains_point(x + mid * (cx - x), y + mid * (cy - y)):
                hi = mid
            else:
                lo = mid
        return (float(x + hi * (cx - x)), float(y + hi * (cy - y)))

    def __post_init__(self) -> None:
        rows = tuple(zip(self.normals[:, 0].tolist(), self.normals[:, 1].tolist(),
                         self.offsets.tolist(), strict=True))
        object.__setattr__(self, "_rows", rows)
