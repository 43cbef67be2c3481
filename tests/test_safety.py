"""The CBF-QP safety filter (smc.safety): its barriers, its QP, and the `crowded` mission
it is for, flown by the real services with the vehicle simulator in the loop."""

import msgspec
import numpy as np
import pytest

from smc import scenario
from smc.app.ideal import simulate
from smc.app.simulated import build
from smc.messages import TruePose
from smc.mission import Mission, make_planner
from smc.safe_rollout import step_with
from smc.safety import min_distance_to_polygon, min_pair_distance
from smc.safety.qp import HOLD_MARGIN, INTERIOR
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


def _crowded(model="dubins2", duration=60.0):
    return Mission.from_scenario(scenario.load("crowded"), model=model, duration=duration)


def _random_states(f, rng, T, N, z=(100.0, 175.0)):
    """T random configurations of N vehicles over the crowded fence: p (T, N, 2),
    theta, v0, z (T, N)."""
    p = rng.uniform(-60.0, 360.0, (T, N, 2))
    th = rng.uniform(-np.pi, np.pi, (T, N))
    v0 = rng.uniform(f.limits.v_min, f.limits.v_max, (T, N))
    return p, th, v0, rng.uniform(*z, (T, N))


def _fly_backup(f, m, p, th, v0, seconds):
    """Fly the backup manoeuvre with the planner's own step from one configuration
    (N, ...); returns the positions (steps, N, 2)."""
    L = m.region.scale
    ks = np.zeros((len(th), 7))
    ks[:, 0], ks[:, 1] = m.region.to_scaled(p[:, 0], p[:, 1])
    ks[:, 2], ks[:, 3] = th, v0 / L
    ks[:, 4] = f.backup(v0)[:, 1]
    out = []
    for _ in range(int(seconds / m.dt)):
        ks, _ = step_with(m.model, m.limits, ks, f.backup(ks[:, 3] * L), L, m.dt)
        out.append(np.stack(m.region.from_scaled(ks[:, 0], ks[:, 1]), -1))
    return np.array(out)


@pytest.mark.parametrize("model", ["dubins2", "dubins1", "point"])
def test_barriers_nonnegative_mean_the_backup_flies_safe(model):
    """Where a barrier is >= 0 the backup manoeuvre (clockwise at full rate, smc.safety)
    flown from there for a whole circle keeps that pair 20 ft apart in 3D, that vehicle
    inside the geofence and out of the tower: h >= 0 means what it claims."""
    m = _crowded(model)
    f = make_planner(m).safety
    fence = np.array([[-50.0, -50.0], [350.0, -50.0], [350.0, 350.0], [-50.0, 350.0]])
    rng = np.random.default_rng(1)
    p, th, v0, z = _random_states(f, rng, 300, 2, z=(100.0, 125.0))
    spread = 30.0 if model == "point" else 90.0  # pairs near each other, often too near
    p[:, 1] = p[:, 0] + rng.uniform(-spread, spread, (300, 2))
    h = f.values(p, th, v0, z)
    P = 1  # rows: the pair, 4 fence edges x 2 vehicles, the tower x 2 vehicles
    fence_ok = (h[:, P:P + 8].reshape(-1, 4, 2) >= 0).all(axis=1)  # (T, 2)
    tower_ok = h[:, P + 8:] >= 0
    pair_ok = np.isfinite(h[:, 0]) & (h[:, 0] >= 0)
    assert pair_ok.sum() > 50 and (~pair_ok).sum() > 50
    assert fence_ok.any() and (~fence_ok).any() and (~tower_ok).any()
    seconds = 2 * np.pi / f.omega_b if model != "point" else 1.0
    m_ = f.spec.margin - 0.5  # the margin kept, less half a foot for the discrete steps
    for t in range(len(th)):
        path = _fly_backup(f, m, p[t], th[t], v0[t], seconds)  # (S, 2, 2)
        if pair_ok[t]:  # horizontally the margin beyond what the layers leave to cover
            dh = np.sqrt(((path[:, 0] - path[:, 1]) ** 2).sum(-1))
            need = np.sqrt(max(f.D ** 2 - (z[t, 0] - z[t, 1]) ** 2, 0.0))
            assert dh.min() >= need + m_, (t, dh.min(), need)
        for i in range(2):
            if fence_ok[t, i]:
                d = min_distance_to_polygon(path[:, i, 0], path[:, i, 1], fence)
                assert d.max() <= -m_, (t, i, d.max())
            if tower_ok[t, i]:
                d = min_distance_to_polygon(path[:, i, 0], path[:, i, 1], TOWER)
                assert d.min() >= m_, (t, i, d.min())


