"""Data association and track management (issue 16): GNN against greedy matching, two
targets closer than the ATR's noise kept apart (by the looks that see both, and by their
classes), a target's two tracks merged with their evidence combined, a track between two
targets retracted, and the footprint posterior against a brute-force oracle."""

import math

import numpy as np
import pytest

from smc import scenario, sprt
from smc.association import assign, class_cost
from smc.belief import weights
from smc.footprints import posterior_moments
from smc.track import CONFIRMED, REJECTED, TENTATIVE, Track
from smc_services.fusion import tracker_for

Q = 625.0 * np.eye(2)  # the paper's 25 ft ATR noise


def greedy(zs, xs, Ps, R, gate):
    """Nearest pair first, each track and detection once (what fusion did before GNN)."""
    pairs = sorted((float(d @ np.linalg.solve(P + R, d)), k, i) for k, z in enumerate(zs)
                   for i, (x, P) in enumerate(zip(xs, Ps, strict=True)) for d in [z - x])
    out, used = {}, set()
    for m2, k, i in pairs:
        if m2 <= gate and k not in out and i not in used:
            out[k], used = i, used | {i}
    return out


def test_gnn_takes_the_assignment_greedy_nearest_first_gets_wrong():
    """Squared distances (S = 5): detection 0 to track 1: 1, to track 0: 4; detection 1 to
    track 1: 4, to track 0: 25 (outside the gate). Greedy pairs 0-1 and leaves detection 1
    a new track (1 + 9.21); the optimum pairs both (4 + 4)."""
    s5 = math.sqrt(5.0)
    xs = np.array([[0.0, 0.0], [3 * s5, 0.0]])
    zs = np.array([[2 * s5, 0.0], [5 * s5, 0.0]])
    Ps, R, gate = np.array([np.eye(2), np.eye(2)]), 4.0 * np.eye(2), 9.21
    assert greedy(zs, xs, Ps, R, gate) == {0: 1}
    assert assign(zs, xs, Ps, R, gate) == {0: 0, 1: 1}
    # a detection outside every gate starts a track: no pair
    assert assign(np.array([[50.0, 0.0]]), xs, Ps, R, gate) == {}
    # one track, two detections in its gate: the nearer takes it
    assert assign(np.array([[3.0, 0.0], [1.0, 0.0]]), xs[:1], Ps[:1], R, gate) == {1: 0}


def looks_over(tracker, targets, rng, n, p_d=0.7, spread=10.0):
    """n looks centred near the targets' middle, each target detected with p_d at the
    ATR's noise, classes right (adversarial for the first target)."""
    mid = np.mean(targets, axis=0)
    for _ in range(n):
        c = mid + rng.uniform(-spread, spread, 2)
        dets = [(*(np.array(t) + rng.normal(0, 25.0, 2)), k == 0)
                for k, t in enumerate(targets) if rng.random() < p_d]
        rng.shuffle(dets)
        tracker.process_look(float(c[0]), float(c[1]), 25.0, dets)


@pytest.mark.parametrize("seed", range(5))
def test_two_targets_closer_than_the_noise_are_two_confirmed_tracks(seed):
    """Targets 16 ft apart, the ATR's noise 25 ft: their positions cannot tell them apart,
    but a look that detects both says two (a target gives one detection a look)."""
    tr = tracker_for(scenario.load("search"))
    targets = [(100.0, 100.0), (116.0, 100.0)]
    looks_over(tr, targets, np.random.default_rng(seed), 40)
    confirmed = [t for t in tr.tracks if t.status == CONFIRMED]
    assert len(confirmed) == 2, [(t.ident, t.status, t.x) for t in tr.tracks]
    for t in confirmed:
        assert min(math.dist(t.x, g) for g in targets) < 25.0


@pytest.mark.parametrize("seed", range(5))
def test_one_target_seen_many_times_is_one_confirmed_track(seed):
    tr = tracker_for(scenario.load("search"))
    looks_over(tr, [(100.0, 100.0)], np.random.default_rng(seed), 40)
    confirmed = [t for t in tr.tracks if t.status == CONFIRMED]
    assert len(confirmed) == 1 and math.dist(confirmed[0].x, (100, 100)) < 10.0


