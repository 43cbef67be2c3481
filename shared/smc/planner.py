"""Receding-horizon SMC planner (sec. III.B): from the vehicles' current states and the
shared coverage state, integrate the chosen model under SMC over a horizon T and return
each vehicle's time-parameterised trajectory command (eq. 33) at its altitude Z_d."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from smc import dynamics
from smc.basis import Basis
from smc.coverage import CoverageState
from smc.domain import Region
from smc.rollout import PX, PY, SPEED, THETA, TURN, rollout
from smc.vehicles import Limits, Model, TeamState

if TYPE_CHECKING:  # the filter's modules and kernels load only for a mission that has one
    from smc.safety import SafetyFilter


@dataclass
class Plan:
    """Trajectories of N vehicles over [t0, t0 + T] (eq. 33), mission frame.

    Arrays of shape (n_samples, N) except t (n_samples,) and z (N,). The commanded pitch,
    roll and their rates of eq. 33 are zero and not stored.
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    turn_rate: np.ndarray
    z: np.ndarray

    def state_at(self, i: int) -> TeamState:
        """The planned state at sample i, as the planner's next initial condition."""
        return TeamState(self.x[i], self.y[i], self.heading[i], self.speed[i],
                            self.turn_rate[i])


class Planner:
    """SMC trajectory generation for one team: the model, its limits, T and dt."""

    def __init__(self, basis: Basis, region: Region, model: Model, limits: Limits,
                 horizon: float, dt: float, safety: SafetyFilter | None = None):
        if horizon <= 0 or dt <= 0:
            raise ValueError("horizon and dt must be positive")
        self.basis = basis
        self.region = region
        self.model = Model(model)
        self.limits = limits
        self.dt = float(dt)
        self.n_steps = max(1, int(round(horizon / dt)))
        self._lim = limits.scaled(region.scale)
        self._ih = 1.0 / np.sqrt(np.where(basis.k == 0, 1.0, 0.5))  # 1/h_k = ih[k1] ih[k2]
        self.safety = safety

    def plan(self, state: TeamState, coverage: CoverageState, altitudes,
             n_steps: int | None = None, t0: float | None = None, ids=None,
             z0=None) -> Plan:
        """Roll the model forward under SMC from `state` at mission time t0 (default: the
        coverage state's time), on a copy of the coverage state. (ids: the vehicles' ids,
        which SMC does not need: the coverage state is shared.) With a safety filter, z0
        are the vehicles' altitudes now (default: at their layers, `altitudes`)."""
        n = self.n_steps if n_steps is None else int(n_steps)
        S = coverage.S.copy()
        kernel_state = self.initial_state(state)
        record = np.empty((n + 1, state.n, 5))
        ax, ay = self.region.extent
        args = (coverage.mu, self.basis.Lambda, self._ih, ax, ay, self._lim)
        if self.safety is not None:
            S0, ks0 = S.copy(), kernel_state.copy()
        inside = rollout(int(self.model), n, self.dt, S, *args, kernel_state, record)
        if self.safety is not None:
            from smc import safe_rollout

            z_target = np.asarray(altitudes, dtype=float)
            alt = self.safety.altitudes(z_target if z0 is None else z0, z_target,
                                        self.dt * np.arange(n + 1))  # z, zdot, apart
            safe_rollout.filtered(self.safety, self.model, self.limits, self.region,
                                           self.dt, n, S0, args, ks0, record, alt, inside)
        x, y = self.region.from_scaled(record[:, :, PX], record[:, :, PY])
        L = self.region.scale
        return Plan(
            t=(coverage.t if t0 is None else t0) + self.dt * np.arange(n + 1), x=x, y=y,
            heading=record[:, :, THETA], speed=record[:, :, SPEED] * L,
            turn_rate=record[:, :, TURN], z=np.asarray(altitudes, dtype=float).copy(),
        )

    def warm_up(self, n_vehicles: int = 1) -> None:
        """Load (or compile) the kernel (and the safety QP of n vehicles) now, not at the
        first replan of a mission."""
        S = np.zeros((self.basis.K + 1,) * 2)
        state = np.zeros((1, 7))
        state[0, :2] = 0.5
        rollout(int(self.model), 1, self.dt, S, S, self.basis.Lambda, self._ih, 1.0, 1.0,
                self._lim, state, np.empty((2, 1, 5)))
        if self.safety is not None:
            self.safety.warm_up(n_vehicles)

    def initial_state(self, state: TeamState) -> np.ndarray:
        """Kernel state (px, py, theta, v, omega, alpha, beta), scaled frame.

        alpha, beta from the reported speed and yaw rate (the initial conditions of eq. 22),
        clipped into the model's limits.
        """
        lim = self.limits
        L = self.region.scale
        v = np.clip(state.speed, lim.v_min, lim.v_max)
        w = np.clip(state.turn_rate, lim.w_min, lim.w_max)
        px, py = self.region.to_scaled(state.x, state.y)
        out = np.empty((state.n, 7))
        out[:, 0], out[:, 1], out[:, 2] = px, py, state.heading
        out[:, 3], out[:, 4] = v / L, w
        out[:, 5] = dynamics.to_angle(v, *dynamics.centre_and_half_range(lim.v_min, lim.v_max))
        out[:, 6] = dynamics.to_angle(w, *dynamics.centre_and_half_range(lim.w_min, lim.w_max))
        return out
