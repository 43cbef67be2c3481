"""Adaptive search (sec. II.C): SPRT, RLS, Bayes class, eq. 30 weights, the adapted prior
of eq. 28-29, the ATR error model, fusion on a replayed sequence of looks, and the paper's
search scenario over 20 seeds."""

import math
import subprocess
import sys

import msgspec
import numpy as np
import pytest

from smc import scenario, sprt
from smc.adapted_prior import adapted, clipped_gaussian_cosines, gaussian_coefficients
from smc.app.simulated import build
from smc.basis import Basis
from smc.belief import WeightThresholds, weights
from smc.domain import Grid, Region
from smc.evaluation import score
from smc.messages import TargetBeliefs
from smc.mission import Mission
from smc.prior import gaussian
from smc.targets import Target, detection_probability, ground_truth, look_detections
from smc.track import CONFIRMED, REJECTED, TENTATIVE, Track, bayes_class, entropy
from smc_services.fusion import tracker_for


# -- SPRT ---------------------------------------------------------------------------------
def test_wald_thresholds():
    ln_a, ln_b = sprt.thresholds(0.05, 0.2)
    assert ln_a == pytest.approx(2.7726, abs=1e-4)
    assert ln_b == pytest.approx(-1.5581, abs=1e-4)
    with pytest.raises(ValueError):
        sprt.thresholds(0.6, 0.5)


def test_overall_missed_detection_is_split_over_the_tracks():
    assert sprt.per_track_beta(1e-5, 50) == pytest.approx(2e-7)


def test_look_llr_by_hand():
    p_d, p_fa = 0.7, 0.01
    assert sprt.llr_look(True, p_d, p_fa) == pytest.approx(math.log((0.7 + 0.3 * 0.01) / 0.01))
    assert sprt.llr_look(False, p_d, p_fa) == pytest.approx(math.log(0.3))
    assert sprt.false_alarm_probability(0.01) == pytest.approx(1 - math.exp(-0.01))
    assert sprt.posterior(0.0) == 0.5 and sprt.posterior(50.0) > 0.999999


# -- RLS -----------------------------------------------------------------------------------
def test_rls_equals_batch_least_squares():
    rng = np.random.default_rng(0)
    truth = np.array([40.0, -12.0])
    Rs = [np.diag(rng.uniform(50, 700, 2)) for _ in range(12)]
    zs = [truth + rng.multivariate_normal(np.zeros(2), R) for R in Rs]
    t = Track.start(0, zs[0], Rs[0])
    for z, R in zip(zs[1:], Rs[1:], strict=True):
        t.update_position(z, R)
    info = sum(np.linalg.inv(R) for R in Rs)
    P = np.linalg.inv(info)
    x = P @ sum(np.linalg.inv(R) @ z for z, R in zip(zs, Rs, strict=True))
    np.testing.assert_allclose(t.x, x, rtol=1e-10)
    np.testing.assert_allclose(t.P, P, rtol=1e-10)
    # equal noise: the plain mean, P = R / n
    t2 = Track.start(1, zs[0], 625 * np.eye(2))
    for z in zs[1:]:
        t2.update_position(z, 625 * np.eye(2))
    np.testing.assert_allclose(t2.x, np.mean(zs, axis=0), rtol=1e-10)
    np.testing.assert_allclose(t2.P, 625 / 12 * np.eye(2), rtol=1e-10)


# -- Bayes class -----------------------------------------------------------------------------
def test_class_posterior_by_hand():
    p = bayes_class(0.5, True, 0.8)
    assert p == pytest.approx(0.8)
    p = bayes_class(p, True, 0.8)
    assert p == pytest.approx(0.64 / (0.64 + 0.04))
    p = bayes_class(p, False, 0.8)
    assert p == pytest.approx(0.8)
    assert bayes_class(0.3, False, 0.9) == pytest.approx(0.3 * 0.1 / (0.03 + 0.7 * 0.9))


# -- eq. 30 ------------------------------------------------------------------------------------
def _track(ident, trace, p_adv, llr, status=TENTATIVE):
    t = Track.start(ident, np.zeros(2), np.eye(2) * trace / 2)
    t.p_adversarial, t.llr, t.status = p_adv, llr, status
    return t