def two_tracks_of_one_target():
    """A tracker holding two tracks of the target at (100, 100), as a look's detection
    outside the first track's gate leaves them, each with its own detections."""
    tr = tracker_for(scenario.load("search"))
    cfg = tr.cfg
    rng = np.random.default_rng(7)
    tracks = []
    for ident, (p_adv, n) in enumerate([(0.8, 3), (0.8, 1)]):
        zs = [np.array([100.0, 100.0]) + rng.normal(0, 25.0, 2) for _ in range(n)]
        t = Track.start(ident, zs[0], cfg.R)
        for z in zs[1:]:
            t.update_position(z)
        t.seen = [(*z, 100.0 + 5 * ident, 95.0, 25.0) for z in zs]
        for k in range(n):  # looks of its own: (sensor 0, seq) ident * 10 + k
            t.update_detection(sprt.llr_look(True, 0.7, cfg.p_fa), cfg.ln_a, cfg.ln_b,
                               (0, ident * 10 + k), True)
        t.update_detection(sprt.llr_look(False, 0.7, cfg.p_fa), cfg.ln_a, cfg.ln_b,
                           (0, 99))  # one look covered both and saw neither
        t.p_adversarial = p_adv
        t.locate(cfg.R, tr._q(t))
        tracks.append(t)
    tr.tracks, tr._next = tracks, 2
    return tr, tracks


def test_a_targets_two_tracks_merge_into_one_with_their_evidence():
    tr, (a, b) = two_tracks_of_one_target()
    zs = [(z[0], z[1]) for t in (a, b) for z in t.seen]
    llr = sum(v for _, v in {**a.evidence, **b.evidence}.values())  # look 99 once
    assert a.status == CONFIRMED and b.status == TENTATIVE
    tr.process_look(100.0, 95.0, 25.0, [], (0, 100))  # covers both, sees nothing
    assert tr.merges == 1 and [t.ident for t in tr.tracks] == [0]  # the confirmed one kept
    m = tr.tracks[0]
    # location: least squares over both tracks' four detections (equal noise: the mean)
    np.testing.assert_allclose(m.kf.x, np.mean(zs, axis=0), rtol=1e-9)
    np.testing.assert_allclose(m.kf.P, 625.0 / 4 * np.eye(2), rtol=1e-9)
    assert m.detections == 4 and len(m.seen) == 4
    # class: each track's 0.8 is one report "adversarial" right with 0.8; merged, the
    # two reports: odds 4 x 4, p = 16 / 17
    assert m.p_adversarial == pytest.approx(16 / 17)
    # detection: each look once, the shared one too; decided, as the confirmed one was
    assert m.status == CONFIRMED and m.looks == 6 and set(m.evidence) == \
        {(0, 0), (0, 1), (0, 2), (0, 10), (0, 99), (0, 100)}
    assert sum(v for _, v in m.evidence.values()) == pytest.approx(llr + m.evidence[0, 100][1])


def test_tracks_detected_together_are_two_targets_however_close():
    tr, (a, b) = two_tracks_of_one_target()
    cfg = tr.cfg
    for seq in range(200, 204):  # four looks that detected both
        for t in (a, b):
            t.update_detection(sprt.llr_look(True, 0.7, cfg.p_fa), cfg.ln_a, cfg.ln_b,
                               (0, seq), True)
    tr.process_look(100.0, 95.0, 25.0, [], (0, 100))
    assert tr.merges == 0 and len(tr.tracks) == 2


def test_tentative_tracks_merge_and_test_on_all_their_looks():
    tr, (a, b) = two_tracks_of_one_target()
    a.status, a.llr = TENTATIVE, 1.0  # as if it had not crossed yet
    b.llr = 2.0
    a.evidence = {(0, 0): (True, 1.5), (0, 99): (False, -0.5)}
    b.evidence = {(0, 10): (True, 2.5), (0, 99): (False, -0.5)}
    tr.process_look(100.0, 95.0, 25.0, [], (0, 100))
    m = tr.tracks[0]
    miss = m.evidence[0, 100][1]
    assert len(tr.tracks) == 1 and m.ident == 0 and m.llr == pytest.approx(3.5 + miss)
    assert m.status == TENTATIVE


