"""The shared coverage state of N vehicles, S_k(t) = (c_k(t) - mu_k) N t (eq. 8-9).

One state for the whole team: every vehicle's samples go into the same S_k, so that each
vehicle is steered by what all of them have covered (sec. II.A: C_t sums over j).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from smc.basis import Basis
from smc.domain import Region
from smc.metric import phi

MAX_SAMPLE_GAP = 0.5  # s: a state sample stands for at most this long; a longer silence is
# not coverage where the vehicle was last seen (the coordinator's S_k and the exported phi)


@dataclass
class CoverageState:
    """S_k and the accumulated vehicle-time N t; integrated from sampled positions."""

    basis: Basis
    region: Region
    mu: np.ndarray  # (K+1, K+1) prior coefficients mu_k
    S: np.ndarray = field(default=None)  # (K+1, K+1)
    t: float = 0.0  # mission time of the last update
    vehicle_time: float = 0.0  # integral of N dt: "N t" of eq. 8

    def __post_init__(self) -> None:
        if self.S is None:
            self.S = np.zeros_like(self.mu)

    def add_samples(self, x, y, dt) -> None:
        """Integrate dS_k/dt = W_k = sum_j f_k(z_j) - N mu_k (eq. 9) over samples.

        x, y: positions in the mission frame, shape (n_steps, N) (or (N,) for one step);
        dt: the time each sample stands for, a scalar (then t advances by n_steps dt) or an
        array like x (left Riemann sum, as the planner integrates).
        """
        x = np.atleast_2d(np.asarray(x, dtype=float))
        y = np.atleast_2d(np.asarray(y, dtype=float))
        if x.shape != y.shape:
            raise ValueError("x and y must have the same shape")
        if not (np.isfinite(x).all() and np.isfinite(y).all()):
            raise ValueError("positions must be finite")
        w = np.broadcast_to(np.asarray(dt, dtype=float), x.shape)
        if not (np.isfinite(w).all() and (w >= 0).all()):
            raise ValueError("dt must be finite and non-negative")
        inside = self.region.contains(x, y)  # time outside U is not coverage of U
        u, v = self.region.to_unit(x[inside], y[inside])
        w = w[inside]
        pk = np.pi * self.basis.k
        cu = np.cos(np.outer(u, pk))
        cv = np.cos(np.outer(v, pk))
        total = float(w.sum())
        self.S += (cu * w[:, None]).T @ cv / self.basis.h - total * self.mu
        self.vehicle_time += total
        if np.ndim(dt) == 0:
            self.t += float(dt) * x.shape[0]

    def set_prior(self, mu: np.ndarray) -> None:
        """Replace mu_k keeping the coverage already flown: S_k = (c_k - mu_k) N t.

        c_k N t (what was flown) is invariant; only the -mu_k N t part changes.
        """
        self.S += (self.mu - mu) * self.vehicle_time
        self.mu = mu

    @property
    def phi(self) -> float:
        return phi(self.S, self.vehicle_time, self.basis.Lambda)
