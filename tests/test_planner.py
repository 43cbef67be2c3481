"""The receding-horizon planner (sec. III.B, eq. 33) and the models' constraints."""

import math

import numpy as np
import pytest

from smc.altitude import assign_layers, layer_count
from smc.app.ideal import simulate
from smc.coverage import CoverageState
from smc.mission import Mission
from smc.planner import Planner
from smc.vehicles import Model, TeamState

MODELS = ["point", "dubins1", "dubins2"]


def make_planner(m: Mission, dt=None):
    return Planner(m.basis, m.region, m.model, m.limits, m.horizon, dt or m.dt)


def test_plan_is_time_parameterised_at_own_altitudes(bimodal):
    m = Mission.from_scenario(bimodal, vehicles=3)
    cov = CoverageState(m.basis, m.region, m.mu)
    cov.add_samples(m.start.x, m.start.y, 2.0)
    plan = make_planner(m).plan(m.start, cov, m.altitudes)
    n = round(m.horizon / m.dt) + 1
    assert plan.x.shape == (n, 3)
    np.testing.assert_allclose(np.diff(plan.t), m.dt)
    assert plan.t[0] == pytest.approx(cov.t)
    np.testing.assert_allclose(plan.x[0], m.start.x)
    np.testing.assert_allclose(plan.y[0], m.start.y)
    assert len(set(plan.z)) == 3
    # Planning works on a copy: the coverage state itself is untouched.
    assert cov.t == pytest.approx(2.0)


@pytest.mark.parametrize("model", MODELS)
def test_every_sample_within_limits(bimodal, model):
    """Speed, yaw rate and accelerations at every planner step of a closed-loop mission."""
    m = Mission.from_scenario(bimodal, vehicles=3, model=model, duration=300)
    planner = make_planner(m)
    cov = CoverageState(m.basis, m.region, m.mu)
    state = m.start
    lim = m.limits
    tol = 1e-9
    for _ in range(300):
        plan = planner.plan(state, cov, m.altitudes)
        v, w = plan.speed, plan.turn_rate
        assert (v <= lim.v_max + tol).all()
        if m.model is not Model.POINT:
            assert (v >= lim.v_min - tol).all()
            assert (np.abs(w) <= lim.w_max + tol).all()
        if m.model is Model.DUBINS2:
            acc = np.diff(v, axis=0) / m.dt
            ang = np.diff(w, axis=0) / m.dt
            assert acc.min() >= lim.F_min - 1e-6 and acc.max() <= lim.F_max + 1e-6
            assert ang.min() >= lim.T_min - 1e-6 and ang.max() <= lim.T_max + 1e-6
        # Positions follow the speeds: the step length never exceeds v_max dt.
        step = np.hypot(np.diff(plan.x, axis=0), np.diff(plan.y, axis=0))
        assert step.max() <= lim.v_max * m.dt * (1 + 1e-9)
        cov.add_samples(plan.x[:20], plan.y[:20], m.dt)
        state = plan.state_at(20)


@pytest.mark.parametrize("model", MODELS)
def test_vehicle_started_outside_comes_back(bimodal, model):
    m = Mission.from_scenario(bimodal, vehicles=1, model=model)
    r = m.region
    # 60 ft south-west of the corner, heading further away.
    start = TeamState([r.x_min - 60.0], [r.y_min - 60.0], [-3 * math.pi / 4], [7.5], [0.0])
    planner = make_planner(m)
    cov = CoverageState(m.basis, m.region, m.mu)
    plan = planner.plan(start, cov, m.altitudes, n_steps=round(60 / m.dt))
    inside = r.contains(plan.x[:, 0], plan.y[:, 0])
    assert inside.any(), "never came back within 60 s"
    first = np.argmax(inside)
    assert plan.t[first] < 40.0


@pytest.mark.parametrize("model", MODELS)
def test_phi_falls_over_a_mission(bimodal, model):
    res = simulate(Mission.from_scenario(bimodal, vehicles=1, model=model))
    phi = res.phi
    assert np.isfinite(phi).all()
    # Decays by more than an order of magnitude from 10 s to T_f, and keeps decaying.
    at = {t: phi[np.searchsorted(res.metric_t, t)] for t in (10, 60, 300)}
    assert at[60] < at[10] and at[300] < at[60] and phi[-1] < at[300]
    assert phi[-1] < 0.1 * at[10]


def test_four_vehicles_cover_better_than_one(bimodal):
    one = simulate(Mission.from_scenario(bimodal, vehicles=1, duration=300))
    four = simulate(Mission.from_scenario(bimodal, vehicles=4, duration=300))
    assert four.phi[-1] < 0.8 * one.phi[-1]  # measured: 0.63


@pytest.mark.parametrize("model,vehicles,bound", [("point", 2, 0.5), ("dubins2", 4, 0.85)])
def test_time_in_zero_prior_zones_is_well_below_their_area_share(model, vehicles, bound):
    """Measured over 4 seeds: the point-mass law spends about 0.4 of the zones' area share in
    them, the nominal second-order Dubins team about 0.65 (its 17-33 ft turn radius makes it
    cut across zones that are 25-70 ft wide)."""
    from smc import scenario
    from smc.prior import in_zones, zone_mask

    sc = scenario.load("nonconvex")
    ratios = []
    for seed in range(4):
        m = Mission.from_scenario(sc, vehicles=vehicles, model=model, seed=seed)
        res = simulate(m)
        inside = m.region.contains(res.x, res.y)
        share_area = zone_mask(m.grid, m.zones).mean()
        share_time = in_zones(res.x[inside], res.y[inside], m.zones).mean()
        ratios.append(share_time / share_area)
    assert share_area > 0.2
    assert np.mean(ratios) < bound, ratios


@pytest.mark.parametrize("model,duration", [("dubins1", 600), ("dubins2", 600),
                                            ("point", 100)])
def test_same_trajectory_in_feet_metres_and_shifted(bimodal, model, duration):
    """phi has no unit of length and no origin: the same scenario scaled and shifted flies
    the same path up to scale and shift. The point-mass law has no turn limit and is
    chaotic, so rounding alone separates its copies after about two minutes."""
    from conftest import rescaled

    ft = simulate(Mission.from_scenario(bimodal, model=model, duration=duration))
    s, dx, dy = 0.3048, 1000.0, -250.0
    m = simulate(Mission.from_scenario(rescaled(bimodal, s, dx, dy), model=model,
                                       duration=duration))
    scale = 200.0
    np.testing.assert_allclose((m.x - dx) / s, ft.x, atol=1e-6 * scale)
    np.testing.assert_allclose((m.y - dy) / s, ft.y, atol=1e-6 * scale)
    np.testing.assert_allclose(m.heading, ft.heading, atol=1e-6)
    np.testing.assert_allclose(m.speed / s, ft.speed, atol=1e-6)
    np.testing.assert_allclose(m.phi, ft.phi, rtol=1e-6)


def test_altitude_layers():
    assert layer_count((50, 100), 10) == 6
    z = assign_layers(4, (50, 100), 10)
    assert np.min(np.diff(np.sort(z))) >= 10
    assert z.min() == 50 and z.max() == 100
    assert assign_layers(1, (50, 100), 10).tolist() == [75.0]
    crowded = assign_layers(8, (0, 60), 20)  # 4 layers fit
    assert sorted(set(crowded.tolist())) == [0, 20, 40, 60]
    with pytest.raises(ValueError):
        assign_layers(2, (100, 50), 10)