def test_footprint_posterior_against_brute_force():
    """The grid moments against a fine brute-force grid of the same density: two
    detections near the edge of their footprints and one false alarm far off."""
    seen = np.array([[130.0, 100.0, 95.0, 100.0, 25.0],
                     [128.0, 92.0, 100.0, 90.0, 25.0],
                     [60.0, 80.0, 65.0, 75.0, 25.0]])
    q = 0.014
    x_rls = seen[:, :2].mean(axis=0)
    mean, cov = posterior_moments(x_rls, Q / 3, seen, Q, q)
    g = np.linspace(-50.0, 250.0, 1501)
    X, Y = np.meshgrid(g, g, indexing="ij")
    like = np.ones_like(X)
    for zx, zy, cx, cy, r in seen:
        inside = (X - cx) ** 2 + (Y - cy) ** 2 <= r * r
        n = np.exp(-0.5 * ((X - zx) ** 2 + (Y - zy) ** 2) / 625.0) / (2 * np.pi * 625.0)
        like *= np.where(inside, (1 - q) * n, 0.0) + q / (np.pi * r * r)
    support = np.zeros_like(X, bool)
    for _, _, cx, cy, r in seen:
        support |= (X - cx) ** 2 + (Y - cy) ** 2 <= r * r
    w = np.where(support, like, 0.0)
    w /= w.sum()
    m = np.array([(w * X).sum(), (w * Y).sum()])
    var = np.array([(w * (X - m[0]) ** 2).sum(), (w * (Y - m[1]) ** 2).sum()])
    # the grid (3 sigma of RLS and R about it) holds every footprint here, the false
    # alarm's too: the same density, the same moments
    assert np.hypot(*(mean - m)) < 0.5
    np.testing.assert_allclose(np.diag(cov), var, rtol=0.15)
    # the footprints pull the estimate in from the ATR positions, not to their centres
    assert 95.0 < mean[0] < 125.0


def test_class_cost_is_the_reports_likelihood_against_even_odds():
    cost = class_cost(np.array([True, False]), np.array([0.5, 0.99, 0.01]), 0.8)
    np.testing.assert_allclose(cost[:, 0], 0.0, atol=1e-12)  # an undecided track: nothing
    like = 0.99 * 0.8 + 0.01 * 0.2  # "adversarial" from a track 0.99 adversarial
    assert cost[0, 1] == pytest.approx(-2 * math.log(2 * like)) and cost[0, 1] < 0
    assert cost[1, 1] == pytest.approx(-2 * math.log(2 * (1 - like))) and cost[1, 1] > 0
    np.testing.assert_allclose(cost[0, 1:], cost[1, 2::-1][:2])  # symmetric in the class
    # the report decides between two tracks at the same distance
    xs, Ps = np.array([[0.0, 0.0], [0.0, 0.0]]), np.array([np.eye(2), np.eye(2)])
    zs = np.array([[1.0, 0.0]])
    for adv, track in ((True, 0), (False, 1)):
        extra = class_cost(np.array([adv]), np.array([0.99, 0.01]), 0.8)
        assert assign(zs, xs, Ps, Q, 9.21, extra) == {0: track}


@pytest.mark.parametrize("seed", range(5))
def test_two_targets_of_two_classes_closer_than_the_noise_keep_their_classes(seed):
    """Targets 6 ft apart under 25 ft of noise, one adversarial: where they lie cannot
    sort their detections, what the ATR says they are (right 4 times in 5) can. Two
    confirmed tracks, each decided its own target's class."""
    tr = tracker_for(scenario.load("search"))
    rng = np.random.default_rng(100 + seed)
    targets = [((100.0, 100.0), True), ((106.0, 100.0), False)]
    for _ in range(60):
        c = np.array([103.0, 100.0]) + rng.uniform(-10, 10, 2)
        dets = [(*(np.array(x) + rng.normal(0, 25.0, 2)), adv if rng.random() < 0.8
                 else not adv) for x, adv in targets if rng.random() < 0.7]
        rng.shuffle(dets)
        tr.process_look(float(c[0]), float(c[1]), 25.0, dets)
    confirmed = [t for t in tr.tracks if t.status == CONFIRMED]
    assert len(confirmed) == 2, [(t.ident, t.status, t.x, t.p_adversarial) for t in tr.tracks]
    assert sorted(t.p_adversarial >= 0.95 for t in confirmed) == [False, True]
    assert all(t.p_adversarial >= 0.95 or t.p_adversarial <= 0.05 for t in confirmed)