@pytest.mark.parametrize("model", ["dubins2", "dubins1", "point"])
def test_barrier_rows_are_the_time_derivative_of_h(model):
    """Each row is h' >= -gamma h: A u - b = (h' + gamma h) / k along the model's motion
    and random climbs (central differences; k = 2 max(|g|, 1) for a pair, 1 otherwise),
    so the QP constrains what it claims to."""
    m = _crowded(model)
    f = make_planner(m).safety
    rng = np.random.default_rng(2)
    p, th, v0, z = _random_states(f, rng, 200, 2, z=(100.0, 110.0))
    for t in range(len(th)):
        args = p[t:t + 1], th[t:t + 1], v0[t:t + 1]
        if model == "point":
            u = rng.uniform(-7.0, 7.0, (1, 2, 2))
            dp, dth, dv = u, np.zeros((1, 2)), np.zeros((1, 2))
        else:
            u = np.stack([rng.uniform(5, 10, 2), rng.uniform(-0.3, 0.3, 2)], -1)[None]
            e = np.stack([np.cos(th[t]), np.sin(th[t])], -1)[None]
            speed = u[..., 0] if model == "dubins1" else v0[t:t + 1]
            dp, dth = speed[..., None] * e, u[..., 1]
            dv = (u[..., 0] - v0[t:t + 1]) / m.dt if model == "dubins2" else np.zeros((1, 2))
        eps = 1e-6
        zt = z[t:t + 1]
        zdot = rng.uniform(-3.0, 3.0, (1, 2))  # climbs: the pair row's 2 dz dz' term
        h0 = f.values(*args, zt)[0]
        h1 = f.values(args[0] + eps * dp, args[1] + eps * dth, args[2] + eps * dv,
                      zt + eps * zdot)[0]
        h_1 = f.values(args[0] - eps * dp, args[1] - eps * dth, args[2] - eps * dv,
                       zt - eps * zdot)[0]
        A, b = f.rows(*args, zt, zdot)
        c, r = f.circles(*args)[:2]
        g = np.linalg.norm(c[0, 0] - c[0, 1]) - r[0, 0] - r[0, 1] - f.spec.margin
        k = np.ones(len(b[0]))
        k[0] = 2 * max(abs(g), 1.0)
        if model == "dubins2":  # r = v0 / omega_b is clipped into the speed limits
            assert ((v0[t] > f.limits.v_min) & (v0[t] < f.limits.v_max)).all()
        if abs(abs(g) - 1.0) < 1e-3 or not np.isfinite(h0[0]):
            continue
        lhs = np.einsum("rnb,nb->r", A[0], u[0]) - b[0]
        dh = (h1 - h_1) / (2 * eps)  # central differences
        ok = np.isfinite(h0)
        assert lhs[ok] == pytest.approx(((dh + f.gamma * h0) / k)[ok], rel=1e-4, abs=1e-4)


def test_the_qp_always_has_an_exact_answer_inside_the_safe_set():
    """The barriers are compatible: from any state where all hold (8 vehicles, crowded's
    fence and tower, shared altitudes), whatever SMC asks, the QP meets every row without
    slack; the backup alone meets them too. (The heading-based barriers this replaced
    did not: a crowd at the fence had to choose between a pair and the fence.)"""
    m = _crowded()
    f = make_planner(m).safety
    f.warm_up(8)
    rng = np.random.default_rng(3)
    found = broken_nominal = 0
    while found < 150:
        p, th, v0, z = _random_states(f, rng, 2000, 8, z=(100.0, 130.0))
        safe = (f.values(p, th, v0, z) >= 0).all(axis=1)
        for t in np.where(safe)[0][:150 - found]:
            found += 1
            A, b = f.rows(p[t:t + 1], th[t:t + 1], v0[t:t + 1], z[t:t + 1],
                          np.zeros((1, 8)))
            lo = np.column_stack([np.maximum(5.0, v0[t] - 0.35), np.full(8, -0.3)])
            hi = np.column_stack([np.minimum(10.0, v0[t] + 0.35), np.full(8, 0.3)])
            ub = f.backup(v0[t])
            assert not f.broken(A, b, ub[None])[0]
            u_nom = rng.uniform(lo, hi)
            broken_nominal += bool(f.broken(A, b, u_nom[None])[0])
            u = f.solve(A[0], b[0], u_nom, lo, hi, ub)
            assert not f.broken(A, b, u[None])[0]
    assert broken_nominal > 100  # most random commands break some row
    assert f.stats.slack_steps == 0 and f.stats.failures == 0


