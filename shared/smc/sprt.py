"""Sequential probability ratio test for target detection (sec. II.C; Wald 1945).

H1: a target is at the track; H0: it is not (what was seen were false alarms). Every look
whose footprint covers the track adds a log-likelihood ratio, detections and misses alike
(absence is evidence). The test stops at Wald's thresholds
    ln A = ln((1 - beta) / alpha)   (accept H1: confirmed)
    ln B = ln(beta / (1 - alpha))   (accept H0: rejected)
with alpha the false-alarm and beta the missed-detection probability of one test.
"""

from __future__ import annotations

import math


def thresholds(alpha: float, beta: float) -> tuple[float, float]:
    """(ln A, ln B) for false-alarm probability alpha and missed-detection beta."""
    if not (0 < alpha < 1 and 0 < beta < 1 and alpha + beta < 1):
        raise ValueError("expected 0 < alpha, beta and alpha + beta < 1")
    return math.log((1 - beta) / alpha), math.log(beta / (1 - alpha))


def per_track_beta(p_missed_overall: float, max_tracks: int) -> float:
    """Split the overall missed-detection requirement P_dreq over the tracks (Bonferroni):
    with at most max_tracks tests, each at beta = P_dreq / max_tracks, the probability that
    any true target is missed is at most P_dreq (union bound)."""
    if max_tracks < 1:
        raise ValueError("max_tracks must be at least 1")
    return p_missed_overall / max_tracks


def false_alarm_probability(rate: float) -> float:
    """Probability that a look reports at least one false alarm, for a Poisson rate per look.

    With the paper's sensor noise (25 ft, the footprint radius) a track's gate covers the
    whole footprint, so any false alarm in a covering look would associate with it."""
    return min(max(1.0 - math.exp(-rate), 1e-9), 1.0 - 1e-9)


def llr_look(detected: bool, p_d: float, p_fa: float) -> float:
    """Log-likelihood ratio ln P(look | H1) / P(look | H0) of one covering look.

    Under H1 a detection comes from the target (p_d) or a false alarm; under H0 only from a
    false alarm (p_fa). A miss under H1 needs the target missed and no false alarm.
    """
    p_d = min(max(p_d, 0.0), 1.0 - 1e-12)
    if detected:
        return math.log((p_d + (1.0 - p_d) * p_fa) / p_fa)
    return math.log(1.0 - p_d)


def posterior(llr: float, prior: float = 0.5) -> float:
    """Probability the target exists, pi = P(H1 | looks), from the accumulated LLR."""
    z = llr + math.log(prior / (1 - prior))
    if z >= 0:
        return 1.0 / (1.0 + math.exp(-z))
    e = math.exp(z)
    return e / (1.0 + e)
