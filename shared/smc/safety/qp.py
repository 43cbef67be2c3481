"""The CBF-QP of the safety filter (smc.safety): the input closest to SMC's that meets
every barrier row, solved with DAQP (a dual active-set solver for small dense QPs).

It is solved for the change from a reference input (the backup), whose rows are well
scaled, in up to three tries: every row with what the second asks and at least INTERIOR
of room (an input strictly inside the set, where one exists); else every row with
HOLD_MARGIN of room but never more than the backup gives (inside the safe set the backup
meets every row, so this always has an answer there);
only a state already outside the set (a gust, a late report, a launch too close) gets the
soft QP, every row softened by a heavily weighted slack, so that it still gets the best
input, not none.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from smc.safety.barriers import Barriers
from smc.vehicles import Model

log = logging.getLogger("smc.safety")

# Cost of a unit (length/s) of barrier violation, against ~1 for the whole command: only a
# state already outside the safe set needs slack (the backup answers every row otherwise);
# then vehicles and no-fly zones come before the geofence.
SLACK_WEIGHT = {"pair": 1e5, "no_fly": 1e5, "fence": 1e4}
SLACK_CURVATURE = 1e-3  # a slack's quadratic cost, which DAQP needs (H positive definite):
#                         at a slack of 1 length/s it is 1e-8 of its linear cost
HOLD_MARGIN = 0.2  # the QP asks this much more of each row (length/s), so its input stays
#                    safe for the next steps as the geometry moves; never more than h' >= 0
#                    near a barrier's edge, which the backup gives
INTERIOR = 0.05  # first asked of every row at least (length/s): an input strictly inside
#                  the set where there is one, so that tracking error does not put the
#                  next plan's start outside it (an exact answer on the edge, h' = 0, left
#                  no room: docs/results.md)
OPTIMAL, INFEASIBLE = 1, -1  # DAQP's exit flags


@dataclass
class FilterStats:
    """What the filter did: steps looked at, QPs solved, steps where even the QP had to
    break a barrier (slack > 0), and the time spent."""

    steps: int = 0
    solves: int = 0
    slack_steps: int = 0
    max_slack: float = 0.0
    failures: int = 0
    plans: int = 0
    filtered_plans: int = 0
    solve_times: deque = field(default_factory=lambda: deque(maxlen=10000))  # latest, in s


class BarrierQP:
    """The QP over the inputs of the N vehicles of `barriers`: (v, omega) for the Dubins
    models, the velocity (u_x, u_y) for the point mass, each weighted by its range."""

    def __init__(self, barriers: Barriers):
        self.barriers = barriers
        lim = barriers.limits
        if barriers.model == Model.POINT:
            self.weights = np.array([1.0, 1.0]) / lim.v_max
        else:
            self.weights = np.array([1.0 / (lim.v_max - lim.v_min),
                                     1.0 / (lim.w_max - lim.w_min)])
        self._slack_w: dict[int, np.ndarray] = {}  # team size -> each row's slack weight
        self._costs: dict[int, tuple] = {}  # team size -> (H, w^2)
        self.stats = FilterStats()

    def solve(self, A: np.ndarray, b: np.ndarray, u_nom: np.ndarray, lo: np.ndarray,
              hi: np.ndarray, u_backup: np.ndarray | None = None) -> np.ndarray:
        """The input closest to u_nom (weighted) within [lo, hi] meeting A u >= b, rows
        softened by a heavily weighted slack where no input meets them all; if the solver
        fails, u_backup (the backup manoeuvre, `Barriers.backup`), else u_nom clipped.

        A: (R, N, 2), b: (R,), u_nom, lo, hi: (N, 2). Returns u (N, 2)."""
        N = u_nom.shape[0]
        R = len(b)
        dt = 0.0  # the solver's time (none if it is not reached)
        slack = 0.0
        ref = np.clip(u_nom if u_backup is None else u_backup, np.minimum(lo, hi), hi)
        try:
            import daqp

            C = A.reshape(R, 2 * N)
            room = C @ ref.ravel() - b  # how far the reference meets each row
            # ask HOLD_MARGIN more, so the input stays safe for the next steps, but never
            # more than the backup gives (it meets every row of a safe state)
            extra = HOLD_MARGIN if u_backup is None else np.clip(room, 0.0, HOLD_MARGIN)
            H, w2 = self._cost(N)
            f = -2.0 * w2 * (u_nom - ref).ravel()
            upper = np.concatenate([(hi - ref).ravel(), np.full(R, np.inf)])
            lower = np.concatenate([(np.minimum(lo, hi) - ref).ravel(), extra - room])
            if not (np.isfinite(C).all() and np.isfinite(f).all()
                    and np.isfinite(lower).all() and np.isfinite(upper[:2 * N]).all()):
                raise ValueError("a barrier row, bound or command is not finite")
            t0 = time.perf_counter()
            x, flag = None, INFEASIBLE
            if u_backup is not None:  # first: at least INTERIOR of room on every row, if
                inner = lower.copy()  # any input gives it (never less than asked below)
                inner[2 * N:] = np.maximum(INTERIOR, extra) - room
                x, _, flag, _ = daqp.solve(H, f, C, upper, inner)
            if flag != OPTIMAL:  # C delta >= extra - room, which the backup (delta = 0) meets
                x, _, flag, _ = daqp.solve(H, f, C, upper, lower)
            if flag == INFEASIBLE:  # outside the safe set: the soft QP, slack s >= 0
                x, slack = self._soft(N, C, H, f, upper, lower)
            elif flag != OPTIMAL:  # an iteration limit, cycling: not an answer
                raise RuntimeError(f"DAQP exit flag {flag}")
            dt = time.perf_counter() - t0
            ok = x is not None and np.isfinite(x).all()
        except Exception as e:  # a solver failure must not stop the planner
            ok = False
            if self.stats.failures == 0:
                log.warning("safety QP failed (%s); flying the backup manoeuvre", e)
        st = self.stats
        st.solves += 1
        st.solve_times.append(dt)
        if not ok:
            st.failures += 1
            fallback = u_nom if u_backup is None else u_backup
            return np.clip(fallback, lo, hi)
        if slack > 1e-6:
            st.slack_steps += 1
            st.max_slack = max(st.max_slack, slack)
        return np.clip(ref + x[:2 * N].reshape(N, 2), lo, hi)

    def _soft(self, N, C, H, f, upper, lower):
        """min the cost + sum_r W_r s_r over (delta, s), C delta + s >= need, s >= 0:
        (delta, largest slack), or (None, 0) if even that fails."""
        import daqp

        R = C.shape[0]
        Hs = np.zeros((2 * N + R, 2 * N + R))
        Hs[:2 * N, :2 * N] = H
        Hs[2 * N:, 2 * N:] = np.diag(np.full(R, SLACK_CURVATURE))
        Cs = np.concatenate([C, np.eye(R)], axis=1)
        x, _, flag, _ = daqp.solve(
            Hs, np.concatenate([f, self.slack_weights(N)]), Cs,
            np.concatenate([upper[:2 * N], np.full(R, np.inf), upper[2 * N:]]),
            np.concatenate([lower[:2 * N], np.zeros(R), lower[2 * N:]]))
        if flag != OPTIMAL:
            return None, 0.0
        return x[:2 * N], float(x[2 * N:].max(initial=0.0))

    def _cost(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The QP's Hessian H = 2 diag(w^2) over the inputs of n vehicles, and w^2."""
        if n not in self._costs:
            w2 = np.tile(self.weights ** 2, n)
            self._costs[n] = (np.diag(2.0 * w2), w2)
        return self._costs[n]

    def slack_weights(self, n: int) -> np.ndarray:
        """Each row's slack weight (SLACK_WEIGHT of its kind), in `Barriers.rows` order."""
        if n not in self._slack_w:
            self._slack_w[n] = np.concatenate(
                [np.full(len(a), SLACK_WEIGHT[kind]) for kind, a, _ in
                 self.barriers.row_blocks(n)] or [np.zeros(0)])
        return self._slack_w[n]

    def warm_up(self, n: int) -> None:
        """Load the solver now (its first call), not on the first crowded step."""
        R = self.barriers.n_rows(n)
        if R == 0:
            return
        u = np.ones((n, 2))
        self.solve(np.zeros((R, n, 2)), np.full(R, -1.0), u, u - 1, u + 1)
        self.stats = FilterStats()
