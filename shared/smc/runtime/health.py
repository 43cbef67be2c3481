"""What a service turned away, counted and said (DESIGN.md, "Trust"): every message a
plausibility gate (smc.gates) or the decoder rejects is counted per kind, reason and key,
logged once per kind and reason, and reported on the bus as `Health` when the counts change
(at most once per HEALTH_PERIOD of mission time), so the station and the log show it."""

from __future__ import annotations

import logging
from collections import Counter

from smc.messages import Health

HEALTH_PERIOD = 1.0  # s of mission time between two Health reports at most


class Rejections:
    """Counts of rejected messages: by (kind, reason, key)."""

    def __init__(self, log: logging.Logger) -> None:
        self.log = log
        self.counts: Counter[tuple[str, str, str]] = Counter()
        self._said: set[tuple[str, str]] = set()

    def __call__(self, kind: str, key: str, reason: str) -> None:
        self.counts[(kind, reason, key)] += 1
        if (kind, reason) not in self._said:
            self._said.add((kind, reason))
            self.log.warning("rejected a %s on %s: %s (further ones are only counted)",
                             kind, key, reason)

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def by_reason(self) -> dict[str, int]:
        out: Counter[str] = Counter()
        for (kind, reason, _), n in self.counts.items():
            out[f"{kind}: {reason}"] += n
        return dict(sorted(out.items()))

    def by_key(self) -> dict[str, int]:
        out: Counter[str] = Counter()
        for (_, _, key), n in self.counts.items():
            out[key] += n
        return dict(out.most_common(64))


class HealthReporter:
    """Publishes a service's Health when its counts (turned away, or superseded in an
    inbox) changed since the last report and HEALTH_PERIOD has passed; services call it
    from a timer they already have."""

    def __init__(self, ctx, role: str) -> None:
        self.ctx, self.role = ctx, role
        self._last_t: float | None = None
        self._last: tuple = ()

    def counts(self) -> dict[str, int]:
        decoded = {f"{kind}: not a valid message": n
                   for kind, n in self.ctx.bus.codec.rejected.items()}
        dropped = {f"{kind}: dropped, queue full": n
                   for kind, n in getattr(self.ctx.bus, "overflow", {}).items()}
        return {**decoded, **dropped, **self.ctx.rejections.by_reason()}

    def __call__(self) -> None:
        bus = self.ctx.bus
        if not (self.ctx.rejections.counts or bus.codec.rejected
                or getattr(bus, "overflow", None)):
            return  # the common case, called every tick: nothing was ever turned away
        counts = self.counts()
        superseded = dict(getattr(self.ctx.bus, "superseded", {}))
        # a change of either is news: a forged command a real one replaced in its inbox
        # is superseded, with nothing turned away after it
        state = (tuple(counts.items()), tuple(sorted(superseded.items())))
        now = self.ctx.clock.now()
        if not counts or state == self._last:
            return
        if self._last_t is not None and now - self._last_t < HEALTH_PERIOD:
            return
        self._last, self._last_t = state, now
        self.ctx.bus.publish(self.ctx.keys.health(self.role, self.ctx.ident), Health(
            role=self.role, ident=self.ctx.ident, t=now, rejected=counts,
            keys=self.ctx.rejections.by_key(), superseded=superseded))