def confirmed_track(tr, ident, zs, footprint):
    """A confirmed track that took detections zs, each from `footprint` (c_x, c_y, R)
    of a look of its own."""
    t = Track.start(ident, zs[0], tr.cfg.R)
    for z in zs[1:]:
        t.update_position(z)
    t.seen = [(*z, *footprint(k)) for k, z in enumerate(zs)]
    t.status = CONFIRMED
    t.locate(tr.cfg.R, tr._q(t))
    return t


def test_a_track_between_two_targets_is_retracted_a_third_target_is_not():
    """Targets 56 ft apart, each with its own confirmed track of 30 detections; a third
    track took 8 detections of each (early, while its gate reached both), and lies
    between them. The two tracks explain its detections better than it does: it is
    retracted. A real third target midway, with its own 16 detections, is kept."""
    rng = np.random.default_rng(3)
    left, right, mid = np.array([100.0, 100.0]), np.array([156.0, 100.0]), \
        np.array([128.0, 100.0])

    def near(x, n):
        return [x + rng.normal(0, 25.0, 2) for _ in range(n)]

    def around(x):
        return lambda k: (*(x + rng.uniform(-12, 12, 2)), 25.0)

    for third, zs, at in (("phantom", near(left, 8) + near(right, 8), mid),
                          ("target", near(mid, 16), mid)):
        tr = tracker_for(scenario.load("search"))
        a = confirmed_track(tr, 0, near(left, 30), around(left))
        b = confirmed_track(tr, 1, near(right, 30), around(right))
        c = confirmed_track(tr, 2, zs, around(at))
        tr.tracks, tr._next = [a, b, c], 3
        tr._retract_phantoms()
        assert (a.status, b.status) == (CONFIRMED, CONFIRMED), third
        assert c.status == (REJECTED if third == "phantom" else CONFIRMED), third
        assert tr.phantoms == (third == "phantom")


def test_tracks_that_may_be_one_target_keep_a_weight_until_the_looks_decide():
    """Two resolved tracks (located, classified, confirmed) that are one point and whose
    shared looks have not said two keep weights (the vehicles come back); decided, none."""
    tr, (a, b) = two_tracks_of_one_target()
    th = tr.cfg.thresholds
    for t in (a, b):
        t.kf.P, t.located, t.p_adversarial, t.llr = 10.0 * np.eye(2), None, 0.999, 20.0
        t.status = CONFIRMED
    assert weights([a, b], th).tolist() == [0.0, 0.0]
    open_ = {a.ident: -2.0, b.ident: -2.0}  # two targets 7.4 times as likely as one
    w = weights([a, b], th, open_, tr.cfg.ln_a)
    assert w.tolist() == pytest.approx([0.5, 0.5])
    decided = {a.ident: -tr.cfg.ln_a - 1, b.ident: -tr.cfg.ln_a - 1}
    assert weights([a, b], th, decided, tr.cfg.ln_a).tolist() == [0.0, 0.0]


@pytest.mark.parametrize("seed", range(5))
def test_a_track_confirmed_on_false_alarms_is_refuted_by_the_looks_that_follow(seed):
    """Three false alarms near one place confirm a track (two detections after the one
    that made it: 2 x 4.2 > ln A = 6.9). Looks over that place then see nothing: the track
    is retracted at the first look after which all its looks' LLRs sum to -ln A or less,
    and not before. A real target (p_d = 0.7) looked at as long stays confirmed."""
    rng = np.random.default_rng(seed)
    place = np.array([100.0, 100.0])
    tr = tracker_for(scenario.load("search"))
    for _ in range(3):
        z = place + rng.normal(0, 3.0, 2)
        tr.process_look(100.0, 100.0, 25.0, [(float(z[0]), float(z[1]), False)])
    (t,) = tr.tracks
    assert t.status == CONFIRMED
    for k in range(200):
        c = place + rng.uniform(-10, 10, 2)
        before = sum(v for _, v in t.evidence.values())
        tr.process_look(float(c[0]), float(c[1]), 25.0, [])
        after = sum(v for _, v in t.evidence.values())
        assert after < before  # a miss is evidence against
        if t.status == REJECTED:
            break
        assert after > -tr.cfg.ln_a, k
    assert t.status == REJECTED and after <= -tr.cfg.ln_a and tr.refuted == 1
    assert t.weight == 0.0 and tr.state_dict()["refuted"] == 1

    real = tracker_for(scenario.load("search"))
    looks_over(real, [(100.0, 100.0)], np.random.default_rng(seed), 200)
    confirmed = [t for t in real.tracks if t.status == CONFIRMED]
    assert len(confirmed) == 1 and real.refuted == 0


