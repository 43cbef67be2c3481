"""The CBF-QP safety filter (smc.safety): its barriers, its QP, and the `crowded` mission
it is for, flown by the real services with the vehicle simulator in the loop."""

import msgspec
import numpy as np
import pytest

from smc import scenario
from smc.ideal import simulate
from smc.messages import TruePose
from smc.mission import Mission, make_planner
from smc.runtime.simulated import build
from smc.safety import min_distance_to_polygon, min_pair_distance
from smc.scenario import SafetySpec, ScenarioError

TOWER = [[130.0, 130.0], [170.0, 130.0], [170.0, 170.0], [130.0, 170.0]]


def _with_safety(sc, **safety):
    return msgspec.structs.replace(sc, safety=msgspec.structs.replace(sc.safety, **safety))


def head_on(safety: bool, duration=60.0, model="dubins2"):
    """Two vehicles on one layer flying straight at each other across the region."""
    sc = scenario.load("bimodal")
    v = sc.vehicles
    start = [scenario.StartSpec(x=20.0, y=100.0, heading=0.0),
             scenario.StartSpec(x=180.0, y=100.0, heading=np.pi)]
    sc = msgspec.structs.replace(sc, vehicles=msgspec.structs.replace(
        v, count=2, start=start, altitude=(75.0, 75.0), model=model))
    if safety:
        sc = _with_safety(sc, min_separation=20.0)
    return Mission.from_scenario(sc, duration=duration)


def test_pair_barrier_nonnegative_means_min_distance_in_3d():
    m = head_on(True)
    f = make_planner(m).safety
    rng = np.random.default_rng(1)
    T, N = 4000, 2
    p = rng.uniform(0, 80, (T, N, 2))
    th = rng.uniform(-np.pi, np.pi, (T, N))
    z = rng.uniform(0, 30, (T, N))
    A, b = f.rows(p, th, z, np.zeros((T, N)))
    # b = -gamma h / (2 gap) (no climb): a row with b <= 0 has h >= 0
    safe = b[:, 0] <= 0
    d = min_pair_distance(p[..., 0], p[..., 1], z)
    assert safe.sum() > 500 and (~safe).sum() > 500
    assert (d[safe] >= 20.0 - 1e-9).all()


def test_barrier_rows_are_the_time_derivative_of_h():
    """A u of a pair row equals dh/dt / (2 gap) along the unicycle motion (finite
    differences), so the QP constrains what it claims to."""
    m = head_on(True)
    f = make_planner(m).safety
    rng = np.random.default_rng(2)
    for _ in range(20):
        p = rng.uniform(0, 100, (1, 2, 2))
        th = rng.uniform(-np.pi, np.pi, (1, 2))
        u = np.column_stack([rng.uniform(5, 10, 2), rng.uniform(-0.3, 0.3, 2)])[None]
        z = np.zeros((1, 2))

        def h(p, th):
            q = p + f.ell * np.stack([np.cos(th), np.sin(th)], -1)
            gap = max(np.linalg.norm(q[0, 0] - q[0, 1]) - 2 * f.ell - f.spec.margin, 0)
            return gap ** 2 - f.D ** 2, gap

        eps = 1e-6
        p2 = p + eps * u[..., :1] * np.stack([np.cos(th), np.sin(th)], -1)
        th2 = th + eps * u[..., 1]
        (h0, gap), (h1, _) = h(p, th), h(p2, th2)
        if gap < 1.0:
            continue
        A, _ = f.rows(p, th, z, z)
        lhs = np.einsum("nb,nb->", A[0, 0], u[0])
        assert lhs == pytest.approx((h1 - h0) / eps / (2 * gap), rel=1e-4, abs=1e-6)


def test_a_safe_command_is_left_alone_and_an_unsafe_one_fixed():
    m = head_on(True)
    f = make_planner(m).safety
    p = np.array([[[40.0, 100.0], [160.0, 130.0]]])  # (exactly head-on, omega has no
    th = np.array([[0.0, np.pi]])                   # first-order effect on the barrier)
    z = np.zeros((1, 2))
    A, b = f.rows(p, th, z, z)
    away = np.array([[[7.0, 0.0], [7.0, 0.0]]])
    toward = away.copy()
    lo, hi = np.array([[5.0, -0.3]] * 2), np.array([[10.0, 0.3]] * 2)
    # 120 ft apart nearly head-on at 10 ft/s: too fast for the barrier
    toward[..., 0] = 10.0
    assert f.broken(A, b, toward)[0]
    u = f.solve(A[0], b[0], toward[0], lo, hi)
    assert not f.broken(A, b, u[None])[0]
    assert f.stats.slack_steps == 0
    assert (u >= lo - 1e-9).all() and (u <= hi + 1e-9).all()
    assert np.abs(u - toward[0]).sum() > 0.5  # it changed the command
    # far apart and parallel: nothing to do
    p_far = np.array([[[20.0, 20.0], [180.0, 180.0]]])
    A2, b2 = f.rows(p_far, np.zeros((1, 2)), z, z)
    assert not f.broken(A2, b2, away)[0]


