"""The CBF-QP of the safety filter (smc.safety): the input closest to SMC's that meets
every barrier row, each row softened by a heavily weighted slack.

The QP of a team size is built once with cvxpy parameters (DPP), so a solve only maps new
parameter values; it is solved for the change from a reference input (the backup).
"""

from __future__ import annotations

import logging
import time
import warnings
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
HOLD_MARGIN = 0.2  # the QP asks this much more of each row (length/s), so its input stays
#                    safe for the next steps as the geometry moves; never more than h' >= 0
#                    near a barrier's edge, which the backup gives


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
        self.problems: dict[int, tuple] = {}  # team size -> (cvxpy problem, its parameters)
        self.stats = FilterStats()

    def solve(self, A: np.ndarray, b: np.ndarray, u_nom: np.ndarray, lo: np.ndarray,
              hi: np.ndarray, u_backup: np.ndarray | None = None) -> np.ndarray:
        """The input closest to u_nom (weighted) within [lo, hi] meeting A u >= b, rows
        softened by a heavily weighted slack so a crowded step still gets an answer; if
        the solver fails, u_backup (the backup manoeuvre, `Barriers.backup`), else u_nom
        clipped.

        A: (R, N, 2), b: (R,), u_nom, lo, hi: (N, 2). Returns u (N, 2)."""
        N = u_nom.shape[0]
        prob, par = self.problem(N)
        i1, i2, _ = self._layout(N)
        R = len(b)
        dt = 0.0  # the solver's time (none if it is not reached)
        ref = np.clip(u_nom if u_backup is None else u_backup, np.minimum(lo, hi), hi)
        try:
            C = np.concatenate([A[np.arange(R), i1], A[np.arange(R), i2]], axis=1)
            C[i1 == i2, 2:] = 0.0  # a one-vehicle row
            # solved for the change from a reference input (the backup), whose rows are
            # well scaled where the absolute ones are not (DUBINS2's speed moves the circles
            # fast)
            room = np.einsum("rnb,nb->r", A, ref) - b  # how far the reference meets each row
            # ask HOLD_MARGIN more, so the input stays safe for the next steps, but never
            # more than the backup gives (it meets every row of a safe state)
            extra = HOLD_MARGIN if u_backup is None else np.clip(room, 0.0, HOLD_MARGIN)
            par["C"].value = C  # cvxpy refuses NaN or inf here: a failure, below
            par["b"].value = extra - room
            par["u_nom"].value = (u_nom - ref).ravel()
            par["lo"].value = (np.minimum(lo, hi) - ref).ravel()
            par["hi"].value = (hi - ref).ravel()
            with warnings.catch_warnings():  # an inaccurate answer is checked like any other
                warnings.simplefilter("ignore", UserWarning)
                t0 = time.perf_counter()
                prob.solve(solver="CLARABEL")
                dt = time.perf_counter() - t0
            ok = prob.status in ("optimal", "optimal_inaccurate") and \
                np.isfinite(par["u"].value).all()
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
        slack = float(par["slack"].value.max()) if len(b) else 0.0
        if slack > 1e-6:
            st.slack_steps += 1
            st.max_slack = max(st.max_slack, slack)
        return np.clip(ref + par["u"].value.reshape(N, 2), lo, hi)

    def warm_up(self, n: int) -> None:
        """Compile the QP of a team of n now (the first solve of a size canonicalises it)."""
        if self.barriers.n_rows(n) == 0:
            return
        R = self.barriers.n_rows(n)
        u = np.ones((n, 2))
        self.solve(np.zeros((R, n, 2)), np.full(R, -1.0), u, u - 1, u + 1)
        self.stats = FilterStats()

    def problem(self, n: int):
        """The QP of a team of n, built once (DPP): each barrier row is four coefficients
        (the inputs of its two vehicles) times those inputs, so a solve maps few values."""
        if n not in self.problems:
            import cvxpy as cp

            i1, i2, slack_w = self._layout(n)
            R = len(i1)
            u = cp.Variable(2 * n)
            slack = cp.Variable(R, nonneg=True)
            par = {"C": cp.Parameter((R, 4)), "b": cp.Parameter(R),
                   "u_nom": cp.Parameter(2 * n), "lo": cp.Parameter(2 * n),
                   "hi": cp.Parameter(2 * n)}
            U = cp.vstack([u[2 * i1], u[2 * i1 + 1], u[2 * i2], u[2 * i2 + 1]]).T  # (R, 4)
            lhs = cp.sum(cp.multiply(par["C"], U), axis=1)
            w = np.tile(self.weights, n)
            cost = cp.sum_squares(cp.multiply(w, u - par["u_nom"])) + slack_w @ slack
            prob = cp.Problem(cp.Minimize(cost), [lhs + slack >= par["b"],
                                                  u >= par["lo"], u <= par["hi"]])
            assert prob.is_dcp(dpp=True)
            par["u"], par["slack"] = u, slack
            self.problems[n] = (prob, par)
        return self.problems[n]

    def _layout(self, n: int):
        """Vehicles of each row (i1, i2) and its slack weight, in `Barriers.rows` order."""
        blocks = self.barriers.row_blocks(n)
        i1 = np.concatenate([a for _, a, _ in blocks])
        i2 = np.concatenate([b for _, _, b in blocks])
        w = np.concatenate([np.full(len(a), SLACK_WEIGHT[kind]) for kind, a, _ in blocks])
        return i1, i2, w
