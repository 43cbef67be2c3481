"""recorder: every message of the mission into a log (MCAP, readable by Foxglove).

    subscribes  smc/<m>/**                       every valid message (on board: recorded.py),
                                                 batched and recovering (Bus.subscribe)
                liveliness smc/<m>/alive/**      joins and leaves, as `alive` events
    publishes   smc/<m>/health/recorder/<id>     Health: what it dropped, once a second
    writes      an MCAP log (option `path`), from the go: one channel per key, JSON messages
                with JSON schemas, the scenario as an attachment, log times in wall clock
                (POSIX ns; the mission clock as metadata), sequence numbers per channel;
                written through (a journal, unchunked, every message handed to the kernel
                as it is recorded), so a SIGKILL loses no message it has handled, only the
                file's footer; at a clean close rewritten chunked and indexed. Each
                mission run writes segments of its own (LOG.mcap, then LOG.1.mcap, ...), as
                does a restarted recorder; none is ever overwritten. `smc export LOG.mcap`
                reads the segments of that segment's mission run (mcap_log.read_log).
                Beside the raw channels, the mission drawn in Foxglove's well-known
                schemas, as the live view draws it (foxglove_channels.py: /scene/*,
                /grid/*, /tf, /vehicles/poses, /vehicle/<i>/fix, /mission/status), so
                that Foxglove opens the log as a 3D scene and a map: at fixed periods of
                mission time, longer at high speeds (what drawing costs is bounded).
    options     path; max_segment_mb: a segment past this size is closed and the next one
                begun; max_log_mb: every segment of the log together stays within this,
                what would exceed it is dropped. Defaults: MAX_SEGMENT_MB, MAX_LOG_MB.
                vehicle: record that vehicle's keys alone (recorded.py: the recorder on
                board its host, id vehicle + 1; its log the raw channels only, and done
                once that vehicle has landed); `smc export` merges such logs with the
                ground's (log_merge.py).

Once a vehicle's landing is recorded, its states while it stays landed are not: the log
stops growing when the mission is over, and the recorder is done with the mission once
every vehicle has landed (the process then closes the segment and waits for the next
mission). What it hears between two missions is no mission's and is not written, but for
liveliness and the next start. Nothing is dropped unsaid: what the log's bound, the queue
before the start or the gap between missions turned away is counted in its Health (and
the mailbox's overflow, by the bus). In the
in-process simulator the same service writes to a `MemorySink` instead.
"""

from __future__ import annotations

from smc.messages import MissionStart, TruePose, VehicleState
from smc.runtime.health import HEALTH_PERIOD
from smc.runtime.service import Context, Service
from smc_services.recorder.foxglove_channels import FoxgloveChannels
from smc_services.recorder.mcap_log import McapSink
from smc_services.recorder.recorded import recorded

__all__ = ["MAX_LOG_MB", "MAX_SEGMENT_MB", "McapSink", "MemorySink", "Recorder"]

MAX_SEGMENT_MB = 256.0  # a segment past this is closed, the next one begun
MAX_LOG_MB = 4096.0  # every segment of the log together, earlier missions' included
BACKLOG = 65536  # messages, of every key together, that may wait for it (batched: in
# Zenoh's ring): 16 s of 4 vehicles' states and true poses at x50 (a per-key mailbox of 16
# lost a tenth of a second of them when its loop stalled, loaded)
EARLY_MAX = 10_000  # what is kept of what comes before the go, to be written at it
LOG_FULL = "not written: the log is full (max_log_mb)"
EARLY_FULL = f"not written: more than {EARLY_MAX} before the start"
BETWEEN = "not written: heard between missions"