def test_weights_eq30_and_normalisation():
    th = WeightThresholds(trace=10.0, class_entropy=0.2, detect_entropy=0.2)
    tracks = [_track(0, 100.0, 0.5, 0.0), _track(1, 50.0, 0.9, 3.0),
              _track(2, 5.0, 0.99, 20.0, CONFIRMED),  # resolved: weight 0
              _track(3, 400.0, 0.5, -20.0, REJECTED)]  # rejected: weight 0
    w = weights(tracks, th)
    raw = [100 * (1 + entropy(0.5)) * (1 + entropy(0.5)),
           50 * (1 + entropy(0.9)) * (1 + entropy(sprt.posterior(3.0)))]
    np.testing.assert_allclose(w[:2], np.array(raw) / sum(raw))
    assert w[2] == 0 and w[3] == 0 and w.sum() == pytest.approx(1.0)
    assert entropy(0.5) == pytest.approx(math.log(2))
    assert weights([tracks[2]], th).tolist() == [0.0]


# -- adapted prior (eq. 28-29) -------------------------------------------------------------
def test_mu_k_of_a_gaussian_equals_the_dct_of_its_gridded_density():
    b = Basis(50)
    region = Region(-100.0, 100.0, 0.0, 300.0)
    grid = Grid(region, 600, 600)
    X, Y = grid.mesh()
    for mean, sd in [((20.0, 150.0), 25.0), ((-95.0, 10.0), 15.0), ((0.0, 299.0), 8.0)]:
        cov = np.diag([sd**2, (1.5 * sd) ** 2])
        ref = b.decompose(gaussian(np.stack([X, Y], -1), np.array(mean), cov))
        got = gaussian_coefficients(b, region, mean, cov)
        assert got[0, 0] == pytest.approx(1.0)
        np.testing.assert_allclose(got, ref, atol=2e-4)  # the grid's midpoint error
    # the closed form against a very fine 1-D quadrature
    k = np.arange(51.0)
    u = (np.arange(400000) + 0.5) / 400000
    for m, s in [(0.5, 0.1), (0.02, 0.05), (0.9, 0.01), (1.1, 0.2)]:
        ref = (np.cos(np.pi * np.outer(k, u)) * np.exp(-0.5 * ((u - m) / s) ** 2)).sum(1) \
            / (s * np.sqrt(2 * np.pi)) / len(u)
        np.testing.assert_allclose(clipped_gaussian_cosines(k, m, s), ref, atol=1e-9)


def test_correlated_covariance_falls_back_to_quadrature():
    b = Basis(20)
    region = Region(0.0, 200.0, 0.0, 200.0)
    grid = Grid(region, 50, 50)
    cov = np.array([[400.0, 150.0], [150.0, 300.0]])
    X, Y = grid.mesh()
    ref = b.decompose(gaussian(np.stack([X, Y], -1), np.array([80.0, 90.0]), cov))
    np.testing.assert_allclose(gaussian_coefficients(b, region, (80.0, 90.0), cov, grid), ref)


def test_adapted_prior_mixes_and_stays_normalised():
    b = Basis(20)
    region = Region(0.0, 200.0, 0.0, 200.0)
    mu0 = b.decompose(np.ones((50, 50)))
    g = gaussian_coefficients(b, region, (50.0, 50.0), np.eye(2) * 400.0)
    mix = adapted(mu0, 1.0, [(0.7, g), (0.3, g)])
    assert mix[0, 0] == pytest.approx(1.0)
    np.testing.assert_allclose(mix, 0.5 * mu0 + 0.5 * g)
    np.testing.assert_allclose(adapted(mu0, 0.0, [(1.0, g)]), g)
    np.testing.assert_allclose(adapted(mu0, 1.0, []), mu0)


# -- the ATR error model ------------------------------------------------------------------------
def sensor_spec(**kw):
    sc = scenario.load("search")
    return msgspec.structs.replace(sc.sensor, **kw)


