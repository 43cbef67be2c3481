"""A mission built from a validated scenario: region, grid, prior coefficients, team.

This is where a scenario's fields meet each other (a start pose inside the vehicle fence, a prior
not zero everywhere), so those checks live here and raise ScenarioError as the loader does.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from smc import prior as priors
from smc.altitude import assign_layers, layer_count
from smc.basis import Basis
from smc.domain import Grid, Region
from smc.geofence import ConvexFence, fence_polygon
from smc.scenario import Scenario, ScenarioError
from smc.scenario.sections import MAX_FILTERED_VEHICLES, MAX_VEHICLES
from smc.vehicles import Limits, Model, TeamState

log = logging.getLogger(__name__)


@dataclass
class Mission:
    scenario: Scenario
    region: Region
    grid: Grid
    basis: Basis
    density: np.ndarray  # prior mu on the grid, normalised to integrate to 1 over U
    mu: np.ndarray  # mu_k (eq. 5)
    zones: list[np.ndarray]  # zero-prior polygons, mission frame
    model: Model
    limits: Limits
    start: TeamState
    altitudes: np.ndarray  # Z_d per vehicle (eq. 33)
    start_z: np.ndarray  # altitude at the start (default: the layer)
    duration: float
    dt: float
    replan_period: float
    horizon: float
    record_rate: float
    seed: int

    @property
    def n_vehicles(self) -> int:
        return self.start.n

    @property
    def fence(self) -> np.ndarray | None:
        """The geofence's vertices (mission frame), or None without one."""
        return fence_polygon(self.scenario.safety, self.region)

    @property
    def vehicle_fence(self) -> ConvexFence:
        """The fence every vehicle keeps whatever it is told (smc.gates): the [safety]
        geofence, or the region grown by [trust] fence_margin (default: three turning
        radii: a half-turn, two radii, begun after crossing the region's edge, and one more;
        the shipped strategies fly at most 2.45 radii out, the random baseline)."""
        poly = self.fence
        if poly is not None:
            return ConvexFence.from_vertices(poly)
        margin = self.scenario.trust.fence_margin
        if margin is None:
            margin = 3 * self.limits.turning_radius
        r = self.region
        return ConvexFence.rectangle(r.x_min - margin, r.x_max + margin, r.y_min - margin,
                                     r.y_max + margin)

    @property
    def shared_layers(self) -> bool:
        vs = self.scenario.vehicles
        return self.n_vehicles > layer_count(vs.altitude, vs.min_vertical_separation)

    @classmethod
    def from_scenario(cls, sc: Scenario, *, vehicles: int | None = None,
                      duration: float | None = None, seed: int | None = None,
                      model: str | None = None) -> Mission:
        src = sc.source or "<scenario>"

        def fail(field: str, what: str) -> ScenarioError:
            return ScenarioError(f"{src}: at `{field}`: {what}")

        rs, vs, ms = sc.region, sc.vehicles, sc.mission
        region = Region(rs.x[0], rs.x[1], rs.y[0], rs.y[1])
        grid = Grid(region, *rs.grid)
        basis = Basis(sc.coverage.modes)

        density = _density(sc, grid, fail)
        # no-fly polygons are zero prior too: nothing there to cover, nowhere to fly
        zones = [np.asarray(z.polygon, dtype=float)
                 for z in [*sc.prior.zero_zones, *sc.safety.no_fly]]
        if zones:
            density = np.where(priors.zone_mask(grid, zones), 0.0, density)
        if not (density > 0).any():
            raise fail("prior", "the prior is zero everywhere in the region (zones cover it all?)")
        density = density / (density.mean())
        mu = basis.decompose(density)

        n = vs.count if vehicles is None else vehicles
        if not 1 <= n <= MAX_VEHICLES:
            raise fail("vehicles.count", f"expected 1..{MAX_VEHICLES} vehicles, got {n}")
        if sc.safety.enabled and n > MAX_FILTERED_VEHICLES:
            raise fail("vehicles.count", f"the safety filter ([safety]) takes at most "
                       f"{MAX_FILTERED_VEHICLES} vehicles (its QP is over the whole team), "
                       f"got {n}")
        seed = ms.seed if seed is None else seed
        limits = Limits(vs.speed[0], vs.speed[1], vs.turn_rate[0], vs.turn_rate[1],
                        vs.accel[0], vs.accel[1], vs.angular_accel[0], vs.angular_accel[1],
                        vs.c_v, vs.c_omega)
        start = _start_state(vs.start[:n], n, region, limits, seed)
        altitudes = assign_layers(n, vs.altitude, vs.min_vertical_separation)
        start_z = altitudes.copy()
        for i, s in enumerate(vs.start[:n]):
            if s.z is not None:
                start_z[i] = s.z
        m = cls(
            scenario=sc, region=region, grid=grid, basis=basis, density=density, mu=mu,
            zones=zones, model=Model.parse(model or vs.model), limits=limits, start=start,
            altitudes=altitudes, start_z=start_z,
            duration=ms.duration if duration is None else float(duration), dt=ms.dt,
            replan_period=ms.replan_period, horizon=ms.horizon, record_rate=ms.record_rate,
            seed=seed,
        )
        # a launch point may lie outside the region (the vehicle transits in, the boundary
        # control of eq. 31-32 brings it), but never outside the fence it must keep
        fence = m.vehicle_fence
        for i, s in enumerate(vs.start[:n]):
            if not fence.contains_point(s.x, s.y):
                lo, hi = fence.vertices.min(axis=0), fence.vertices.max(axis=0)
                raise fail(f"vehicles.start[{i}]",
                           f"start pose ({s.x}, {s.y}) is outside the vehicle fence "
                           f"(x {lo[0]:.6g}..{hi[0]:.6g}, y {lo[1]:.6g}..{hi[1]:.6g}: "
                           "[safety] geofence, or the region grown by [trust] fence_margin)")
        return m


