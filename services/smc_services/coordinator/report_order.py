"""State reports put back in time order before they count as coverage (eq. 1, 8-9).

Each report of a vehicle stands for the time until its next one (at most `max_gap`: a
longer silence is not counted where the vehicle was last seen). Over a network that
delays and reorders, counting a report when it arrives loses the ones that come after a
newer one; here they wait `window` seconds, are sorted, and only then become coverage.
What is still waiting is given to the planner as provisional samples, so the planner sees
the same coverage as if nothing had been late.
"""

from __future__ import annotations

import bisect

import numpy as np

Report = tuple[float, float, float]  # (t, x, y)


class ReportOrder:
    """Per-vehicle buffers of state reports in time order."""

    def __init__(self, window: float, max_gap: float):
        self.window = float(window)
        self.max_gap = float(max_gap)
        self._last: dict[int, Report] = {}  # the last report counted: the next sample's start
        self._waiting: dict[int, list[Report]] = {}
        self.too_late = 0  # reports older than one already counted: dropped
        self.duplicates = 0

    def add(self, vehicle: int, t: float, x: float, y: float) -> bool:
        """Take a report (any order); False if it is a duplicate or too late to count."""
        last = self._last.get(vehicle)
        if last is not None and t <= last[0]:
            self.too_late += 1
            return False
        waiting = self._waiting.setdefault(vehicle, [])
        k = bisect.bisect_left(waiting, (t,))
        if k < len(waiting) and waiting[k][0] == t:
            self.duplicates += 1
            return False
        waiting.insert(k, (t, x, y))
        return True

    def take(self, now: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The samples (x, y, dt) of every report at least `window` old: coverage now."""
        out = []
        for i, waiting in self._waiting.items():
            k = bisect.bisect_right(waiting, (now - self.window, np.inf, np.inf))
            if k:
                out += self._chain(i, waiting[:k])
                self._last[i] = waiting[k - 1]
                del waiting[:k]
        return _arrays(out)

    def provisional(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The samples of the reports still waiting, in time order as known now."""
        out = []
        for i, waiting in self._waiting.items():
            out += self._chain(i, waiting)
        return _arrays(out)

    def drop(self, vehicle: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A vehicle gone: its waiting reports as samples now, and its buffers cleared."""
        out = self._chain(vehicle, self._waiting.pop(vehicle, []))
        self._last.pop(vehicle, None)
        return _arrays(out)

    def _chain(self, vehicle: int, reports: list[Report]) -> list[tuple[float, float, float]]:
        """Samples from consecutive reports: each stands until the next (capped)."""
        last = self._last.get(vehicle)
        seq = ([last] if last is not None else []) + reports
        return [(a[1], a[2], min(b[0] - a[0], self.max_gap))
                for a, b in zip(seq[:-1], seq[1:], strict=True)]


def _arrays(samples) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if not samples:
        e = np.empty(0)
        return e, e, e
    x, y, dt = np.array(samples, dtype=float).T
    return x, y, dt