def test_a_safe_command_is_left_alone_and_an_unsafe_one_fixed():
    m = head_on(True)
    f = make_planner(m).safety
    p = np.array([[[40.0, 100.0], [120.0, 130.0]]])  # nearly head-on, 85 ft apart
    th = np.array([[0.0, np.pi]])
    v0 = np.array([[7.0, 7.0]])
    z = np.zeros((1, 2))
    A, b = f.rows(p, th, v0, z, z)
    lo, hi = np.array([[6.65, -0.3]] * 2), np.array([[7.35, 0.3]] * 2)
    straight = np.array([[[7.0, 0.0], [7.0, 0.0]]])
    assert f.broken(A, b, straight)[0]  # too close to fly straight at each other
    u = f.solve(A[0], b[0], straight[0], lo, hi, f.backup(v0[0]))
    assert not f.broken(A, b, u[None])[0]
    assert f.stats.slack_steps == 0
    assert (u >= lo - 1e-9).all() and (u <= hi + 1e-9).all()
    assert np.abs(u - straight[0]).sum() > 0.05  # it changed the command
    # far apart and parallel: nothing to do
    p_far = np.array([[[20.0, 20.0], [180.0, 180.0]]])
    A2, b2 = f.rows(p_far, np.zeros((1, 2)), v0, z, z)
    assert not f.broken(A2, b2, straight)[0]


def test_head_on_pair_keeps_its_distance_and_without_the_filter_does_not():
    for model in ("dubins2", "dubins1"):
        res = simulate(head_on(True, model=model))
        d = min_pair_distance(res.x, res.y, res.z)
        assert d.min() >= 20.0, (model, d.min())
    # the control: the crowded team without the filter comes closer than 20 ft
    sc = msgspec.structs.replace(scenario.load("crowded"), safety=SafetySpec())
    res = simulate(Mission.from_scenario(sc, duration=300.0))
    assert min_pair_distance(res.x, res.y, res.z).min() < 20.0


@pytest.mark.slow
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


TIGHT = dict(tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)  # Clarabel's


def test_the_qp_answer_is_the_optimum_an_independent_solver_finds():
    """The filter's QP (DAQP: every row with at least INTERIOR of room, else no more than
    the backup gives, else slack) against the same problems written in cvxpy and solved by
    Clarabel (an interior-point solver): on random crowded states, safe and not, the same
    input where the rows can be met, and no more violation nor cost where they cannot."""
    cp = pytest.importorskip("cvxpy")
    m = _crowded()
    f = make_planner(m).safety
    f.warm_up(8)
    rng = np.random.default_rng(5)
    w = np.tile(f.qp.weights, 8)
    slack_w = f.qp.slack_weights(8)
    hard = soft = inner = 0
    while hard < 40 or soft < 10:
        p, th, v0, z = _random_states(f, rng, 1, 8, z=(100.0, 130.0))
        A, b = f.rows(p, th, v0, z, np.zeros((1, 8)))
        lo = np.column_stack([np.maximum(5.0, v0[0] - 0.35), np.full(8, -0.3)])
        hi = np.column_stack([np.minimum(10.0, v0[0] + 0.35), np.full(8, 0.3)])
        ub, u_nom = f.backup(v0[0]), rng.uniform(lo, hi)
        before = f.stats.slack_steps
        u = f.solve(A[0], b[0], u_nom, lo, hi, ub)
        C = A[0].reshape(len(b[0]), 16)
        ref = ub.ravel()
        room = C @ ref - b[0]
        need = np.clip(room, 0.0, HOLD_MARGIN) - room  # the filter's rows, from the backup
        x, s = cp.Variable(16), cp.Variable(len(b[0]), nonneg=True)
        cost = cp.sum_squares(cp.multiply(w, ref + x - u_nom.ravel()))
        cons = [x >= lo.ravel() - ref, x <= hi.ravel() - ref]
        if f.stats.slack_steps == before:  # met every row: the hard QP's optimum
            if hard >= 40:
                continue
            # first every row with INTERIOR of room; where no input gives it, as the backup
            for rows in (np.maximum(INTERIOR, need + room) - room, need):
                prob = cp.Problem(cp.Minimize(cost), cons + [C @ x >= rows])
                prob.solve(solver="CLARABEL", **TIGHT)
                if prob.status == "optimal":
                    break
            d = u.ravel() - ref
            assert (C @ d >= rows - 1e-9).all()  # meets every row it was asked to
            assert np.sum((w * (u.ravel() - u_nom.ravel())) ** 2) <= cost.value + 1e-9
            assert u.ravel() == pytest.approx(ref + x.value, abs=1e-4)  # the one optimum
            hard += 1
            inner += rows is not need
        else:
            if soft >= 10:
                continue
            cp.Problem(cp.Minimize(cost + slack_w @ s), cons + [C @ x + s >= need]).solve(
                solver="CLARABEL", **TIGHT)
            short = np.maximum(need - C @ (u.ravel() - ref), 0.0)
            assert slack_w @ short <= slack_w @ s.value * (1 + 1e-6) + 1e-6
            assert np.sum((w * (u.ravel() - u_nom.ravel())) ** 2) + slack_w @ short <= \
                cost.value + slack_w @ s.value + 1e-5
            soft += 1
    assert inner > 0 and f.stats.failures == 0


