"""In-process transport: a seeded discrete-event simulation that runs every service's real
code in one process, with configurable message delay, jitter and loss.

Events (timer firings, message deliveries) are ordered by (mission time, sequence number),
so a run is a pure function of its seed: a failing seed is a bug report anyone can replay.
Delay, jitter and loss apply to every key but the sim-only ones (`smc/<m>/sim/...`, the true
pose a vehicle's own camera sees): those model the physical world, not a radio link.
"""

from __future__ import annotations

import heapq
import itertools
import math
import time
from collections import deque
from collections.abc import Callable

import numpy as np

from smc.messages import Codec
from smc.runtime.bus import AliveHandler, Answer, Bus, Clock, Handler, Timer, key_matches


class Simulation:
    """The event queue, the simulated network, and the mission clock shared by all nodes."""

    def __init__(self, seed: int = 0, *, delay: float = 0.0, jitter: float = 0.0,
                 loss: float = 0.0):
        if delay < 0 or jitter < 0 or not 0 <= loss < 1:
            raise ValueError("delay, jitter >= 0 and 0 <= loss < 1 expected")
        self.t = 0.0
        self.delay, self.jitter, self.loss = delay, jitter, loss
        self._rng = np.random.default_rng([seed, 0x5e7])
        self._heap: list = []
        self._now: deque = deque()  # events due at the current time, in the order scheduled
        self._seq = itertools.count()
        self._sub_seq = itertools.count()
        # the subscriptions by key expression, those without wildcards apart, so that the
        # routes of a new key are found without matching it against every subscription
        # (a fleet has thousands); each in subscription order, the order of delivery
        self._exact: dict[str, list] = {}
        self._wild: dict[str, list] = {}
        self._route_cache: dict[str, list] = {}
        self._alive: dict[str, InProcBus] = {}
        self._watchers: list[tuple[str, AliveHandler, InProcBus]] = []
        self._queryables: list[tuple[str, Answer, InProcBus]] = []
        self.delivered = 0
        self.dropped = 0
        # paced (a live view of `smc sim`): mission time t runs at wall_start + t / speed
        self.wall_start: float | None = None
        self.speed = 1.0

    def pace(self, speed: float, wall_start: float | None = None) -> None:
        """Run no event before its wall time (mission time t at wall_start + t / speed):
        a simulation watched live. Unpaced (the default) it runs as fast as it can."""
        if not speed > 0:
            raise ValueError(f"speed: expected a positive factor, got {speed}")
        self.speed = speed
        self.wall_start = (time.time() - self.t / speed) if wall_start is None else wall_start

    # -- nodes -------------------------------------------------------------------------
    def node(self) -> tuple[InProcBus, SimClock]:
        """A bus and a clock for one service."""
        return InProcBus(self), SimClock(self)

    # -- scheduling --------------------------------------------------------------------
    def schedule(self, t: float, fn: Callable, *args) -> None:
        """Run fn(*args) at mission time t (now, after what is already due, if t has come)."""
        if t <= self.t:
            self._now.append((fn, args))
        else:
            heapq.heappush(self._heap, (t, next(self._seq), fn, args))

    def run_until(self, t_end: float) -> None:
        """Process every event up to and including mission time t_end: first whatever is
        due now (FIFO), then the next timed event."""
        heap, now = self._heap, self._now
        while True:
            if now:
                fn, args = now.popleft()
            elif heap and heap[0][0] <= t_end:
                if self.wall_start is not None:
                    _sleep_until(self.wall_start + heap[0][0] / self.speed)
                t, _, fn, args = heapq.heappop(heap)
                self.t = t
            else:
                break
            fn(*args)
        self.t = max(self.t, t_end)

    # -- network -----------------------------------------------------------------------
    def _publish(self, key: str, data: bytes) -> None:
        routes = self._route_cache.get(key)
        if routes is None:
            routes = self._route_cache[key] = self._routes(key)
        parts = key.split("/", 3)
        physical = len(parts) > 2 and parts[2] == "sim"  # smc/<m>/sim/...: the world itself
        decoded = [None]  # shared by the deliveries of these bytes (_deliver)
        for _, kind, handler, bus in routes:
            if physical:
                self.schedule(self.t, self._deliver, bus, key, data, kind, handler, decoded)
                continue
            if self.loss and self._rng.random() < self.loss:
                self.dropped += 1
                continue
            d = self.delay + (self._rng.uniform(0, self.jitter) if self.jitter else 0.0)
            self.schedule(self.t + d, self._deliver, bus, key, data, kind, handler, decoded)

    def _deliver(self, bus: InProcBus, key: str, data: bytes, kind: type, handler,
                 decoded: list | None = None) -> None:
        """Decode `data` as `kind` and hand it to the handler. The same bytes decode to the
        same immutable message for every subscriber of that kind (or of any): decoded once,
        in `decoded`, and shared. What fails is decoded (and counted) by each bus anew."""
        if bus.closed:
            return
        msg = decoded[0] if decoded else None
        if msg is None or not (kind is None or type(msg) is kind):
            msg = bus.codec.decode(data, kind, where=key)
            if msg is not None and decoded is not None:
                decoded[0] = msg
        if msg is not None:
            self.delivered += 1
            handler(key, msg)

    def _query(self, keyexpr: str, kind: type, handler: Handler, asker: InProcBus) -> None:
        """Each matching queryable answers after one network delay, its reply arrives after
        another (no loss: a query and its reply are retried by the transport)."""
        for key, answer, bus in list(self._queryables):
            if key_matches(keyexpr, key) and bus is not asker:
                self.schedule(self.t + self.delay, self._answer, bus, key, answer, kind,
                              handler, asker)

    def _answer(self, bus: InProcBus, key: str, answer: Answer, kind, handler,
                asker: InProcBus) -> None:
        if bus.closed:
            return
        msg = answer(key)
        if msg is not None:
            self.schedule(self.t + self.delay, self._deliver, asker, key,
                          bus.codec.encode(msg), kind, handler)

    def _routes(self, key: str) -> list:
        """The subscriptions a key matches, in the order they were made."""
        found = list(self._exact.get(key, ()))
        for pattern, entries in self._wild.items():
            if key_matches(pattern, key):
                found += entries
        found.sort(key=lambda e: e[0])
        return [entry for _, entry in found]

    def _subscribe(self, entry) -> None:
        keyexpr = entry[0]
        index = self._wild if "*" in keyexpr else self._exact
        index.setdefault(keyexpr, []).append((next(self._sub_seq), entry))
        for key, routes in self._route_cache.items():  # the newest subscription comes last
            if key == keyexpr or (index is self._wild and key_matches(keyexpr, key)):
                routes.append(entry)

    def _set_alive(self, key: str, bus: InProcBus, alive: bool) -> None:
        if alive:
            self._alive[key] = bus
        else:
            self._alive.pop(key, None)
        for pattern, handler, watcher in self._watchers:
            if key_matches(pattern, key):
                self.schedule(self.t + self.delay, self._notify, watcher, handler, key, alive)

    def _notify(self, watcher: InProcBus, handler, key: str, alive: bool) -> None:
        if not watcher.closed:
            handler(key, alive)

    def _close(self, bus: InProcBus) -> None:
        for index in (self._exact, self._wild):
            for keyexpr in list(index):
                index[keyexpr] = [e for e in index[keyexpr] if e[1][3] is not bus]
                if not index[keyexpr]:
                    del index[keyexpr]
        self._route_cache.clear()
        self._watchers = [w for w in self._watchers if w[2] is not bus]
        self._queryables = [q for q in self._queryables if q[2] is not bus]
        for key in [k for k, b in self._alive.items() if b is bus]:
            self._set_alive(key, bus, False)