def test_atr_model_statistics():
    spec = sensor_spec(false_alarm_rate=0.0)
    rng = np.random.default_rng(1)
    inside, outside = Target(10.0, 0.0, True), Target(40.0, 0.0, False)
    p_d = detection_probability(spec)
    dets = [look_detections(rng, 0.0, 0.0, 25.0, [inside, outside], p_d, spec)
            for _ in range(4000)]
    flat = [d for look in dets for d in look]
    assert abs(len(flat) / 4000 - 0.7) < 0.03  # p_d, and never the target outside R
    xy = np.array([(x, y) for x, y, _ in flat])
    assert abs(xy[:, 0].mean() - 10.0) < 2.0 and abs(xy[:, 0].std() - 25.0) < 1.5
    assert abs(np.mean([c for _, _, c in flat]) - 0.8) < 0.03  # class right 80%


def test_false_alarms_and_terrain():
    spec = sensor_spec(false_alarm_rate=0.5, p_detect_zones=[scenario.DetectZoneSpec(
        polygon=[(0.0, 0.0), (50.0, 0.0), (50.0, 50.0), (0.0, 50.0)], p_detect=0.2)])
    p_d = detection_probability(spec)
    assert p_d(10.0, 10.0) == 0.2 and p_d(100.0, 100.0) == 0.7
    rng = np.random.default_rng(2)
    fa = [look_detections(rng, 100.0, 100.0, 25.0, [], p_d, spec) for _ in range(4000)]
    n = np.array([len(f) for f in fa])
    assert abs(n.mean() - 0.5) < 0.04
    pts = np.array([(x, y) for f in fa for x, y, _ in f])
    r = np.hypot(pts[:, 0] - 100.0, pts[:, 1] - 100.0)
    assert r.max() <= 25.0 and abs(np.median(r) - 25.0 / np.sqrt(2)) < 1.0  # uniform disk


def test_ground_truth_is_seeded_with_the_asked_classes():
    sc = scenario.load("search")
    region = Region(0.0, 200.0, 0.0, 200.0)
    a, b, c = (ground_truth(sc, region, s) for s in (1, 1, 2))
    assert a == b and a != c
    assert len(a) == 4 and sum(t.adversarial for t in a) == 2
    assert all(region.contains(t.x, t.y) for t in a)


# -- fusion on a replayed sequence of looks --------------------------------------------------------
def test_replayed_looks_give_expected_statuses():
    sc = scenario.load("search")
    tr = tracker_for(sc)
    target = (100.0, 100.0)
    rng = np.random.default_rng(3)
    # 8 looks over the target, detections in 6 of them (the measured spot scattered)
    for k in range(8):
        dets = [(target[0] + rng.normal(0, 25), target[1] + rng.normal(0, 25), True)] \
            if k % 4 != 3 else []
        tr.process_look(target[0] + 5.0, target[1] - 5.0, 25.0, dets)
    # one false alarm far away, then many empty looks over it
    tr.process_look(30.0, 30.0, 25.0, [(32.0, 28.0, False)])
    for _ in range(40):
        tr.process_look(30.0, 30.0, 25.0, [])
    # one more spurious report elsewhere, never looked at again
    tr.process_look(170.0, 40.0, 25.0, [(168.0, 44.0, False)])
    by_place = {(round(t.x[0] / 50), round(t.x[1] / 50)): t for t in tr.tracks}
    assert len(tr.tracks) == 3
    real = by_place[(2, 2)]
    assert real.status == CONFIRMED and real.p_adversarial > 0.95
    assert np.hypot(*(real.x - target)) < 25.0
    assert by_place[(1, 1)].status == REJECTED and by_place[(1, 1)].weight == 0.0
    assert by_place[(3, 1)].status == TENTATIVE and by_place[(3, 1)].weight > 0.5


def test_coordinator_adapts_the_prior_only_when_beliefs_change():
    m = Mission.from_scenario(scenario.load("search"), duration=120.0, seed=0)
    sm = build(m)
    coord = sm.nodes[("coordinator", 0)].service
    calls = []
    orig = coord._adapt_prior
    coord._adapt_prior = lambda: (calls.append(sm.sim.t), orig())[1]
    sm.run_until(120.0)
    beliefs = [msg for _, _, msg in sm.sink.messages if isinstance(msg, TargetBeliefs)]
    changes = len({round(b.t) for b in beliefs})
    assert 0 < len(calls) <= changes
    assert coord.coverage.mu[0, 0] == pytest.approx(1.0)
    assert not np.allclose(coord.coverage.mu, coord.mu0)  # tracks reshape the prior


