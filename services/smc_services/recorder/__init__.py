"""recorder: every message of the mission into a log (MCAP, readable by Foxglove).

    subscribes  smc/<m>/**                       every valid message
                liveliness smc/<m>/alive/**      joins and leaves, as `alive` events
    writes      an MCAP file (option `path`): one channel per key, JSON messages with JSON
                schemas, the scenario as an attachment; flushed at least once a second of
                wall time, so a killed mission loses at most a second of record.

In the in-process simulator the same service writes to a `MemorySink` instead.
"""

from __future__ import annotations

import time

from smc.runtime.service import Context, Service
from smc_services.recorder.sinks import McapSink, MemorySink

__all__ = ["McapSink", "MemorySink", "Recorder"]

FLUSH_PERIOD = 0.5  # wall seconds between flushes (at most one second is required)


class Recorder(Service):
    role = "recorder"

    def __init__(self, ctx: Context):
        super().__init__(ctx)
        sink = ctx.options.get("sink")
        if sink is None:
            path = ctx.options.get("path")
            if not path:
                raise ValueError("the recorder needs a log path (--log PATH)")
            sink = McapSink(path, ctx.mission.scenario, ctx.keys.mission)
        self.sink = sink
        self.count = 0
        self._last_flush = time.monotonic()
        ctx.bus.subscribe(ctx.keys.everything(), None, self.on_message)
        ctx.bus.watch_alive(ctx.keys.alive_all(), self.on_alive)

    def start(self) -> None:
        self.ctx.clock.every(1.0, self._maybe_flush)

    def on_message(self, key: str, msg) -> None:
        self.sink.write(self.ctx.clock.now(), key, msg)
        self.count += 1
        self._maybe_flush()

    def on_alive(self, key: str, alive: bool) -> None:
        self.sink.write_alive(self.ctx.clock.now(), key, alive)

    def _maybe_flush(self) -> None:
        now = time.monotonic()
        if now - self._last_flush >= FLUSH_PERIOD:
            self.sink.flush()
            self._last_flush = now

    def stop(self) -> None:
        self.sink.close()
