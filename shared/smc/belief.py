"""Target tracks and their beliefs (sec. II.C): location by recursive least squares and
the footprints that saw the target, detection by SPRT, class by Bayes, the target weights of
eq. 30, and which detection and which track is which target.

RLS is a filterpy KalmanFilter with identity dynamics and zero process noise over the ATR's
positions (noise Q_s): for a stationary target exactly the batch least-squares estimate.
The estimate a track publishes adds what RLS cannot: the camera saw the target only inside
its footprint, and a detection may be a false alarm (smc.footprints: the posterior on a
grid about the RLS estimate).

A look's detections are assigned to the tracks at once (GNN, smc.association: the
Mahalanobis distance under S = P + Q_s, gated, among tracks plausibly inside the
footprint); one left over starts a track. Its SPRT starts after that detection: the look
that made the track is why it is tested, not evidence for it (counted, one more false
alarm would confirm a false track, and Wald's alpha would not hold). Two tracks that are
statistically one target, and that the looks covering both do not say are two, are merged
into one, their evidence combined: a target is shown as one track.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy.special import chndtr

from smc import association, sprt
from smc.footprints import posterior_moments

if TYPE_CHECKING:
    from filterpy.kalman import KalmanFilter

log = logging.getLogger(__name__)

TENTATIVE, CONFIRMED, REJECTED = "tentative", "confirmed", "rejected"
ONE_TARGET = 0.0  # LLR of two targets against one at or below which two tracks are one
MIN_COVERAGE = 0.01  # a track this unlikely to be in the footprint is not a detection's source


def _logit(p: float) -> float:
    p = min(max(p, 1e-12), 1 - 1e-12)
    return math.log(p / (1 - p))


def _sigmoid(z: float) -> float:
    return 1.0 / (1.0 + math.exp(-z)) if z >= 0 else math.exp(z) / (1.0 + math.exp(z))


def entropy(p: float) -> float:
    """H(p) = -p ln p - (1 - p) ln(1 - p), in nats (eq. 30)."""
    if p <= 0.0 or p >= 1.0:
        return 0.0
    return -p * math.log(p) - (1 - p) * math.log(1 - p)


def bayes_class(p: float, observed_adversarial: bool, p_correct: float) -> float:
    """P(adversarial) after one ATR class report that is right with probability p_correct."""
    like_adv = p_correct if observed_adversarial else 1 - p_correct
    like_not = 1 - p_correct if observed_adversarial else p_correct
    num = p * like_adv
    den = num + (1 - p) * like_not
    return num / den if den > 0 else p


@dataclass
class Track:
    """One hypothesised target."""

    ident: int
    kf: KalmanFilter
    llr: float = 0.0
    p_adversarial: float = 0.5
    status: str = TENTATIVE
    detections: int = 0
    looks: int = 0
    weight: float = 0.0
    # every covering look's outcome, by look: (detected, its LLR): what a merge combines
    evidence: dict[tuple, tuple[bool, float]] = field(default_factory=dict)
    # its detections: (z_x, z_y, c_x, c_y, R), the ATR's position and the footprint's
    seen: list[tuple[float, float, float, float, float]] = field(default_factory=list)
    located: tuple[np.ndarray, np.ndarray] | None = None  # (mean, cov) given footprints

    @classmethod
    def start(cls, ident: int, z: np.ndarray, R: np.ndarray) -> Track:
        """A track from its first measurement: x = z, P = R (one least-squares sample)."""
        from filterpy.kalman import KalmanFilter  # with scipy.stats (~1 s): at the first track

        kf = KalmanFilter(dim_x=2, dim_z=2)
        kf.x = np.asarray(z, float).copy()
        kf.P = np.asarray(R, float).copy()
        kf.F = np.eye(2)
        kf.H = np.eye(2)
        kf.R = np.asarray(R, float).copy()
        kf.Q = np.zeros((2, 2))
        return cls(ident, kf, detections=1)

    @property
    def x(self) -> np.ndarray:
        return self.kf.x if self.located is None else self.located[0]

    @property
    def P(self) -> np.ndarray:
        return self.kf.P if self.located is None else self.located[1]

    def locate(self, Q: np.ndarray, q: float) -> None:
        """The estimate given the detections and their footprints (smc.footprints)."""
        self.located = posterior_moments(self.kf.x, self.kf.P, np.array(self.seen), Q, q)

    @property
    def p_detect(self) -> float:
        return sprt.posterior(self.llr)

    def update_position(self, z: np.ndarray, R: np.ndarray | None = None) -> None:
        """RLS step: predict (identity, no process noise) then update with noise R."""
        self.kf.predict()
        self.kf.update(np.asarray(z, float), R=R)
        self.detections += 1

    def update_detection(self, llr: float, ln_a: float, ln_b: float, look: tuple = (),
                         detected: bool = False) -> None:
        """Add one look's LLR; decide when a Wald threshold is crossed (then stop testing)."""
        self.looks += 1
        self.evidence[look] = (detected, llr)
        if self.status != TENTATIVE:
            return
        self.llr += llr
        self._decide(ln_a, ln_b)

    def _decide(self, ln_a: float, ln_b: float) -> None:
        if self.llr >= ln_a:
            self.status = CONFIRMED
        elif self.llr <= ln_b:
            self.status = REJECTED

    def absorb(self, other: Track, ln_a: float, ln_b: float) -> None:
        """Become the one target this track and `other` are (their detections disjoint):
        location by least squares over both tracks' detections (information sum), class by
        both tracks' reports (log-odds sum), detection by the looks of either (a look that
        covered both counts once, as a detection if either took one), decided if either
        was (Wald's decision is final)."""
        I1, I2 = np.linalg.inv(self.kf.P), np.linalg.inv(other.kf.P)
        P = np.linalg.inv(I1 + I2)
        self.kf.x = P @ (I1 @ self.kf.x + I2 @ other.kf.x)
        self.kf.P = P
        self.seen += other.seen
        self.located = None
        self.detections += other.detections
        self.p_adversarial = _sigmoid(_logit(self.p_adversarial) + _logit(other.p_adversarial))
        decided = self.status if self.status != TENTATIVE else other.status
        for look, (det, llr) in other.evidence.items():
            mine = self.evidence.get(look)
            if mine is None or (det and not mine[0]):
                self.evidence[look] = (det, llr)
        self.looks = len(self.evidence)
        if decided == TENTATIVE:
            self.llr = sum(llr for _, llr in self.evidence.values())
            self._decide(ln_a, ln_b)
        else:
            self.status, self.llr = decided, max(self.llr, other.llr)


