"""recorder: every message of the mission into a log (MCAP, readable by Foxglove).

    subscribes  smc/<m>/**                       every valid message
                liveliness smc/<m>/alive/**      joins and leaves, as `alive` events
    writes      an MCAP file (option `path`): one channel per key, JSON messages with JSON
                schemas, the scenario as an attachment; written through (unchunked, every
                message handed to the kernel as it is recorded), so a SIGKILL loses no
                message it has handled, only the file's footer. A restarted recorder writes
                a new segment (LOG.1.mcap, ...) and never overwrites; `smc export LOG.mcap`
                reads every segment in order.

Once a vehicle's landing is recorded, its states while it stays landed are not: the log
stops growing when the mission is over. In the in-process simulator the same service
writes to a `MemorySink` instead.
"""

from __future__ import annotations

from smc.messages import TruePose, VehicleState
from smc.runtime.service import Context, Service
from smc_services.recorder.mcap_log import McapSink

__all__ = ["McapSink", "MemorySink", "Recorder"]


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
            ctx.log.info("recording into %s", sink.path)
        self.sink = sink
        self.count = 0
        self.landed: set[int] = set()  # vehicles whose landing is recorded
        self.after_landing = 0  # their states not recorded since
        # before the go the clock does not run: what comes is stamped when it starts (a
        # restarted recorder joins mid-mission; its first messages are not at time 0)
        self._early: list | None = []
        ctx.bus.subscribe(ctx.keys.everything(), None, self.on_message)
        ctx.bus.watch_alive(ctx.keys.alive_all(), self.on_alive)

    def start(self) -> None:
        self._write_early()

    def on_message(self, key: str, msg) -> None:
        self.count += 1
        if self._still_landed(msg):
            self.after_landing += 1
            return
        if self._early is not None:
            self._early.append((self.sink.write, key, msg))
        else:
            self.sink.write(self.ctx.clock.now(), key, msg)

    def _still_landed(self, msg) -> bool:
        """A landed vehicle's state (and resting pose) once its landing is recorded: not
        recorded again, so the log stops growing when the mission is over. Any state not
        landed resumes it (a forged 'landed' cannot silence a flying vehicle)."""
        if isinstance(msg, VehicleState):
            if msg.mode != "landed":
                self.landed.discard(msg.vehicle)
                return False
            if msg.vehicle in self.landed:
                return True
            self.landed.add(msg.vehicle)
            return False
        return isinstance(msg, TruePose) and msg.vehicle in self.landed and msg.speed == 0.0

    def on_alive(self, key: str, alive: bool) -> None:
        if self._early is not None:
            self._early.append((self.sink.write_alive, key, alive))
        else:
            self.sink.write_alive(self.ctx.clock.now(), key, alive)

    def _write_early(self) -> None:
        early, self._early = self._early or [], None
        t = self.ctx.clock.now()
        for write, key, what in early:
            write(t, key, what)

    def stop(self) -> None:
        self._write_early()  # a mission that never started keeps what it heard
        self.sink.close()


class MemorySink:
    """Keeps (mission time, key, message) in a list."""

    def __init__(self) -> None:
        self.messages: list[tuple[float, str, object]] = []
        self.alive: list[tuple[float, str, bool]] = []

    def write(self, t: float, key: str, msg) -> None:
        self.messages.append((t, key, msg))

    def write_alive(self, t: float, key: str, alive: bool) -> None:
        self.alive.append((t, key, alive))

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass
