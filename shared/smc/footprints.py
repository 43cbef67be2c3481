"""Where a target can be, given what the ATR saw of it and from where (sec. II.C; sec. IV,
"ATR algorithm abstraction").

The ATR reports a target only when it is inside the footprint (a disk of radius R about
the look's centre c_i), at z_i ~ N(x, Q_s); a false alarm is anywhere in the footprint,
whatever x is. A detection a track took is the target's with probability 1 - q_i, a
false alarm's with q_i, so with a flat prior the target's posterior is

    p(x) ∝ prod_i [(1 - q_i) N(z_i; x, Q_s) 1(|x - c_i| <= R) + q_i / (pi R^2)]

on the union of the footprints (one of the detections at least was the target's). Its
mean and covariance, on a grid about the least-squares (RLS) estimate, are the track's
estimate. Against RLS alone it uses where the camera was (a target seen near the edge of
the footprint is there, not at the centre), and against RLS with the footprint as a
Gaussian measurement of its own centre it is unbiased and, where the detections disagree
(a false alarm taken, two targets close), no more certain than they are.
"""

from __future__ import annotations

import math

import numpy as np

CELLS = 40  # grid cells per axis
SIGMAS = 3.0  # the grid spans the RLS estimate this many standard deviations, and R


def log_likelihood(X: np.ndarray, Y: np.ndarray, seen: np.ndarray, Q: np.ndarray,
                   q: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """ln prod_i [(1 - q_i) N(z_i; x, Q_s) 1(|x - c_i| <= R_i) + q_i / (pi R_i^2)] at the
    points (X, Y) (any shape), and whether some footprint covers each point (a target is
    where one of the footprints saw it: some detection was its own)."""
    seen = np.asarray(seen, float).reshape(-1, 5)
    zx, zy, cx, cy, radius = seen.T
    X, Y = np.asarray(X, float)[..., None], np.asarray(Y, float)[..., None]
    info = np.linalg.inv(Q)
    dx, dy = X - zx, Y - zy
    m2 = info[0, 0] * dx * dx + 2 * info[0, 1] * dx * dy + info[1, 1] * dy * dy
    norm = 1.0 / (2 * math.pi * math.sqrt(np.linalg.det(Q)))
    inside = (X - cx) ** 2 + (Y - cy) ** 2 <= radius * radius
    q = np.broadcast_to(np.asarray(q, float), zx.shape)
    like = np.where(inside, (1 - q) * norm * np.exp(-0.5 * m2), 0.0) + \
        q / (math.pi * radius * radius)  # a false alarm: uniform in its footprint
    return np.log(like).sum(axis=-1), inside.any(axis=-1)


def posterior_moments(x_rls: np.ndarray, P_rls: np.ndarray, seen: np.ndarray,
                      Q: np.ndarray, q: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """(mean, covariance) of the posterior above; `seen` (n, 5): each detection's z_i,
    its footprint's centre c_i and radius R_i; q: each detection's false-alarm
    probability. The grid spans the RLS estimate (x_rls, P_rls) 3 sigma and R each way."""
    seen = np.asarray(seen, float).reshape(-1, 5)
    x_rls = np.asarray(x_rls, float)
    radius = seen[:, 4]
    half = SIGMAS * np.sqrt(np.diag(np.asarray(P_rls, float))) + radius.max()
    step = 2 * half / CELLS
    gx = x_rls[0] - half[0] + step[0] * (np.arange(CELLS) + 0.5)
    gy = x_rls[1] - half[1] + step[1] * (np.arange(CELLS) + 0.5)
    X, Y = np.meshgrid(gx, gy, indexing="ij")
    logw, support = log_likelihood(X, Y, seen, Q, q)
    if support.any():
        logw = np.where(support, logw, -np.inf)
    w = np.exp(logw - logw.max())
    w /= w.sum()
    mean = np.array([(w * X).sum(), (w * Y).sum()])
    ex, ey = X - mean[0], Y - mean[1]
    cell = np.diag(step * step) / 12.0  # a cell's own spread: never a zero covariance
    cov = np.array([[(w * ex * ex).sum(), (w * ex * ey).sum()],
                    [(w * ex * ey).sum(), (w * ey * ey).sum()]]) + cell
    return mean, cov