def test_head_on_pair_keeps_its_distance_and_without_the_filter_does_not():
    for model in ("dubins2", "dubins1"):
        res = simulate(head_on(True, model=model))
        d = min_pair_distance(res.x, res.y, res.z)
        assert d.min() >= 20.0, (model, d.min())
    # the control: the crowded team without the filter comes closer than 20 ft
    sc = msgspec.structs.replace(scenario.load("crowded"), safety=SafetySpec())
    res = simulate(Mission.from_scenario(sc, duration=120.0))
    assert min_pair_distance(res.x, res.y, res.z).min() < 20.0


def test_geofence_and_no_fly_hold_for_a_lone_vehicle():
    sc = scenario.load("bimodal")
    sc = _with_safety(sc, geofence_margin=15.0,
                      no_fly=[scenario.ZoneSpec(polygon=[(80.0, 80.0), (120.0, 80.0),
                                                         (120.0, 120.0), (80.0, 120.0)])])
    m = Mission.from_scenario(sc, vehicles=1, duration=300.0)
    res = simulate(m)
    assert res.x.min() >= -15 and res.x.max() <= 215 and res.y.min() >= -15 \
        and res.y.max() <= 215, (res.x.min(), res.x.max(), res.y.min(), res.y.max())
    d = min_distance_to_polygon(res.x, res.y, [(80, 80), (120, 80), (120, 120), (80, 120)])
    assert d.min() > 0.0
    # the no-fly zone is zero prior too
    X, Y = m.grid.mesh()
    inside = (X > 82) & (X < 118) & (Y > 82) & (Y < 118)
    assert (m.density[inside] == 0).all()
    # the control: without a fence the same vehicle goes further out than 15 ft
    free = simulate(Mission.from_scenario(scenario.load("bimodal"), vehicles=1, duration=300.0))
    assert min(free.x.min(), free.y.min()) < -15 or max(free.x.max(), free.y.max()) > 215


def test_qp_is_dpp_and_built_once_per_team_size():
    m = Mission.from_scenario(scenario.load("crowded"), duration=30.0)
    planner = make_planner(m)
    planner.warm_up(m.n_vehicles)
    res_state = m.start
    from smc.coverage import CoverageState

    cov = CoverageState(m.basis, m.region, m.mu)
    planner.plan(res_state, cov, m.altitudes, z0=m.start_z)
    assert planner.safety.stats.solves > 0  # the packed start needs the filter
    assert list(planner.safety._qp) == [m.n_vehicles]
    prob, _ = planner.safety._qp[m.n_vehicles]
    assert prob.is_dcp(dpp=True)


def test_scenario_checks_safety_fields():
    with pytest.raises(ValueError, match="convex"):
        SafetySpec(geofence=[(0, 0), (10, 0), (5, 2), (10, 10), (0, 10)])
    with pytest.raises(ValueError, match="either"):
        SafetySpec(geofence=[(0, 0), (10, 0), (10, 10)], geofence_margin=5.0)
    with pytest.raises(ScenarioError, match="safety"):
        scenario.loads('name = "x"\n[safety]\nmin_separation = -1.0\n')
    assert not SafetySpec().enabled and SafetySpec(min_separation=5.0).enabled


def test_crowded_600_s_never_brings_a_pair_closer_than_the_minimum():
    """Eight vehicles on four layers, launched together at one altitude, flown for 600 s
    by the services with the vehicle simulator (wind, lag, tracking error): the true 3D
    distance of every pair stays above min_separation and every vehicle out of the no-fly
    tower. (The geofence yields to them when not all can be met: not asserted here, see
    docs/results.md.)"""
    sc = scenario.load("crowded")
    m = Mission.from_scenario(sc)
    assert m.shared_layers
    sm = build(m)
    truth = []
    sm.nodes[("recorder", 0)].bus.subscribe(sm.keys.truth(), TruePose,
                                            lambda k, p: truth.append(p))
    sm.run_until(600.0)
    sm.stop()
    t = np.array([p.t for p in truth])
    ts = np.unique(np.round(t, 3))
    N = m.n_vehicles
    X = np.full((len(ts), N), np.nan)
    Y, Z = X.copy(), X.copy()
    k = np.searchsorted(ts, np.round(t, 3))
    v = np.array([p.vehicle for p in truth])
    X[k, v], Y[k, v], Z[k, v] = ([p.x for p in truth], [p.y for p in truth],
                                 [p.z for p in truth])
    full = ~np.isnan(X).any(axis=1)
    assert full.sum() > 5000 and ts[full].max() >= 599.0
    d = min_pair_distance(X[full], Y[full], Z[full])
    assert d.min() >= sc.safety.min_separation, (d.min(), ts[full][d.argmin()])
    assert min_distance_to_polygon(X[full], Y[full], TOWER).min() > 0.0
