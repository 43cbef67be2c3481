"""Which detection of a look came from which track: global nearest neighbour (GNN).

All of one look's detections are assigned at once, each to at most one track and each
track to at most one detection (a target gives at most one detection per look), so as to
minimise the summed squared Mahalanobis distance of the pairs, each within the gate; a
detection left over starts a track. The optimum is scipy's assignment solver (Jonker-
Volgenant) on the detections x (tracks + one "new track" slot per detection) matrix, a
new track costing the gate (Blackman & Popoli 1999, sec. 6.3): a pair farther than the
gate is never taken, and no sequential, nearest-first choice can take a detection that
the optimum would give to another track.

With class reports, the cost of a pair adds -2 ln of the report's likelihood under the
track's class belief relative to a new track's (even odds): classification-aided
association (Bar-Shalom, Kirubarajan & Gokberk 2005). Two targets closer than the position
noise and of different classes are told apart by what the ATR says they are; the gate is
on position alone.
"""

from __future__ import annotations

import numpy as np

FORBIDDEN = 1e12  # the cost of a pair outside the gate (never chosen over a new track)


def mahalanobis2(d: np.ndarray, S: np.ndarray) -> np.ndarray:
    """d_k^T S_k^-1 d_k for stacked 2-vectors d (..., 2) and 2x2 covariances S (..., 2, 2)."""
    a, b, c = S[..., 0, 0], S[..., 0, 1], S[..., 1, 1]
    det = a * c - b * b
    return (c * d[..., 0] ** 2 - 2 * b * d[..., 0] * d[..., 1] + a * d[..., 1] ** 2) / det


def class_cost(reported: np.ndarray, p_adversarial: np.ndarray,
               p_correct: float) -> np.ndarray:
    """-2 ln (P(report k | track i's class belief) / P(report k | even odds)), (n, m), for
    reports (n,) (True: adversarial) right with p_correct and beliefs (m,): a report
    agreeing with a decided track costs less than nothing (down to -2 ln(2 p_correct)),
    one against it more."""
    p = np.asarray(p_adversarial, float)[None, :]
    adv = np.asarray(reported, bool)[:, None]
    like = np.where(adv, p * p_correct + (1 - p) * (1 - p_correct),
                    p * (1 - p_correct) + (1 - p) * p_correct)
    return -2.0 * np.log(2.0 * np.maximum(like, 1e-300))


def assign(zs: np.ndarray, xs: np.ndarray, Ps: np.ndarray, R: np.ndarray,
           gate: float, extra: np.ndarray | None = None) -> dict[int, int]:
    """GNN: {detection k: track i} for detections zs (n, 2) against track estimates xs
    (m, 2) with covariances Ps (m, 2, 2), innovation covariance S = P_i + R, a pair only
    if its squared Mahalanobis distance is within `gate`; `extra` (n, m) is added to the
    cost of the pairs in the gate (class_cost)."""
    from scipy.optimize import linear_sum_assignment  # all of scipy.optimize (~0.3 s)

    n, m = len(zs), len(xs)
    if n == 0 or m == 0:
        return {}
    d = zs[:, None, :] - xs[None, :, :]
    m2 = mahalanobis2(d, Ps[None, :, :, :] + R)
    cost = np.full((n, m + n), FORBIDDEN)
    pair = m2 if extra is None else m2 + extra
    cost[:, :m] = np.where(m2 <= gate, pair, FORBIDDEN)
    cost[np.arange(n), m + np.arange(n)] = gate  # its own new track
    rows, cols = linear_sum_assignment(cost)
    return {int(k): int(i) for k, i in zip(rows, cols, strict=True)
            if i < m and cost[k, i] < FORBIDDEN}


def same_target(x1: np.ndarray, P1: np.ndarray, x2: np.ndarray, P2: np.ndarray,
                gate: float) -> bool:
    """Whether two tracks' estimates are statistically one target: the squared
    Mahalanobis distance of their difference under P1 + P2 (independent estimates of one
    point) within `gate` (Bar-Shalom & Li, track-to-track association)."""
    d = np.asarray(x1, float) - np.asarray(x2, float)
    return float(mahalanobis2(d, np.asarray(P1) + np.asarray(P2))) <= gate
