"""Which tracks are no target of their own: a track between two targets that took some
detections of each (early, while its covariance still reached both), a *phantom*.

Its detections are explained better by the tracks of those targets than by itself. The
log-likelihood ratio of "another track's target, or a false alarm, gave detection k"
against "the track's own target did", over its detections (z_k, seen from a footprint of
radius R_k),

    Lambda = sum_k ln [(max_j p_d(j) N(z_k; x_j, Q_s + P_j) + p_fa / (pi R_k^2))
                       / (p_d N(z_k; x, Q_s + P) + p_fa / (pi R_k^2))],

j over the other tracks that took no detection of look k (a target gives one a look).
It leaves out whether each footprint covered the target (the track took the detection
because its footprint covered it), and favours the track (its estimate is fitted to these
very detections): a track it calls a phantom is one, and a real target, even one closer
to another than the ATR's noise, fits its own detections better than any neighbour does.
"""

from __future__ import annotations

import math

import numpy as np

from smc.association import mahalanobis2


class Explanations:
    """For each of a set of tracks, how well each track explains each of its detections:
    built once per look, then Lambda of any track against any subset (`llr`)."""

    def __init__(self, seen: list[np.ndarray], xs: np.ndarray, Ps: np.ndarray,
                 p_ds: np.ndarray, Q: np.ndarray, p_fa: float):
        """seen[i] (n_i, 5): track i's detections z_x, z_y, c_x, c_y, R; xs (m, 2), Ps
        (m, 2, 2), p_ds (m,): the tracks' estimates and detection probabilities."""
        ids: dict[tuple, int] = {}  # a look, by its footprint (c_x, c_y, R)
        looks = [np.array([ids.setdefault(tuple(r[2:]), len(ids)) for r in s.tolist()],
                          dtype=np.intp) for s in seen]
        took = np.zeros((len(ids), len(seen)), dtype=bool)  # look x track
        for i, k in enumerate(looks):
            took[k, i] = True
        self._own, self._alt, self._fa = [], [], []
        for i, s in enumerate(seen):
            d = np.asarray(p_ds, float)[None, :] * density(s[:, :2], xs, Ps, Q)
            self._own.append(d[:, i])
            self._alt.append(np.where(took[looks[i]], 0.0, d))  # itself included: it took
            self._fa.append(p_fa / (math.pi * s[:, 4] ** 2))

    def llr(self, i: int, among: np.ndarray) -> float:
        """Lambda of track i against the tracks marked in `among` (m,) bool."""
        best = np.where(among[None, :], self._alt[i], 0.0).max(axis=1, initial=0.0)
        fa = self._fa[i]
        return float(np.sum(np.log(best + fa) - np.log(self._own[i] + fa)))


def density(z: np.ndarray, xs: np.ndarray, Ps: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """N(z_k; x_j, Q + P_j), (n, m)."""
    S = np.asarray(Ps, float) + Q  # (m, 2, 2)
    det = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] ** 2
    m2 = mahalanobis2(np.asarray(z, float)[:, None, :] - np.asarray(xs, float)[None], S[None])
    return np.exp(-0.5 * m2) / (2 * math.pi * np.sqrt(det))[None, :]