@dataclass(frozen=True)
class WeightThresholds:
    """Below all three, a track's uncertainty is resolved and its weight is zero (eq. 30)."""

    trace: float  # tr(P) [length^2]
    class_entropy: float  # H(p) [nats]
    detect_entropy: float = 0.2  # H(pi) [nats]


def weights(tracks: list[Track], th: WeightThresholds) -> np.ndarray:
    """w_i = tr(P_i) (1 + H(p_i)) (1 + H(pi_i)) (eq. 30), zero for rejected or resolved
    tracks, normalised to sum to one (all zero if every track is resolved)."""
    w = np.zeros(len(tracks))
    for i, t in enumerate(tracks):
        if t.status == REJECTED:
            continue
        tr, hp, hpi = float(np.trace(t.P)), entropy(t.p_adversarial), entropy(t.p_detect)
        if tr <= th.trace and hp <= th.class_entropy and hpi <= th.detect_entropy:
            continue
        w[i] = tr * (1 + hp) * (1 + hpi)
    total = w.sum()
    return w / total if total > 0 else w


@dataclass
class TrackerConfig:
    R: np.ndarray  # Q_s, measurement noise covariance
    p_d: object  # callable (x, y) -> detection probability at a place
    p_fa: float  # per-look false-alarm probability (sprt.false_alarm_probability)
    radius: float  # footprint radius R
    ln_a: float
    ln_b: float
    gate: float  # Mahalanobis^2 gate for association
    p_class_correct: float
    max_tracks: int
    thresholds: WeightThresholds
    merge_gate: float = 9.21  # Mahalanobis^2 under P_i + P_j below which two tracks are one


