"""One hypothesised target (sec. II.C): its location by recursive least squares and the
footprints that saw it, its detection by SPRT, its class by Bayes, and what two tracks of
one target become when merged.

RLS is a filterpy KalmanFilter with identity dynamics and zero process noise over the ATR's
positions (noise Q_s): for a stationary target exactly the batch least-squares estimate.
The estimate a track publishes adds what RLS cannot: the camera saw the target only inside
its footprint, and a detection may be a false alarm (smc.footprints: the posterior on a
grid about the RLS estimate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from smc import sprt
from smc.footprints import posterior_moments

if TYPE_CHECKING:
    from filterpy.kalman import KalmanFilter

TENTATIVE, CONFIRMED, REJECTED = "tentative", "confirmed", "rejected"


def _logit(p: float) -> float:
    p = min(max(p, 1e-12), 1 - 1e-12)
    return math.log(p / (1 - p))


def sigmoid(z: float) -> float:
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
        self.p_adversarial = sigmoid(_logit(self.p_adversarial) + _logit(other.p_adversarial))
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


def coverage_probability(mean, P, cx: float, cy: float, radius: float) -> float:
    """P(|target - c| <= R) for a target ~ N(mean, P), with P taken as isotropic
    (sigma^2 = tr(P) / 2): a non-central chi-square with 2 degrees of freedom."""
    from scipy.special import chndtr  # at the first track: scipy.special is 0.1 s to import

    s2 = max(float(np.trace(P)) / 2.0, 1e-12)
    d2 = (mean[0] - cx) ** 2 + (mean[1] - cy) ** 2
    return float(chndtr(radius * radius / s2, 2.0, d2 / s2))
