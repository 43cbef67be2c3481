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
import itertools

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
        chains = []
        for i, waiting in self._waiting.items():
            k = bisect.bisect_right(waiting, (now - self.window, np.inf, np.inf))
            if k:
                chains.append(self._chain(i, waiting[:k]))
                self._last[i] = waiting[k - 1]
                del waiting[:k]
        return self._samples(chains)

    def provisional(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The samples of the reports still waiting, in time order as known now."""
        return self._samples([self._chain(i, w) for i, w in self._waiting.items()])

    def drop(self, vehicle: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A vehicle gone: its waiting reports as samples now, and its buffers cleared."""
        out = self._samples([self._chain(vehicle, self._waiting.pop(vehicle, []))])
        self._last.pop(vehicle, None)
        return out

    def _chain(self, vehicle: int, reports: list[Report]) -> list[Report]:
        """A vehicle's consecutive reports, from the last one counted."""
        last = self._last.get(vehicle)
        return [last, *reports] if last is not None else reports

    def _samples(self, chains: list[list[Report]]) -> tuple[np.ndarray, np.ndarray,
                                                             np.ndarray]:
        """Samples (x, y, dt) from chains of reports, one array for all of them: each
        report stands until the next of its chain (at most max_gap); a chain's last one
        waits for its next."""
        rows = np.array(list(itertools.chain.from_iterable(chains)), dtype=float)
        if len(rows) == 0:
            e = np.empty(0)
            return e, e, e
        starts = np.ones(len(rows), dtype=bool)  # every report but a chain's last
        starts[np.cumsum([len(c) for c in chains]) - 1] = False
        dt = np.minimum(np.diff(rows[:, 0]), self.max_gap)[starts[:-1]]
        return rows[starts, 1], rows[starts, 2], dt