def confirmed_pair(apart: float, shared: int = 0, both: int = 0):
    """A tracker holding two confirmed tracks `apart` ft apart, each located to 5 ft
    (P = 25 I), with `shared` looks that covered both, `both` of them detecting both."""
    tr = tracker_for(scenario.load("search"))
    cfg = tr.cfg
    tracks = []
    for ident, x in enumerate([(100.0, 100.0), (100.0 + apart, 100.0)]):
        t = Track.start(ident, np.array(x), cfg.R)
        for k in range(6 - 2 * ident):  # the first is the surer: more looks saw it
            t.update_detection(sprt.llr_look(True, 0.7, cfg.p_fa), cfg.ln_a, cfg.ln_b,
                               (ident, k), True)
        for k in range(shared):
            t.update_detection(sprt.llr_look(k < both, 0.7, cfg.p_fa), cfg.ln_a, cfg.ln_b,
                               (9, k), k < both)
        t.located = (np.array(x), 25.0 * np.eye(2))
        tracks.append(t)
    tr.tracks, tr._next = tracks, 2
    assert [t.status for t in tracks] == [CONFIRMED, CONFIRMED]
    return tr


def test_a_target_split_in_two_tracks_is_shown_once_until_the_looks_say_two():
    """25 ft apart at 5 ft each: Mahalanobis^2 12.5, beyond the merge gate (9.21), within
    the doubt gate (18.42). Their positions cannot tell one target split in two from two
    targets (docs/results.md); the looks that covered both can, with the confirmation's
    odds: each look that detected both adds ln(0.49 / 0.01), each other ln(0.51 / 0.99)."""
    def shown(*args):
        tr = confirmed_pair(*args)
        assert tr.merges == 0 and [t.status for t in tr.tracks] == [CONFIRMED] * 2
        return tr.shown()

    assert shown(25.0) == {0: CONFIRMED, 1: TENTATIVE}  # the surer one is shown
    assert shown(25.0, 3) == {0: CONFIRMED, 1: TENTATIVE}  # 3 looks, each saw one at most
    assert shown(25.0, 3, 1) == {0: CONFIRMED, 1: TENTATIVE}  # LLR 2.6 < ln A = 6.9
    assert shown(25.0, 3, 2) == {0: CONFIRMED, 1: CONFIRMED}  # LLR 7.1: two targets
    assert shown(35.0) == {0: CONFIRMED, 1: CONFIRMED}  # Mahalanobis^2 24.5: two
    tr = confirmed_pair(25.0)
    tr.tracks[0].status = TENTATIVE  # a tentative track hides no other
    assert tr.shown() == {0: TENTATIVE, 1: CONFIRMED}


def test_fusion_publishes_the_statuses_shown():
    """What the operator reads (TargetBeliefs, on the bus) is Tracker.shown, not the
    SPRT's status: a fusion on the in-process bus holding the split pair, a plain
    subscriber beside it."""
    from smc.messages import TargetBeliefs
    from smc.mission import Mission
    from smc.runtime.bus import Keys
    from smc.runtime.inproc import Simulation
    from smc.runtime.service import Context
    from smc_services.fusion import Fusion

    keys, sim = Keys("shown"), Simulation()
    bus, clock = sim.node()
    fusion = Fusion(Context(bus, clock, keys, Mission.from_scenario(
        scenario.load("search"), vehicles=1), ident=0))
    fusion.tracker = confirmed_pair(25.0)
    reader, _ = sim.node()
    got = []
    reader.subscribe(keys.targets(), TargetBeliefs, lambda k, m: got.append(m))
    sim.schedule(0.0, fusion.start)
    sim.run_until(1.0)
    assert got and [(b.track, b.status) for b in got[-1].tracks] == \
        [(0, CONFIRMED), (1, TENTATIVE)]