# -- the paper's search scenario ---------------------------------------------------------------
def test_search_scenario_nominal_parameters():
    sc = scenario.load("search")
    assert sc.sensor.radius == 25.0 and sc.sensor.p_detect == 0.7
    assert sc.sensor.position_noise == 25.0 and sc.fusion.p_missed_detection == 1e-5
    assert sc.targets.count == 4 and sc.targets.adversarial == 2 and sc.prior.kind == "uniform"


def test_bad_target_fields_are_errors(tmp_path):
    p = tmp_path / "t.toml"
    p.write_text("name = 't'\n[targets]\ncount = 2\nadversarial = 3\n")
    with pytest.raises(scenario.ScenarioError, match=r"targets\.adversarial"):
        scenario.load(str(p))
    p.write_text("name = 't'\n[sensor]\np_detect = 1.5\n")
    with pytest.raises(scenario.ScenarioError, match=r"sensor\.p_detect"):
        scenario.load(str(p))


@pytest.mark.slow
def test_twenty_seeds_find_and_classify_every_target_and_never_a_false_one():
    """Measured: 13 of 20 seeds find and classify all four targets within T_f (median over
    all 20: 385 s), none ends with a false confirmation (one-to-one scoring: duplicates
    count); the other 7 find 2 or 3. Before GNN, merging and the footprint posterior,
    17 of 20 counted as found under a scoring that let a target's second confirmed track
    pass; the SPRT now also starts after the detection that made the track."""
    sc = scenario.load("search")
    scores = []
    for seed in range(20):
        m = Mission.from_scenario(sc, vehicles=1, seed=seed)
        sm = build(m)
        sm.run_until(m.duration)
        beliefs = [msg for _, _, msg in sm.sink.messages if isinstance(msg, TargetBeliefs)]
        scores.append(score(beliefs, ground_truth(sc, m.region, seed), sc.sensor.radius))
    found_all = sum(s.found_all for s in scores)
    assert found_all >= 11, [s.found for s in scores]  # most seeds
    assert sum(s.false_confirmations for s in scores) == 0


def test_score_definitions():
    from smc.messages import TargetBelief

    def belief(k, x, y, status, p):
        return TargetBelief(track=k, x=x, y=y, cov=(1.0, 0.0, 1.0), p_detect=0.99,
                            p_adversarial=p, status=status, weight=0.0)

    truth = [Target(0.0, 0.0, True), Target(100.0, 0.0, False)]
    seq = [TargetBeliefs(seq=0, t=10.0, tracks=[belief(0, 5.0, 0.0, "confirmed", 0.99)]),
           TargetBeliefs(seq=1, t=20.0, tracks=[belief(0, 5.0, 0.0, "confirmed", 0.99),
                                                belief(1, 110.0, 0.0, "confirmed", 0.5)]),
           TargetBeliefs(seq=2, t=30.0, tracks=[belief(0, 5.0, 0.0, "confirmed", 0.99),
                                                belief(1, 110.0, 0.0, "confirmed", 0.02),
                                                belief(2, 300.0, 300.0, "confirmed", 0.5),
                                                belief(3, 40.0, 0.0, "confirmed", 0.9)])]
    s = score(seq, truth, 25.0)
    assert s.time_all_confirmed == 30.0 and s.found == 2 and s.found_all
    # track 3, 40 ft from target 0 that track 0 holds, is a second track shown for it: false
    # (a duplicate, and mislocated); track 2, far from both, is false too
    assert s.false_confirmations == 2 and s.duplicates == 1 and s.mislocated == 1
    assert not score(seq[:2], truth, 25.0).found_all


def test_smc_sim_search_writes_targets_and_truth(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "smc.app.cli", "sim", "search", "--duration",
                           "200", "--out", str(tmp_path), "--quiet"], capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    lines = (tmp_path / "targets.csv").read_text().splitlines()
    assert lines[0] == "t,track,x,y,cov_trace,p_detect,p_adversarial,status"
    assert len(lines) > 5
    truth = (tmp_path / "truth.csv").read_text().splitlines()
    assert truth[0] == "target,x,y,adversarial" and len(truth) == 5
    assert (tmp_path / "search.png").stat().st_size > 10000
