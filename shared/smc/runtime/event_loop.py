"""The event loop a service process runs on (EventLoop: posted callbacks and due timers on
one thread, so a service's handlers never run concurrently) and its clock (WallClock:
mission time from the announced start and speed, timers in mission seconds)."""

from __future__ import annotations

import heapq
import itertools
import logging
import queue
import threading
import time
from collections.abc import Callable

from smc.runtime.bus import Clock, Timer

log = logging.getLogger(__name__)


class EventLoop:
    """Runs posted callbacks and due timers on the calling thread, until stopped."""

    def __init__(self) -> None:
        # queue.Queue, not SimpleQueue: a SIGTERM arriving while the main thread waits in
        # SimpleQueue.get(timeout) left it blocked (seen: 8 s, past the stop timeout).
        self._q: queue.Queue = queue.Queue()
        self._timers: list = []
        self._seq = itertools.count()
        self._lock = threading.Lock()
        self._running: int | None = None  # the thread in run()
        self._sources: set[Callable[[], bool]] = set()
        self.errors = 0

    def post(self, fn: Callable, *args) -> None:
        """Thread-safe: run fn(*args) on the loop."""
        self._q.put((fn, args))

    def call_at_wall(self, wall: float, fn: Callable) -> None:
        with self._lock:
            heapq.heappush(self._timers, (wall, next(self._seq), fn))
        if threading.get_ident() != self._running:  # the loop itself looks before it waits
            self._q.put(None)  # wake the loop

    def add_source(self, take: Callable[[], bool], period: float) -> None:
        """A queue outside the loop that the loop empties now and then (Zenoh's own, where
        samples wait without running any Python): take() handles some of what waits and
        says whether more may. Called every `period` wall s; while it says more, again
        after what was posted meanwhile (a backlog takes its turn with the rest); and by
        drain() until it says none."""
        def turn() -> None:
            if take in self._sources:
                more = False
                try:
                    more = take()
                finally:
                    if more:
                        self.post(turn)
                    else:
                        self.call_at_wall(time.time() + period, turn)

        self._sources.add(take)
        self.call_at_wall(time.time() + period, turn)

    def remove_source(self, take: Callable[[], bool]) -> None:
        self._sources.discard(take)

    def run(self, stop: threading.Event) -> None:
        self._running = threading.get_ident()
        try:
            self._run(stop)
        finally:
            self._running = None

    def _run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            with self._lock:
                due = self._timers[0][0] if self._timers else None
            now = time.time()
            if due is not None and due <= now:
                with self._lock:
                    _, _, fn = heapq.heappop(self._timers)
                self._call(fn, ())
                continue
            timeout = 0.1 if due is None else min(0.1, due - now)
            try:
                item = self._q.get(timeout=max(timeout, 0.0))
            except queue.Empty:
                continue
            if item is not None:
                self._call(*item)

    def drain(self, timeout: float) -> int:
        """After run(): what is still queued (messages received before the stop, posted or
        in a source), until none is left or `timeout` wall seconds pass; timers no longer
        fire. Returns how many callbacks (and source turns that found some) it ran."""
        deadline, n = time.monotonic() + timeout, 0
        while time.monotonic() < deadline:
            try:
                item = self._q.get_nowait()
            except queue.Empty:
                busy = [take for take in list(self._sources) if self._call(take, ())]
                if not busy:
                    return n
                n += len(busy)
                continue
            if item is not None:
                self._call(*item)
                n += 1
        return n

    def _call(self, fn, args):
        """fn(*args)'s result; None if it raised (counted and logged)."""
        try:
            return fn(*args)
        except Exception:  # a bug in a handler must not take the service down
            self.errors += 1
            log.exception("error in an event handler (service keeps running)")
            return None


class WallClock(Clock):
    """Mission time = (wall time - wall_start) * speed, once the mission has started."""

    def __init__(self, loop: EventLoop):
        self.loop = loop
        self.wall_start: float | None = None
        self.speed = 1.0

    def start(self, wall_start: float, speed: float) -> None:
        self.wall_start, self.speed = wall_start, speed

    def running(self) -> bool:
        return self.wall_start is not None

    def now(self) -> float:
        if self.wall_start is None:
            return 0.0
        return max(0.0, (time.time() - self.wall_start) * self.speed)

    def wall_of(self, t: float) -> float | None:
        return None if self.wall_start is None else self.wall_start + t / self.speed

    def every(self, period: float, callback, *, first: float | None = None) -> Timer:
        if not period > 0:
            raise ValueError("timer period must be positive")
        timer = Timer()
        t0 = self.now() + period if first is None else first

        def fire(k: int) -> None:
            if timer.cancelled:
                return
            callback()
            # skip ticks missed under overload instead of bursting to catch up
            k_next = max(k + 1, int((self.now() - t0) // period) + 1)
            self.loop.call_at_wall(self.wall_of(t0 + k_next * period), lambda: fire(k_next))

        self.loop.call_at_wall(self.wall_of(t0), lambda: fire(0))
        return timer

    def call_at(self, t: float, callback) -> Timer:
        timer = Timer()
        self.loop.call_at_wall(self.wall_of(t),
                               lambda: None if timer.cancelled else callback())
        return timer
