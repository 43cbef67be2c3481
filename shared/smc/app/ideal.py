"""Closed-loop run of the receding-horizon planner on its own vehicle model (`smc sim --ideal`).

Every replan period the planner plans T ahead from the current states and the shared
coverage state; the vehicles fly the first replan period of it exactly; the coverage state
is updated from the flown samples (feedback, sec. III.B). Deterministic for a seed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from smc.coverage import CoverageState
from smc.mission import Mission, make_planner


@dataclass
class SimResult:
    """Recorded states (record_rate Hz) and the metric over the mission."""

    t: np.ndarray  # (n,) sample times
    x: np.ndarray  # (n, N)
    y: np.ndarray
    z: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    turn_rate: np.ndarray
    metric_t: np.ndarray  # (m,)
    phi: np.ndarray  # (m,)
    coverage: CoverageState  # at the end


def simulate(mission: Mission, progress: Callable[[float, float], None] | None = None,
             ) -> SimResult:
    """Fly `mission` for its duration; `progress(t, phi)` is called after every replan."""
    m = mission
    planner = make_planner(m)
    coverage = CoverageState(m.basis, m.region, m.mu)
    n_total = int(round(m.duration / m.dt))
    per_replan = max(1, int(round(m.replan_period / m.dt)))
    every = max(1, int(round(1.0 / (m.record_rate * m.dt))))

    rows: list = []  # per-sample arrays, stacked at the end
    metric_t: list[float] = []
    phis: list[float] = []
    state = m.start
    step = 0
    while step < n_total:
        plan = planner.plan(state, coverage, m.altitudes)
        n_exec = min(per_replan, n_total - step)
        for i in range(n_exec):
            if (step + i) % every == 0:
                rows.append(((step + i) * m.dt, plan.x[i], plan.y[i], plan.heading[i],
                             plan.speed[i], plan.turn_rate[i]))
            coverage.add_samples(plan.x[i], plan.y[i], m.dt)
            if (step + i + 1) % every == 0:
                metric_t.append((step + i + 1) * m.dt)
                phis.append(coverage.phi)
        step += n_exec
        state = plan.state_at(n_exec)
        if progress is not None:
            progress(coverage.t, phis[-1] if phis else float("nan"))
    if step % every == 0:  # the final sample, at t = duration
        rows.append((step * m.dt, plan.x[n_exec], plan.y[n_exec], plan.heading[n_exec],
                     plan.speed[n_exec], plan.turn_rate[n_exec]))
    t, x, y, heading, speed, turn = (np.array(c) for c in zip(*rows, strict=True))
    return SimResult(t=t, x=x, y=y, z=np.broadcast_to(m.altitudes, x.shape).copy(),
                     heading=heading, speed=speed, turn_rate=turn,
                     metric_t=np.array(metric_t), phi=np.array(phis), coverage=coverage)