class Recorder(Service):
    role = "recorder"

    def __init__(self, ctx: Context):
        super().__init__(ctx)
        # in process, a MemorySink given; else the MCAP log, opened at the go (it is named
        # after the mission run the start announces)
        self.sink = ctx.options.get("sink")
        if self.sink is None and not ctx.options.get("path"):
            raise ValueError("the recorder needs a log path (--log PATH)")
        self.count = 0
        self.landed: set[int] = set()  # vehicles whose landing is recorded
        self.after_landing = 0  # their states not recorded since
        # before the go the clock does not run: what comes is stamped when it starts (a
        # restarted recorder joins mid-mission; its first messages are not at time 0)
        self._early: list | None = []
        self.drawn: FoxgloveChannels | None = None  # the log's Foxglove channels
        self.recorded = recorded(ctx.keys, ctx.options.get("vehicle"), ctx.ident)
        for keyexpr in self.recorded.messages:  # every one: a stall's worth may wait
            ctx.bus.subscribe(keyexpr, None, self.on_message, backlog=BACKLOG, recover=True,
                              batched=True)
        for keyexpr in self.recorded.alive:
            ctx.bus.watch_alive(keyexpr, self.on_alive)

    def start(self) -> None:
        if self.sink is None:
            self.sink = self._open()
        # not into memory (nothing there reads them), nor on board (the ground's log draws)
        if isinstance(self.sink, McapSink) and self.recorded.vehicle is None:
            ctx = self.ctx
            self.drawn = FoxgloveChannels(ctx.mission, ctx.gates, self._write_drawn,
                                          ctx.clock.now, self.sink.clock.log_time)
            self.drawn.timers(ctx.clock.every, ctx.clock.speed)
        self._write_early()
        self.ctx.clock.every(HEALTH_PERIOD, self.report_health)

    def finished(self) -> bool:
        """Done with an ended mission once every recorded vehicle's landing is."""
        return self.landed >= self.recorded.vehicles(self.ctx.mission.n_vehicles)

    def on_message(self, key: str, msg) -> None:
        self.count += 1
        if self._still_landed(msg):
            self.after_landing += 1
            return
        if self._early is not None:
            if self._between_missions(msg):
                self.ctx.rejections(type(msg).__name__, key, BETWEEN)
                return
            self._keep_early(False, key, msg)
        else:
            self._write(self.ctx.clock.now(), key, msg)

    def on_alive(self, key: str, alive: bool) -> None:
        if self._early is not None:
            self._keep_early(True, key, alive)
        else:
            self._write_alive(self.ctx.clock.now(), key, alive)

    def stop(self) -> None:
        # a mission that never started keeps what it heard; what is heard between two
        # missions (a later run of the process, option first_run False) is not a log's
        if self._early and self.sink is None and self.ctx.options.get("first_run", True):
            self.sink = self._open()
        if self.sink is not None:
            self._write_early()
            self.sink.close()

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

    def _between_missions(self, msg) -> bool:
        """Heard in a later run of the process before its start was taken: the last
        mission's stragglers (a landed vehicle's states until its process is done), not
        this mission's. A start itself is kept, as liveliness is."""
        return not (self.ctx.options.get("first_run", True) or self.ctx.run is not None
                    or isinstance(msg, MissionStart))

    def _open(self) -> McapSink:
        o, ctx = self.ctx.options, self.ctx
        # log times in wall clock: the start's, at its speed (a WallClock's, that the
        # MissionStart set; a clock without one runs at 1)
        sink = McapSink(o["path"], ctx.mission.scenario, ctx.keys.mission, run=ctx.run,
                        speed=getattr(ctx.clock, "speed", 1.0),
                        max_segment=_bytes(o.get("max_segment_mb", MAX_SEGMENT_MB)),
                        max_log=_bytes(o.get("max_log_mb", MAX_LOG_MB)))
        ctx.log.info("recording into %s", sink.path)
        return sink

    def _write(self, t: float, key: str, msg) -> None:
        if self.sink.write(t, key, msg) is False:
            self.ctx.rejections(type(msg).__name__, key, LOG_FULL)
        if self.drawn is not None:
            self.drawn.take(key, msg, t)

    def _write_drawn(self, topic: str, *record) -> bool:
        ok = self.sink.write_encoded(topic, *record)
        if ok is False:
            self.ctx.rejections("Foxglove channel", topic, LOG_FULL)
        return ok

    def _write_alive(self, t: float, key: str, alive: bool) -> None:
        if self.sink.write_alive(t, key, alive) is False:
            self.ctx.rejections("alive event", key, LOG_FULL)

    def _keep_early(self, alive: bool, key: str, what) -> None:
        if len(self._early) < EARLY_MAX:
            self._early.append((alive, key, what))
        else:
            self.ctx.rejections("alive event" if alive else type(what).__name__, key,
                                EARLY_FULL)

    def _write_early(self) -> None:
        early, self._early = self._early or [], None
        t = self.ctx.clock.now()
        for alive, key, what in early:
            (self._write_alive if alive else self._write)(t, key, what)


def _bytes(mb: float | None) -> int | None:
    return None if mb is None else int(mb * 1e6)


class MemorySink:
    """Keeps (mission time, key, message) in a list; of messages already encoded (McapSink's
    write_encoded: Foxglove's channels), only how many came on each topic."""

    def __init__(self) -> None:
        self.messages: list[tuple[float, str, object]] = []
        self.alive: list[tuple[float, str, bool]] = []
        self.encoded: dict[str, int] = {}

    def write(self, t: float, key: str, msg) -> bool:
        self.messages.append((t, key, msg))
        return True

    def write_alive(self, t: float, key: str, alive: bool) -> bool:
        self.alive.append((t, key, alive))
        return True

    def write_encoded(self, topic: str, schema_name: str, schema_encoding: str,
                      schema_data: bytes, message_encoding: str, t: float,
                      data: bytes) -> bool:
        self.encoded[topic] = self.encoded.get(topic, 0) + 1
        return True

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass
