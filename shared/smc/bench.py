"""`make bench`: speed of the numerical core, printed as figures and ratios to targets.

Timings are the best of several repeats (the machines are shared and noisy); nothing here
asserts, the figures are for people and for the closing notes of issues.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from smc.basis import Basis
from smc.coverage import CoverageState
from smc.domain import Region
from smc.planner import Planner
from smc.reference import rollout_numpy
from smc.rollout import rollout
from smc.vehicles import Limits, Model, VehicleState

TARGET_US, AIM_US, FLOOR_US = 10.0, 3.0, 1.0  # per vehicle-step at N = 8 (issue 2)


def best_of(fn, repeats: int = 7) -> float:
    """Best wall time of fn() in seconds."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _setup(N: int, K: int = 50, seed: int = 0):
    b = Basis(K)
    rng = np.random.default_rng(seed)
    mu = b.decompose(rng.uniform(0.5, 1.5, (50, 50)))
    ih = 1 / np.sqrt(np.where(b.k == 0, 1.0, 0.5))
    state = np.zeros((N, 7))
    state[:, :2] = rng.uniform(0.1, 0.9, (N, 2))
    state[:, 2] = rng.uniform(-np.pi, np.pi, N)
    state[:, 3] = 0.0375
    S = rng.normal(size=mu.shape)
    return b, mu, ih, state, S


def vehicle_step_us(N: int, kernel=rollout, n_steps: int = 200, model: int = 2) -> float:
    """Microseconds per vehicle-step of coverage update + gradient + control law (K = 50)."""
    b, mu, ih, state, S = _setup(N)
    lim = Limits().scaled(200.0)
    rec = np.empty((n_steps + 1, N, 5))

    def go():
        kernel(model, n_steps, 0.05, S.copy(), mu, b.Lambda, ih, 1.0, 1.0, lim, state.copy(),
               rec)

    go()  # compile / warm up
    return best_of(go, 5) / (n_steps * N) * 1e6


def mu_ms(n: int) -> float:
    b = Basis(50)
    d = np.random.default_rng(1).uniform(0, 1, (n, n))
    b.decompose(d)
    return best_of(lambda: b.decompose(d)) * 1e3


def replan_ms(N: int = 8) -> float:
    """One replan: N vehicles, horizon 5 s at dt 0.05 s (100 steps), second-order Dubins."""
    region = Region(0.0, 200.0, 0.0, 200.0)
    b = Basis(50)
    mu = b.decompose(np.ones((50, 50)))
    planner = Planner(b, region, Model.DUBINS2, Limits(), horizon=5.0, dt=0.05)
    rng = np.random.default_rng(2)
    state = VehicleState(rng.uniform(20, 180, N), rng.uniform(20, 180, N),
                         rng.uniform(-3, 3, N), np.full(N, 7.5), np.zeros(N))
    cov = CoverageState(b, region, mu)
    cov.add_samples(rng.uniform(0, 200, (200, N)), rng.uniform(0, 200, (200, N)), 0.05)
    z = np.linspace(50, 100, N)
    planner.plan(state, cov, z)
    return best_of(lambda: planner.plan(state, cov, z)) * 1e3


def main(argv: list[str] | None = None) -> int:
    argparse.ArgumentParser(prog="smc.bench", description=__doc__.split("\n\n")[0]).parse_args(
        argv)
    print("== SMC numerical core (K = 50: 2601 modes; best of repeats, one core) ==")
    print("coverage update + control law, second-order Dubins, per vehicle-step:")
    for N in (1, 8, 32):
        us = vehicle_step_us(N)
        ref = vehicle_step_us(N, kernel=rollout_numpy, n_steps=40)
        line = (f"  N = {N:2d}: {us:6.2f} us   (numpy oracle {ref:6.2f} us: "
                f"compiled is {ref / us:4.1f}x faster)")
        if N == 8:
            line += (f"   target {TARGET_US:g} us: {TARGET_US / us:.1f}x under; aim {AIM_US:g}: "
                     f"{AIM_US / us:.1f}x; floor ~{FLOOR_US:g}: {us / FLOOR_US:.1f}x above")
        print(line)
    print("prior coefficients mu_k (DCT-II):")
    for n in (50, 500):
        print(f"  {n}x{n} grid: {mu_ms(n):8.3f} ms")
    print(f"one replan (N = 8, horizon 5 s at dt 0.05 s): {replan_ms(8):.2f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
