"""Target tracks and their beliefs (sec. II.C): location by recursive least squares, detection
by SPRT, class by Bayes, and the target weights of eq. 30.

RLS is a filterpy KalmanFilter with identity dynamics and zero process noise: for a
stationary target it is exactly the batch least-squares estimate, updated one measurement
at a time, with covariance P = (sum_i R_i^-1)^-1.

Each detection carries two facts about the target: the ATR's measured position (noise
Q_s) and the footprint it was seen in (the target was inside the circle of radius R: as a
measurement, its centre with the variance R^2/4 per axis of a uniform disk). Fused, they
are one measurement with R_eff = (Q_s^-1 + (R^2/4)^-1)^-1: with the paper's 25 ft noise
and 25 ft footprint, 11 ft instead of 25 ft per detection. Association is gated twice: by
the Mahalanobis distance, and by the track being plausibly inside the
footprint at all (a detection cannot come from a target the camera did not see); the
distance is that of the fused measurement, with S = P + R_eff.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.special import chndtr

from smc import sprt

log = logging.getLogger(__name__)

TENTATIVE, CONFIRMED, REJECTED = "tentative", "confirmed", "rejected"
MIN_COVERAGE = 0.01  # a track this unlikely to be in the footprint is not a detection's source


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

    @classmethod
    def start(cls, ident: int, z: np.ndarray, R: np.ndarray) -> Track:
        """A track from its first measurement: x = z, P = R (one least-squares sample)."""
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
        return self.kf.x

    @property
    def P(self) -> np.ndarray:
        return self.kf.P

    @property
    def p_detect(self) -> float:
        return sprt.posterior(self.llr)

    def update_position(self, z: np.ndarray, R: np.ndarray | None = None) -> None:
        """RLS step: predict (identity, no process noise) then update with noise R."""
        self.kf.predict()
        self.kf.update(np.asarray(z, float), R=R)
        self.detections += 1

    def update_detection(self, llr: float, ln_a: float, ln_b: float) -> None:
        """Add one look's LLR; decide when a Wald threshold is crossed (then stop testing)."""
        self.looks += 1
        if self.status != TENTATIVE:
            return
        self.llr += llr
        if self.llr >= ln_a:
            self.status = CONFIRMED
        elif self.llr <= ln_b:
            self.status = REJECTED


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


@dataclass
class Tracker:
    """All tracks, updated look by look: association, RLS, SPRT, Bayes, weights."""

    cfg: TrackerConfig
    tracks: list[Track] = field(default_factory=list)
    _next: int = 0

    def state_dict(self) -> dict:
        """Everything the tracks are, as plain values and arrays (a checkpoint)."""
        return {"next": self._next, "tracks": [
            {"ident": t.ident, "x": t.kf.x, "P": t.kf.P, "R": t.kf.R, "llr": t.llr,
             "p_adversarial": t.p_adversarial, "status": t.status,
             "detections": t.detections, "looks": t.looks, "weight": t.weight}
            for t in self.tracks]}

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
            tracks.append(t)
        nxt = int(d["next"])
        if any(t.ident >= nxt for t in tracks):
            raise ValueError(f"next track id {nxt} not above every track's")
        self.tracks, self._next = tracks, nxt

    def process_look(self, cx: float, cy: float, radius: float, detections) -> bool:
        """Fold one look (footprint centre, radius, [(x, y, adversarial)]) into the tracks.
        Returns whether any belief changed."""
        cfg = self.cfg
        R_fp = np.eye(2) * (radius * radius / 4.0)  # the footprint as a measurement
        R_eff = np.linalg.inv(np.linalg.inv(cfg.R) + np.linalg.inv(R_fp))
        c = np.array([cx, cy])
        # fuse each ATR position with the footprint it was seen in (information form)
        zs = [R_eff @ (np.linalg.solve(cfg.R, [x, y]) + np.linalg.solve(R_fp, c))
              for x, y, _ in detections]
        assigned = self._associate(zs, R_eff, cx, cy, radius)
        changed = False
        for k, (z, (_, _, adv)) in enumerate(zip(zs, detections, strict=True)):
            i = assigned.get(k)
            if i is None:
                if len(self.tracks) == cfg.max_tracks:
                    log.warning("more than max_tracks = %d tracks: the overall missed-"
                                "detection bound P_dreq no longer holds", cfg.max_tracks)
                t = Track.start(self._next, z, R_eff)
                self._next += 1
                t.p_adversarial = bayes_class(0.5, adv, cfg.p_class_correct)
                t.update_detection(self._llr(t, cx, cy, radius, True), cfg.ln_a, cfg.ln_b)
                self.tracks.append(t)
            else:
                t = self.tracks[i]
                t.update_position(z, R_eff)
                t.p_adversarial = bayes_class(t.p_adversarial, adv, cfg.p_class_correct)
                t.update_detection(self._llr(t, cx, cy, radius, True), cfg.ln_a, cfg.ln_b)
            changed = True
        hit = set(assigned.values())
        for i, t in enumerate(self.tracks):
            if i in hit or t.status == REJECTED:
                continue
            if math.hypot(t.x[0] - cx, t.x[1] - cy) <= radius:  # covered, not seen
                t.update_detection(self._llr(t, cx, cy, radius, False), cfg.ln_a, cfg.ln_b)
                changed = True
        if changed:
            for t, w in zip(self.tracks, weights(self.tracks, cfg.thresholds), strict=True):
                t.weight = float(w)
        return changed

    def _associate(self, zs, R_eff, cx: float, cy: float, radius: float) -> dict[int, int]:
        """Greedy nearest-first gating on the Mahalanobis distance of each fused
        measurement, S = P + R_eff, among tracks plausibly inside the footprint; each track
        takes at most one detection per look; rejected tracks take none."""
        pairs = []
        candidates = [i for i, t in enumerate(self.tracks) if t.status != REJECTED and
                      coverage_probability(t.x, t.P, cx, cy, radius) >= MIN_COVERAGE]
        for k, z in enumerate(zs):
            for i in candidates:
                t = self.tracks[i]
                d = z - t.x
                m2 = float(d @ np.linalg.solve(t.P + R_eff, d))
                if m2 <= self.cfg.gate:
                    pairs.append((m2, k, i))
        out: dict[int, int] = {}
        used: set[int] = set()
        for _, k, i in sorted(pairs):
            if k not in out and i not in used:
                out[k] = i
                used.add(i)
        return out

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
