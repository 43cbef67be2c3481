"""Baseline search strategies to compare SMC with (paper sec. I, its Ref. 11): lawnmower
(boustrophedon) and random billiard search, with the same `plan()` face as the SMC
planner so the coordinator, vehicles, sensors and fusion are the same for all three.

Lawnmower: lanes along x spaced 2R (the nominal footprint's width), ends joined by
half-circle turns of radius R flown at the speed the turn-rate limit allows, so the
vehicle can fly them; the lanes are split into contiguous blocks, one per vehicle (shared in
turn when there are more vehicles than 2-lane blocks), and each block is flown forth and
back until T_f. Random billiard: straight legs at v_max;
at the boundary a new heading drawn uniformly among those pointing back inside, turned to
at the maximum yaw rate.
"""

from __future__ import annotations

import math

import numpy as np

from smc.domain import Region
from smc.planner import Plan
from smc.vehicles import Limits, TeamState


class _BaselinePlanner:
    """What both baselines share with each other and with smc.planner.Planner's face."""

    def __init__(self, region: Region, limits: Limits, horizon: float, dt: float):
        self.region, self.limits, self.dt = region, limits, dt
        self.n_steps = max(1, int(round(horizon / dt)))

    def warm_up(self, n_vehicles: int = 1) -> None:
        """Nothing to compile."""

    def _plan(self, a: np.ndarray, coverage, altitudes, t0) -> Plan:
        """A Plan from samples a (n + 1, N, 5): x, y, heading, speed, turn rate."""
        t = (coverage.t if t0 is None else t0) + self.dt * np.arange(a.shape[0])
        return Plan(t=t, x=a[:, :, 0], y=a[:, :, 1], heading=a[:, :, 2], speed=a[:, :, 3],
                    turn_rate=a[:, :, 4], z=np.asarray(altitudes, float).copy())


class LawnmowerPlanner(_BaselinePlanner):
    """Commands each vehicle the next horizon of its own boustrophedon path."""

    def __init__(self, region: Region, limits: Limits, radius: float, n_vehicles: int,
                 horizon: float, dt: float):
        super().__init__(region, limits, horizon, dt)
        self.paths = [_lawnmower_path(region, limits, radius, j, n_vehicles, dt)
                      for j in range(n_vehicles)]
        self.progress: dict[int, int] = {}

    def plan(self, state: TeamState, coverage, altitudes, n_steps=None, t0=None,
             ids=None, z0=None) -> Plan:
        n = self.n_steps if n_steps is None else n_steps
        ids = list(range(state.n)) if ids is None else list(ids)
        cols = []
        for j, i in enumerate(ids):
            path = self.paths[i % len(self.paths)]
            k = self._locate(i, path, state.x[j], state.y[j])
            idx = (k + np.arange(n + 1)) % len(path)
            cols.append(path[idx])
            self.progress[i] = k
        return self._plan(np.stack(cols, axis=1), coverage, altitudes, t0)

    def _locate(self, i: int, path: np.ndarray, x: float, y: float) -> int:
        """The path sample nearest the vehicle: over the whole path the first time, then in
        a window around the last progress (a path crosses itself at the turns)."""
        last = self.progress.get(i)
        if last is None:
            cand = np.arange(len(path))
        else:
            cand = (last + np.arange(-int(2 / self.dt), int(12 / self.dt))) % len(path)
        d = np.hypot(path[cand, 0] - x, path[cand, 1] - y)
        return int(cand[int(np.argmin(d))])


