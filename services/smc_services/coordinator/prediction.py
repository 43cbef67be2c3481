"""Where a vehicle is now, from its last state report and the trajectory it was commanded.

A report is already `lag` old when the coordinator plans (network delay, jitter, a lost
report). The vehicle tracks its command closely (sec. III.B), so its displacement since
the report is the command's displacement over the same time; straight-line dead reckoning
is only the fallback, for a vehicle off its command or past its end.
"""

from __future__ import annotations

import math

import numpy as np

from smc.dynamics import wrap
from smc.messages import TrajectoryCommand, VehicleState


def predict(st: VehicleState, cmd: TrajectoryCommand | None, now: float,
            tolerance: float) -> tuple[float, float, float, float, float]:
    """(x, y, heading, speed, turn rate) of the vehicle at `now`.

    Along `cmd` if it spans [st.t, now] and the report is within `tolerance` of it at
    st.t (the vehicle is flying it), else straight ahead at the reported speed."""
    return tuple(float(a[0]) for a in predict_team([st], [cmd], now, tolerance))


def predict_team(sts: list[VehicleState], cmds: list[TrajectoryCommand | None], now: float,
                 tolerance: float) -> tuple[np.ndarray, ...]:
    """predict() for each vehicle of a team, as arrays (x, y, heading, speed, turn rate):
    the commands interpolated all at once, with np.interp's arithmetic."""
    out = np.array([(s.x, s.y, s.heading, s.speed, s.turn_rate) for s in sts],
                   dtype=float).reshape(len(sts), 5)
    straight = np.array([now > s.t for s in sts], dtype=bool)  # unless along its command
    along = [j for j, (s, c) in enumerate(zip(sts, cmds, strict=True))
             if now > s.t and c is not None and len(c.t) >= 2 and c.t[0] <= s.t
             and now <= c.t[-1]]
    if along:
        rows = [cmds[j] for j in along]
        t = _padded([c.t for c in rows], math.inf)
        then = _interpolation(t, np.array([sts[j].t for j in along]))  # at the reports
        at_now = _interpolation(t, np.full(len(along), now))
        x, y = _padded([c.x for c in rows]), _padded([c.y for c in rows])
        x0, x1, y0, y1 = then(x), at_now(x), then(y), at_now(y)
        unwrapped = np.unwrap(_padded([c.heading for c in rows]), axis=1)
        h0, h1 = then(unwrapped), at_now(unwrapped)
        p = out[along]
        on = np.array([math.hypot(a, b) <= tolerance  # the vehicle is flying its command
                       for a, b in zip((p[:, 0] - x0).tolist(), (p[:, 1] - y0).tolist(),
                                       strict=True)], dtype=bool)
        moved = np.column_stack((p[:, 0] + x1 - x0, p[:, 1] + y1 - y0,
                                 wrap(p[:, 2] + h1 - h0),
                                 at_now(_padded([c.speed for c in rows])),
                                 at_now(_padded([c.turn_rate for c in rows]))))
        along = np.asarray(along)
        out[along[on]] = moved[on]
        straight[along[on]] = False
    for j in np.flatnonzero(straight).tolist():  # straight ahead at the reported speed
        s = sts[j]
        lag = now - s.t
        out[j, 0] = s.x + s.speed * math.cos(s.heading) * lag
        out[j, 1] = s.y + s.speed * math.sin(s.heading) * lag
    return tuple(out.T.copy())


def _padded(rows: list[list[float]], fill: float | None = None) -> np.ndarray:
    """Rows of samples as one array, the shorter ones padded with `fill` (default: their
    last sample, which unwrap and interpolation leave alone)."""
    n = max(map(len, rows))
    if all(len(r) == n for r in rows):
        return np.array(rows, dtype=float)
    return np.array([r + [r[-1] if fill is None else fill] * (n - len(r)) for r in rows],
                    dtype=float)


def _interpolation(xp: np.ndarray, x: np.ndarray):
    """fp -> np.interp(x[r], xp[r], fp[r]) for each row r, x[r] within xp[r]'s span (xp
    padded with inf): the knots found once for every fp; np.interp's arithmetic, a knot's
    own value at a knot."""
    r = np.arange(len(x))
    last = np.isfinite(xp).sum(axis=1) - 1
    j = np.minimum((xp <= x[:, None]).sum(axis=1) - 1, last - 1)  # xp[j] <= x <= xp[j+1]
    x0, x1 = xp[r, j], xp[r, j + 1]
    on0, on1 = x == x0, x == x1

    def at(fp: np.ndarray) -> np.ndarray:
        f0, f1 = fp[r, j], fp[r, j + 1]
        return np.where(on0, f0, np.where(on1, f1, (f1 - f0) / (x1 - x0) * (x - x0) + f0))

    return at
