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
    lag = now - st.t
    if lag <= 0:
        return st.x, st.y, st.heading, st.speed, st.turn_rate
    if cmd is not None and len(cmd.t) >= 2 and cmd.t[0] <= st.t and now <= cmd.t[-1]:
        t = np.asarray(cmd.t)
        (x0, x1), (y0, y1) = np.interp([st.t, now], t, cmd.x), np.interp([st.t, now], t, cmd.y)
        if math.hypot(st.x - x0, st.y - y0) <= tolerance:
            h0, h1 = np.interp([st.t, now], t, np.unwrap(cmd.heading))
            heading = wrap(st.heading + h1 - h0)
            return (st.x + x1 - x0, st.y + y1 - y0, heading,
                    float(np.interp(now, t, cmd.speed)), float(np.interp(now, t, cmd.turn_rate)))
    return (st.x + st.speed * math.cos(st.heading) * lag,
            st.y + st.speed * math.sin(st.heading) * lag, st.heading, st.speed, st.turn_rate)