def make_planner(m: Mission):
    """The scenario's strategy: SMC (sec. II-III), with the safety filter if the scenario
    asks for one (smc.safety), or a baseline (smc.baselines)."""
    from smc.baselines import LawnmowerPlanner, RandomBilliardPlanner
    from smc.planner import Planner

    sc = m.scenario
    if sc.coordinator.strategy != "smc" and sc.safety.enabled:
        log.warning("%s: the safety filter ([safety]) steers the SMC strategy only; the %s "
                    "baseline flies without it", sc.name, sc.coordinator.strategy)
    if sc.coordinator.strategy == "lawnmower":
        return LawnmowerPlanner(m.region, m.limits, sc.sensor.radius, m.n_vehicles,
                                m.horizon, m.dt)
    if sc.coordinator.strategy == "random":
        return RandomBilliardPlanner(m.region, m.limits, m.horizon, m.dt, m.seed)
    safety = None
    if sc.safety.enabled:
        from smc.safety import SafetyFilter  # its modules load only for a mission with one

        safety = SafetyFilter(sc.safety, m.region, m.model, m.limits, m.dt,
                              sc.vehicle_sim.climb_rate_max)
    return Planner(m.basis, m.region, m.model, m.limits, m.horizon, m.dt, safety=safety)


def _density(sc: Scenario, grid: Grid, fail) -> np.ndarray:
    p = sc.prior
    if p.kind == "uniform":
        return priors.uniform(grid)
    if p.kind == "gaussian_mixture":
        return priors.gaussian_mixture(
            grid, [g.mean for g in p.gaussians], [g.covariance for g in p.gaussians],
            [g.weight for g in p.gaussians])
    path = Path(p.file)
    if not path.is_absolute() and sc.source:
        path = Path(sc.source).parent / path
    try:
        return priors.load_grid(path, grid)
    except (OSError, ValueError) as e:
        raise fail("prior.file", f"{path}: {e}") from None


def _start_state(given, n: int, region: Region, limits: Limits, seed: int) -> TeamState:
    """Start poses from the scenario; the rest drawn (seeded) in the inner 80% of the region."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(region.x_min + 0.1 * region.width, region.x_max - 0.1 * region.width, n)
    y = rng.uniform(region.y_min + 0.1 * region.height, region.y_max - 0.1 * region.height, n)
    heading = rng.uniform(-np.pi, np.pi, n)
    for i, s in enumerate(given):
        x[i], y[i], heading[i] = s.x, s.y, s.heading
    speed = np.full(n, 0.5 * (limits.v_min + limits.v_max))
    turn = np.full(n, 0.5 * (limits.w_min + limits.w_max))
    return TeamState(x, y, heading, speed, turn)