def _lawnmower_path(region: Region, limits: Limits, radius: float, j: int, n: int,
                    dt: float) -> np.ndarray:
    """Samples (x, y, heading, speed, turn_rate) every dt along vehicle j's closed path."""
    spacing = 2.0 * radius
    n_lanes = max(2, int(math.ceil(region.height / spacing)))
    ys = region.y_min + region.height * (np.arange(n_lanes) + 0.5) / n_lanes
    # one block of at least 2 lanes per vehicle; with more vehicles than that, vehicles
    # share blocks in turn (each joins its block's cycle where it is)
    n_blocks = max(1, min(n, n_lanes // 2))
    lanes = np.array_split(np.arange(n_lanes), n_blocks)[j % n_blocks]
    r_turn = 0.5 * abs(ys[1] - ys[0])
    v_lane = limits.v_max
    v_turn = max(limits.v_min, min(limits.v_max, limits.w_max * r_turn))
    x0, x1 = region.x_min + r_turn, region.x_max - r_turn
    order = list(lanes) + list(lanes[-2:0:-1])  # forth and back: a closed cycle
    out = []
    direction = 1
    for m, lane in enumerate(order):
        y = ys[lane]
        xa, xb = (x0, x1) if direction > 0 else (x1, x0)
        out.append(_straight(xa, y, xb, y, v_lane, dt))
        nxt = order[(m + 1) % len(order)]
        y_next = ys[nxt]
        out.append(_half_turn(xb, y, y_next, direction, v_turn, dt))
        direction = -direction
    return np.concatenate(out)


def _straight(xa, ya, xb, yb, v, dt) -> np.ndarray:
    length = math.hypot(xb - xa, yb - ya)
    k = max(1, int(length / (v * dt)))
    s = np.arange(k) / k
    h = math.atan2(yb - ya, xb - xa)
    return np.column_stack([xa + s * (xb - xa), ya + s * (yb - ya), np.full(k, h),
                            np.full(k, v), np.zeros(k)])


def _half_turn(x, y, y_next, d, v, dt) -> np.ndarray:
    """A half circle from the end (x, y) of a lane flown along d = +-1 (the x direction)
    to (x, y_next), heading back: centre (x, (y + y_next) / 2), bulging along d."""
    r = 0.5 * abs(y_next - y)
    cy = 0.5 * (y + y_next)
    up = 1.0 if y_next > y else -1.0
    w = v / r
    k = max(1, int(math.pi / (w * dt)))
    a = np.arange(k) / k * math.pi
    xs = x + d * r * np.sin(a)
    ys = cy - up * r * np.cos(a)
    heading = np.arctan2(up * np.sin(a), d * np.cos(a))
    return np.column_stack([xs, ys, heading, np.full(k, v), np.full(k, d * up * w)])


class RandomBilliardPlanner(_BaselinePlanner):
    """Straight legs at v_max; a new random inward heading at the boundary."""

    def __init__(self, region: Region, limits: Limits, horizon: float, dt: float,
                 seed: int):
        super().__init__(region, limits, horizon, dt)
        self.rng = np.random.default_rng([seed, 0xB11])
        self.target: dict[int, float] = {}

    def plan(self, state: TeamState, coverage, altitudes, n_steps=None, t0=None,
             ids=None, z0=None) -> Plan:
        n = self.n_steps if n_steps is None else n_steps
        ids = list(range(state.n)) if ids is None else list(ids)
        r, lim, dt = self.region, self.limits, self.dt
        out = np.empty((n + 1, state.n, 5))
        for j, i in enumerate(ids):
            x, y, h = float(state.x[j]), float(state.y[j]), float(state.heading[j])
            goal = self.target.setdefault(i, h)
            first_goal = None
            for k in range(n + 1):
                if not r.contains(x, y) and _outward(r, x, y, goal):
                    goal = self._inward(x, y)
                err = math.remainder(goal - h, math.tau)
                w = max(lim.w_min, min(lim.w_max, err / dt))
                out[k, j] = (x, y, h, lim.v_max, w)
                hm = h + 0.5 * w * dt
                x += lim.v_max * math.cos(hm) * dt
                y += lim.v_max * math.sin(hm) * dt
                h = math.remainder(h + w * dt, math.tau)
                if k == int(1.0 / dt) and first_goal is None:
                    first_goal = goal  # what the vehicle will be steering for next replan
            self.target[i] = goal if first_goal is None else first_goal
        return self._plan(out, coverage, altitudes, t0)

    def _inward(self, x: float, y: float) -> float:
        """A heading drawn uniformly among those pointing into the region from (x, y)."""
        cx, cy = self.region.centre
        base = math.atan2(cy - y, cx - x)
        return base + self.rng.uniform(-math.pi / 2, math.pi / 2) * 0.9


def _outward(r: Region, x: float, y: float, h: float) -> bool:
    cx, cy = r.centre
    return math.cos(h) * (x - cx) + math.sin(h) * (y - cy) > 0