def test_a_step_integrated_with_the_kernels_own_input_is_the_kernels_step():
    """`step_with` (the filter's integrator, compiled) fed the input the fused kernel chose
    lands where the kernel did, for every model: the QP's steps are the kernel's."""
    from smc.coverage import CoverageState
    from smc.rollout import rollout
    from smc.safe_rollout import controls

    for model in ("dubins2", "dubins1", "point"):
        m = _crowded(model)
        planner = make_planner(m)
        cov = CoverageState(m.basis, m.region, m.mu)
        ks = planner.initial_state(m.start)
        rec = np.empty((21, m.n_vehicles, 5))
        ax, ay = m.region.extent
        ks_end = ks.copy()
        rollout(int(m.model), 20, m.dt, cov.S.copy(), cov.mu, m.basis.Lambda, planner._ih,
                ax, ay, planner._lim, ks_end, rec)
        _, _, _, u = controls(m.model, rec, m.region)
        state = ks.copy()
        for k in range(20):
            state, row = step_with(m.model, m.limits, state, u[k], m.region.scale, m.dt)
            assert row == pytest.approx(rec[k], abs=1e-9), (model, k)
        assert state[:, :5] == pytest.approx(ks_end[:, :5], abs=1e-9), model


def test_no_fly_distance_sign_agrees_with_matplotlibs_point_in_polygon():
    """The no-fly barrier's compiled distance to a polygon: its sign against matplotlib's
    point-in-polygon test, its size against the sampled boundary, on a non-convex polygon
    (an L) and points around it."""
    from matplotlib.path import Path
    from scipy.spatial import cKDTree

    poly = np.array([[0.0, 0.0], [40.0, 0.0], [40.0, 10.0], [10.0, 10.0], [10.0, 40.0],
                     [0.0, 40.0]])
    q = np.random.default_rng(7).uniform(-10.0, 50.0, (1000, 2))
    d = min_distance_to_polygon(q[:, 0], q[:, 1], poly)
    inside = Path(poly).contains_points(q)
    assert ((d < 0) == inside).all()
    # its size: the distance to the boundary, sampled every 0.01 ft
    t = np.linspace(0.0, 1.0, 4001)[:, None]
    ends = zip(poly, np.roll(poly, -1, 0), strict=True)
    edge = np.concatenate([a + t * (b - a) for a, b in ends])
    near = cKDTree(edge).query(q)[0]
    assert np.abs(d) == pytest.approx(near, abs=0.01)


def test_scenario_checks_safety_fields():
    with pytest.raises(ValueError, match="convex"):
        SafetySpec(geofence=[(0, 0), (10, 0), (5, 2), (10, 10), (0, 10)])
    with pytest.raises(ValueError, match="either"):
        SafetySpec(geofence=[(0, 0), (10, 0), (10, 10)], geofence_margin=5.0)
    with pytest.raises(ScenarioError, match="safety"):
        scenario.loads('name = "x"\n[safety]\nmin_separation = -1.0\n')
    assert not SafetySpec().enabled and SafetySpec(min_separation=5.0).enabled


