"""Safety filter of the planner: a control-barrier-function QP (CBF-QP) per planner step.

SMC alone keeps vehicles apart only by their altitude layers (eq. 33). When vehicles share
a layer, or climb through each other's, this filter changes each step's command as little
as possible so that every pair stays `min_separation` apart in 3D, every vehicle inside the
geofence and out of the no-fly polygons.

A fixed-wing vehicle cannot stop, so the barriers are built on a backup manoeuvre that
every vehicle can always fly and that keeps it in a known disc: turn clockwise at the full
rate omega_b at constant speed v, a loiter circle of radius r = v / omega_b about the centre
c = p + r e_R (e_R the heading turned right). The barriers ask that these discs keep apart
and clear of the fence and the no-fly zones (the evasive circles of Squires, Pierpaoli and
Egerstedt, "Constructive barrier certificates with applications to fixed-wing aircraft
collision avoidance", CCTA 2018):

- pair:     h = g |g| + dz^2 - D^2,  g = |c_i - c_j| - r_i - r_j - margin
- geofence: h = n_e . c - o_e - r - margin  for each edge e of the convex fence
- no-fly:   h = d(c) - r - margin, d the distance of c outside the polygon.

h >= 0 keeps the vehicles D apart in 3D (|p - c| = r) and inside the fence, and the
backup (every vehicle turning clockwise at full rate, holding its speed) leaves every
centre and radius where it is, so h' = 0 for every barrier at once (in continuous time and
for altitudes that keep their vertical separation): from any state where all hold, the QP
asking h' >= -gamma h of all of them has an exact answer (the old
heading-based barriers each had one alone but not together, and a crowd at the fence made
the QP choose between a pair and the fence). The centres' velocity
c' = v (1 + omega / omega_b) e + (v' / omega_b) e_R is linear in the inputs (the speed at
a step's end, the yaw rate), so each barrier gives one linear row. A heavily weighted slack
still softens every row: a state outside the set (a gust, a late report, a launch too
close) must get the best input, not none (FilterStats counts such steps).

The rows of a step are one compiled kernel (smc.safety.kernel) and the QP is solved with
DAQP, a dual active-set solver for small dense QPs (about 15 us for 8 vehicles). It is
solved only where the SMC command breaks a barrier (elsewhere the command is already its
solution), its input is kept for `period` while it stays safe, and the steps between QPs
run compiled (smc.safe_rollout); a horizon no step of which breaks a barrier is rolled out
by the fused kernel as before.

The barriers' geometry is smc.safety.barriers (compiled: smc.safety.kernel), the QP
smc.safety.qp; `SafetyFilter` is both, as the planner uses them.
"""

from __future__ import annotations

import numpy as np

from smc.domain import Region
from smc.safety.barriers import Barriers, min_distance_to_polygon, min_pair_distance
from smc.safety.qp import BarrierQP, FilterStats
from smc.scenario import SafetySpec
from smc.vehicles import Limits, Model

__all__ = ["FilterStats", "SafetyFilter", "min_distance_to_polygon", "min_pair_distance"]


class SafetyFilter(Barriers):
    """CBF-QP over the inputs of N vehicles: (v, omega) for the Dubins models, the velocity
    (u_x, u_y) for the point mass (its backup is to stop: r = 0, c = p). The barriers
    (`Barriers`: circles, rows, values, broken, backup, altitudes) and their QP (`qp`)."""

    def __init__(self, spec: SafetySpec, region: Region, model: Model, limits: Limits,
                 dt: float, climb_rate: float):
        super().__init__(spec, region, model, limits, dt, climb_rate)
        self.hold = max(1, int(round(spec.period / dt)))  # steps a QP's input is kept
        self.qp = BarrierQP(self)

    @property
    def stats(self) -> FilterStats:
        """What the filter did (reset by `warm_up`)."""
        return self.qp.stats

    def solve(self, A: np.ndarray, b: np.ndarray, u_nom: np.ndarray, lo: np.ndarray,
              hi: np.ndarray, u_backup: np.ndarray | None = None) -> np.ndarray:
        """The input (N, 2) closest to u_nom within [lo, hi] meeting A u >= b
        (`BarrierQP.solve`)."""
        return self.qp.solve(A, b, u_nom, lo, hi, u_backup)

    def warm_up(self, n: int) -> None:
        """Load the solver now, not on the first crowded step."""
        self.qp.warm_up(n)