@dataclass
class Tracker:
    """All tracks, updated look by look: association, RLS, SPRT, Bayes, weights."""

    cfg: TrackerConfig
    tracks: list[Track] = field(default_factory=list)
    _next: int = 0
    _looks: int = 0  # looks without an identity of their own, numbered here
    merges: int = 0

    def state_dict(self) -> dict:
        """Everything the tracks are, as plain values and arrays (a checkpoint)."""
        return {"next": self._next, "tracks": [
            {"ident": t.ident, "x": t.kf.x, "P": t.kf.P, "R": t.kf.R, "llr": t.llr,
             "p_adversarial": t.p_adversarial, "status": t.status,
             "detections": t.detections, "looks": t.looks, "weight": t.weight,
             "evidence": [[*k, d, llr] for k, (d, llr) in t.evidence.items()],
             "seen": [list(r) for r in t.seen],
             "located": None if t.located is None else [t.located[0], t.located[1]]}
            for t in self.tracks], "looks": self._looks, "merges": self.merges}

    def load_state_dict(self, d: dict) -> None:
        """The tracks of a state_dict back (ValueError, KeyError or TypeError if it is
        not one; then the tracker is left as it was)."""
        tracks = []
        for e in d["tracks"]:
            x, P, R = (np.array(e[k], float) for k in ("x", "P", "R"))
            if x.shape != (2,) or P.shape != (2, 2) or R.shape != (2, 2):
                raise ValueError(f"track {e['ident']}: expected x (2,), P and R (2, 2)")
            if e["status"] not in (TENTATIVE, CONFIRMED, REJECTED):
                raise ValueError(f"track {e['ident']}: unknown status {e['status']!r}")
            t = Track.start(int(e["ident"]), x, R)
            t.kf.P = P
            t.llr, t.p_adversarial = float(e["llr"]), float(e["p_adversarial"])
            t.status, t.weight = e["status"], float(e["weight"])
            t.detections, t.looks = int(e["detections"]), int(e["looks"])
            t.evidence = {tuple(int(v) for v in r[:-2]): (bool(r[-2]), float(r[-1]))
                          for r in e.get("evidence", [])}
            t.seen = [tuple(float(v) for v in r) for r in e.get("seen", [])]
            if any(len(r) != 5 for r in t.seen):
                raise ValueError(f"track {e['ident']}: a detection is (z_x, z_y, c_x, c_y, R)")
            if e.get("located") is not None:
                mean, cov = (np.array(v, float) for v in e["located"])
                if mean.shape != (2,) or cov.shape != (2, 2):
                    raise ValueError(f"track {e['ident']}: expected located (2,), (2, 2)")
                t.located = (mean, cov)
            tracks.append(t)
        nxt = int(d["next"])
        if any(t.ident >= nxt for t in tracks):
            raise ValueError(f"next track id {nxt} not above every track's")
        self.tracks, self._next = tracks, nxt
        self._looks, self.merges = int(d.get("looks", 0)), int(d.get("merges", 0))

    def process_look(self, cx: float, cy: float, radius: float, detections,
                     look: tuple[int, ...] | None = None) -> bool:
        """Fold one look (footprint centre, radius, [(x, y, adversarial)]) into the tracks;
        `look` names it (sensor, seq) for merges to count it once. Returns whether any
        belief changed."""
        cfg = self.cfg
        if look is None:
            self._looks += 1
            look = (-1, self._looks)
        zs = [np.array([x, y], float) for x, y, _ in detections]
        assigned = self._associate(zs, cx, cy, radius)
        changed = False
        took = []
        for k, (z, (_, _, adv)) in enumerate(zip(zs, detections, strict=True)):
            i = assigned.get(k)
            if i is None:
                if len(self.tracks) == cfg.max_tracks:
                    log.warning("more than max_tracks = %d tracks: the overall missed-"
                                "detection bound P_dreq no longer holds", cfg.max_tracks)
                t = Track.start(self._next, z, cfg.R)
                self._next += 1
                t.p_adversarial = bayes_class(0.5, adv, cfg.p_class_correct)
                t.update_detection(0.0, cfg.ln_a, cfg.ln_b, look, True)  # its SPRT starts
                self.tracks.append(t)
            else:
                t = self.tracks[i]
                t.update_position(z)
                t.p_adversarial = bayes_class(t.p_adversarial, adv, cfg.p_class_correct)
                t.update_detection(self._llr(t, cx, cy, radius, True), cfg.ln_a, cfg.ln_b,
                                   look, True)
            t.seen.append((*detections[k][:2], cx, cy, radius))
            t.locate(cfg.R, self._q(t))
            took.append(t)
            changed = True
        hit = {id(t) for t in took}
        for t in self.tracks:
            if id(t) in hit or t.status == REJECTED:
                continue
            if math.hypot(t.x[0] - cx, t.x[1] - cy) <= radius:  # covered, not seen
                t.update_detection(self._llr(t, cx, cy, radius, False), cfg.ln_a, cfg.ln_b,
                                   look)
                changed = True
        if changed:
            self._merge_duplicates()
            for t, w in zip(self.tracks, weights(self.tracks, cfg.thresholds), strict=True):
                t.weight = float(w)
        return changed

    def _associate(self, zs, cx: float, cy: float, radius: float) -> dict[int, int]:
        """GNN (smc.association) of the look's detections to the tracks plausibly inside
        the footprint, S = P + Q_s; rejected tracks take none."""
        candidates = [i for i, t in enumerate(self.tracks) if t.status != REJECTED and
                      coverage_probability(t.x, t.P, cx, cy, radius) >= MIN_COVERAGE]
        if not zs or not candidates:
            return {}
        xs = np.array([self.tracks[i].x for i in candidates])
        Ps = np.array([self.tracks[i].P for i in candidates])
        got = association.assign(np.array(zs), xs, Ps, self.cfg.R, self.cfg.gate)
        return {k: candidates[j] for k, j in got.items()}

    def _merge_duplicates(self) -> None:
        """Merge every pair of live tracks that are one target, until none is left: a
        target is shown as one track."""
        while True:
            live = [t for t in self.tracks if t.status != REJECTED]
            pair = next(((a, b) for i, a in enumerate(live) for b in live[i + 1:]
                         if self._one_target(a, b)), None)
            if pair is None:
                return
            a, b = pair
            keep, drop = (a, b) if (a.status == CONFIRMED) >= (b.status == CONFIRMED) \
                else (b, a)
            keep.absorb(drop, self.cfg.ln_a, self.cfg.ln_b)
            keep.locate(self.cfg.R, self._q(keep))
            self.tracks.remove(drop)
            self.merges += 1
            log.info("tracks %d and %d are one target: merged into %d", a.ident, b.ident,
                     keep.ident)

    def _one_target(self, a: Track, b: Track) -> bool:
        """Two tracks are one target when their estimates are statistically the same point
        and the looks that covered both do not say two: a target gives at most one
        detection a look, so two tracks both detected in one look are two targets unless a
        false alarm came with it. Log-likelihood ratio of two targets against one over the
        shared looks: a look that detected both, ln(p_d^2 / p_fa); one that did not,
        ln((1 - p_d^2) / (1 - p_fa)); two when it is positive."""
        if not association.same_target(a.x, a.P, b.x, b.P, self.cfg.merge_gate):
            return False
        shared = a.evidence.keys() & b.evidence.keys()
        both = sum(1 for k in shared if a.evidence[k][0] and b.evidence[k][0])
        mid = (a.x + b.x) / 2
        p_d2 = min(self.cfg.p_d(mid[0], mid[1]) ** 2, 1 - 1e-9)
        p_fa = self.cfg.p_fa
        llr = both * math.log(p_d2 / p_fa) + \
            (len(shared) - both) * math.log((1 - p_d2) / (1 - p_fa))
        return llr <= ONE_TARGET

    def _q(self, t: Track) -> float:
        """P(a detection the track took was a false alarm) at the track's place."""
        p_d = self.cfg.p_d(t.x[0], t.x[1])
        return self.cfg.p_fa / (p_d + self.cfg.p_fa)

    def _llr(self, t: Track, cx: float, cy: float, radius: float, detected: bool) -> float:
        """The look's LLR with the effective detection probability p_d(place) times the
        probability that the footprint really covers the target given the track."""
        p_d = self.cfg.p_d(t.x[0], t.x[1]) * coverage_probability(t.x, t.P, cx, cy, radius)
        return sprt.llr_look(detected, p_d, self.cfg.p_fa)


def coverage_probability(mean, P, cx: float, cy: float, radius: float) -> float:
    """P(|target - c| <= R) for a target ~ N(mean, P), with P taken as isotropic
    (sigma^2 = tr(P) / 2): a non-central chi-square with 2 degrees of freedom."""
    s2 = max(float(np.trace(P)) / 2.0, 1e-12)
    d2 = (mean[0] - cx) ** 2 + (mean[1] - cy) ** 2
    return float(chndtr(radius * radius / s2, 2.0, d2 / s2))