@pytest.mark.slow
@pytest.mark.timeout(1200)  # 180 s alone; three times that beside two CPU hogs
def test_crowded_600_s_never_brings_a_pair_closer_than_the_minimum():
    """Eight vehicles on four layers, launched together at one altitude, flown for 600 s
    by the services with the vehicle simulator (wind, lag, tracking error): the true 3D
    distance of every pair stays above min_separation, every vehicle inside the geofence
    and out of the no-fly tower."""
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
    assert min_distance_to_polygon(X[full], Y[full], m.fence).max() < 0.0


def test_a_baseline_with_a_safety_section_warns_that_it_flies_unfiltered(caplog):
    sc = scenario.load("crowded")
    sc = msgspec.structs.replace(sc, coordinator=msgspec.structs.replace(
        sc.coordinator, strategy="lawnmower"))
    with caplog.at_level("WARNING", logger="smc.mission"):
        planner = make_planner(Mission.from_scenario(sc))
    assert not hasattr(planner, "safety") or planner.safety is None
    assert "flies without it" in caplog.text


def test_pairs_kept_vertically_apart_by_their_climbs_are_left_out_and_others_not():
    """A pair whose predicted climbs keep it min_separation apart from then on has no row
    (a vehicle reporting 150.1 ft settling on its 150 ft layer above one at 125: not a
    closing pair); one whose climbs bring it within reach (a layer swap) keeps its row."""
    m = _crowded()
    f = make_planner(m).safety
    t = m.dt * np.arange(101)
    z, zdot, apart = f.altitudes(np.array([150.1, 125.0]), np.array([150.0, 125.0]), t)
    assert apart.all() and zdot[0, 0] < 0  # descending 0.1 ft, yet apart
    z, zdot, apart = f.altitudes(np.array([100.0, 125.0]), np.array([125.0, 100.0]), t)
    assert not apart.any()  # they cross
    z, zdot, apart = f.altitudes(np.array([100.0, 140.0]), np.array([100.0, 125.0]), t)
    assert apart.all()  # closing from 40 to 25 ft: never within 20
    z, zdot, apart = f.altitudes(np.array([100.0, 140.0]), np.array([100.0, 110.0]), t)
    reach = 30.0 / f.climb_rate  # the higher one passes 120 ft at 20 / climb_rate
    assert not apart[t <= reach].any() and not apart[t > reach].any()
    # the rows agree: in a head-on, co-located pair whose layers stay apart, no pair row
    p = np.array([[[100.0, 100.0], [110.0, 100.0]]])
    th, v0 = np.array([[0.0, np.pi]]), np.array([[7.0, 7.0]])
    zz, zd, ap = (a[:1] for a in f.altitudes(np.array([150.1, 125.0]),
                                            np.array([150.0, 125.0]), t))
    A, b = f.rows(p, th, v0, zz, zd, ap)
    assert not A[0, 0].any() and b[0, 0] < 0
    A, b = f.rows(p, th, v0, zz, zd)  # the local rule alone: closing, so a row
    assert A[0, 0].any()


def test_nan_in_a_state_is_never_waved_through_and_never_raises():
    """A NaN pose makes every row of its step broken (not silently met), and the QP on it
    falls back to the backup manoeuvre instead of raising."""
    m = _crowded()
    f = make_planner(m).safety
    f.warm_up(2)
    p = np.array([[[100.0, 100.0], [np.nan, 100.0]]])
    th, v0, z = np.zeros((1, 2)), np.array([[7.0, 7.0]]), np.full((1, 2), 100.0)
    A, b = f.rows(p, th, v0, z, np.zeros((1, 2)))
    u = np.array([[[7.0, 0.0], [7.0, 0.0]]])
    assert f.broken(A, b, u)[0]
    lo, hi = np.array([[6.65, -0.3]] * 2), np.array([[7.35, 0.3]] * 2)
    out = f.solve(A[0], b[0], u[0], lo, hi, f.backup(v0[0]))
    assert np.isfinite(out).all() and f.stats.failures == 1
    assert out[:, 1] == pytest.approx([-0.3, -0.3])  # the backup: clockwise, full rate