class InProcBus(Bus):
    """One node's view of the simulated network; close() is a crash or a clean exit."""

    def __init__(self, sim: Simulation):
        self.sim = sim
        self.codec = Codec()
        self.closed = False

    def publish(self, key: str, msg) -> None:
        if not self.closed:
            self.sim._publish(key, self.codec.encode(msg))

    def publish_raw(self, key: str, data: bytes) -> None:
        """Put arbitrary bytes on the network (for tests of bad input)."""
        self.sim._publish(key, data)

    def declare_publisher(self, key: str, *, history: int) -> None:
        """Nothing to keep: the simulated network has no partitions to recover from."""

    def subscribe(self, keyexpr: str, kind: type, handler: Handler, *,
                  recover: bool = False, backlog: int | None = None,
                  batched: bool = False) -> None:
        # recover: nothing to replay (no partitions; what `[network] loss` drops is lost);
        # batched: each as it comes (the simulation's order)
        self.sim._subscribe((keyexpr, kind, handler, self))

    def declare_queryable(self, key: str, answer: Answer) -> None:
        self.sim._queryables.append((key, answer, self))

    def query(self, keyexpr: str, kind: type, handler: Handler, timeout: float = 2.0) -> None:
        if not self.closed:
            self.sim._query(keyexpr, kind, handler, self)

    def declare_alive(self, key: str) -> None:
        self.sim._set_alive(key, self, True)

    def withdraw_alive(self, key: str) -> None:
        """The token gone for everyone else while this node runs on (a fault to inject:
        what a router may do to a token after a link came back)."""
        if self.sim._alive.get(key) is self:
            self.sim._set_alive(key, self, False)

    def watch_alive(self, keyexpr: str, handler: AliveHandler) -> None:
        self.sim._watchers.append((keyexpr, handler, self))
        for key in sorted(self.sim._alive):
            if key_matches(keyexpr, key):
                self.sim.schedule(self.sim.t, self.sim._notify, self, handler, key, True)

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.sim._close(self)


def _sleep_until(wall: float) -> None:
    ahead = wall - time.time()
    if ahead > 0:
        time.sleep(ahead)


class SimClock(Clock):
    def __init__(self, sim: Simulation):
        self.sim = sim
        self.closed = False

    @property
    def speed(self) -> float:
        return self.sim.speed

    def wall_of(self, t: float) -> float | None:
        return None if self.sim.wall_start is None else self.sim.wall_start + t / self.sim.speed

    def close(self) -> None:
        """Stop every timer of this node (it crashed or exited)."""
        self.closed = True

    def now(self) -> float:
        return self.sim.t

    def every(self, period: float, callback, *, first: float | None = None) -> Timer:
        if not period > 0:
            raise ValueError("timer period must be positive")
        timer = Timer()
        start = self.sim.t + period if first is None else first
        k0 = max(0, math.ceil((self.sim.t - start) / period - 1e-9))  # skip ticks in the past

        def fire(k: int) -> None:
            if timer.cancelled or self.closed:
                return
            callback()
            # times as start + k * period: no accumulated rounding drift
            self.sim.schedule(start + (k + 1) * period, fire, k + 1)

        self.sim.schedule(start + k0 * period, fire, k0)
        return timer

    def call_at(self, t: float, callback) -> Timer:
        timer = Timer()
        self.sim.schedule(t, lambda: None if timer.cancelled or self.closed else callback())
        return timer
