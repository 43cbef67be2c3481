"""Run one service as its own process over Zenoh (`smc service NAME ...`), one mission
after another; with several ids (`--id 0-15`) a fleet host of those vehicles, each a
MissionRun of its own on the process's one session and loop (smc.launch.fleet).

Lifecycle, as Zenoh's examples: config from arguments, a session in a `with` block, then
mission runs until SIGTERM/SIGINT, and an explicit close. A mission run (`MissionRun`) is a
fresh Service on a bus and clock of its own: declarations (subscribers, then the liveliness
token), a wait for the station's go (MissionStart, also fetched by query for a late
joiner), the event loop. At the mission's end (its duration, or the station's MissionStop)
the token is withdrawn (`smc start` waits for every token: the service is not ready for
another mission yet); once the service is done with it (a vehicle has landed:
`Service.finished`, or by `Context.over_by` at the latest) what it received is handled,
the service stopped, its bus closed and its timers cancelled, and the next run's Service
waits for a start newer than the last one (a later wall_start).

Starts and stops are untrusted input like any other, each behind one gate (`MissionRun`):
a start while a mission runs, or a stop stamped for another start or in the future, is
counted in the service's Health and changes nothing.

A restarted process is a late joiner: it asks for the mission start, starts at once, and
with `--state DIR` restores its checkpoint of that mission run (smc/checkpoint.py); each
mission run has checkpoints of its own, so a later mission never restores an earlier one's.
"""

from __future__ import annotations

import argparse
import faulthandler
import gc
import logging
import os
import signal
import sys
import threading
import time
import weakref

from smc import scenario as scenarios
from smc.gates import FUTURE
from smc.messages import MissionStart, MissionStop
from smc.mission import Mission
from smc.runtime import roles
from smc.runtime import zenoh_bus as zb
from smc.runtime.bus import Keys
from smc.runtime.checkpoint import Checkpoints
from smc.runtime.event_loop import EventLoop, WallClock
from smc.runtime.roles import process_name
from smc.runtime.service import Context, Service


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", required=True, help="scenario file or shipped name")
    p.add_argument("--zenoh", required=True, help="Zenoh config file (JSON5)")
    p.add_argument("--id", type=vehicle_ids, default=(0,), metavar="N|A-B|A,B,C",
                   help="vehicle id (vehicle-sim, atr-sensor); several (0-15, 0,2,5): one "
                   "process hosting each of those vehicles (a fleet host: smc.launch.fleet)")
    p.add_argument("--mission", default="default", help="mission name: the key namespace")
    p.add_argument("--log", help="recorder: MCAP log to write (each mission run, and a "
                   "restart, adds a segment)")
    p.add_argument("--vehicle", type=int, default=None,
                   help="recorder: record only that vehicle's keys (the log of its own host; "
                   "run it as --id VEHICLE+1, 0 being the ground recorder's)")
    p.add_argument("--max-segment-mb", type=_megabytes, default=None,
                   help="recorder: begin the log's next segment past this size (MB, "
                   "default 256)")
    p.add_argument("--max-log-mb", type=_megabytes, default=None,
                   help="recorder: every segment of the log together within this (MB, "
                   "default 4096); what would exceed it is dropped and counted")
    p.add_argument("--mavlink", help="autopilot-bridge: the autopilot's MAVLink link, e.g. "
                   "udpin://0.0.0.0:14540, udpout://HOST:PORT, tcp://HOST:PORT, "
                   "serial:///dev/ttyUSB0:57600")
    p.add_argument("--state", help="folder for this service's checkpoints, restored when it "
                   "is restarted during the same mission (e.g. /var/lib/smc/state)")
    p.add_argument("--port", type=tcp_port, default=None, help="viewer: the Foxglove WebSocket "
                   "port (default 8765; 0: a free one, said in its log)")
    p.add_argument("--host", default=None, help="viewer: the address to serve on (default "
                   "127.0.0.1; 0.0.0.0 for every interface)")


def main(service: type[Service], argv: list[str] | None = None) -> int:
    """Entry point of a service's own console script (`python -m smc_services.NAME`)."""
    p = argparse.ArgumentParser(prog=f"smc-{service.role}",
                                description=f"the {service.role} service")
    add_arguments(p)
    return run(service, p.parse_args(argv))


def run(service_class: type[Service], args) -> int:
    """Run one service over Zenoh, mission after mission, until SIGTERM/SIGINT; exit codes
    0 (stopped), 2 (bad scenario, config or option), 3 (no Zenoh session). Several ids
    (`--id 0-15`): a fleet host of those vehicles (smc.launch.fleet)."""
    ids = args.id if isinstance(args.id, tuple) else (args.id,)
    if len(ids) > 1:
        from smc.launch import fleet

        return fleet.run(service_class, args, ids)
    args.id = ids[0]
    role = service_class.role
    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format=f"%(asctime)s {role}[{args.id}] %(levelname)s %(message)s")
    log = logging.getLogger(f"smc.{role}.{args.id}")
    ready = prepare(service_class, args, log)
    if isinstance(ready, int):
        return ready
    mission, keys, cfg = ready
    stop = threading.Event()  # the process is to exit
    wake = threading.Event()  # the loop is to return: a stop, or the mission run is over
    handle_signals(stop, wake)
    try:
        session = zb.open_session(cfg)
    except Exception as e:  # zenoh.ZError: endpoint down, bad credentials
        log.error("cannot open a Zenoh session: %s", e)
        return 3
    with session:
        loop = EventLoop()
        last: float | None = None  # the start (wall_start) of the last mission run
        while not stop.is_set():
            try:
                mission_run = MissionRun(service_class, session, loop, args, mission, keys,
                                         log, after=last, wake=wake)
            except ValueError as e:
                log.error("%s", e)
                return 2
            between_missions()
            loop.run(wake)
            wake.clear()
            mission_run.close(DRAIN_TIMEOUT, final=stop.is_set())
            last = mission_run.taken or last
    log.info("stopped")
    return 0


def prepare(service_class: type[Service], args, log: logging.Logger):
    """The process's CPU priority (roles.Role.nice), mission, keys and Zenoh config; or
    the exit code 2, said in the log, if the scenario, config or an option is bad."""
    role = service_class.role
    if nice := roles.role(role).nice:
        lower_priority(nice, log)
    try:
        mission = Mission.from_scenario(scenarios.load(args.scenario))
        keys = Keys(args.mission)
        # a service may have Zenoh drop, in its Rust, what it cannot use (the viewer)
        extra = getattr(service_class, "session_config", None)
        cfg = zb.load_config(args.zenoh, extra(mission, keys) if extra else None)
    except (scenarios.ScenarioError, ValueError, FileNotFoundError) as e:
        log.error("%s", e)
        return 2
    return mission, keys, cfg


def lower_priority(nice: int, log: logging.Logger) -> None:
    """Below the flight's services by `nice` (roles.Role.nice), unless already there (a
    systemd unit's Nice=, or `nice -n`). A refusal (a unit's seccomp filter denies
    setpriority) is said in the log, not fatal: the service runs at the priority it has."""
    now = os.getpriority(os.PRIO_PROCESS, 0)
    if now >= nice:
        log.info("CPU priority nice %d, below the services that fly", now)
        return
    try:
        os.nice(nice)
    except OSError as e:
        log.warning("CPU priority left at nice %d (lowering it by %d was refused: %s)",
                    now, nice, e.strerror)
        return
    log.info("CPU priority lowered by %d (nice), below the services that fly", nice)


def between_missions() -> None:
    """Everything loaded so far (numpy, numba, scipy: ~10^5 objects) lives as long as the
    process: freeze it out of the cyclic GC, whose full passes over it stalled a service
    for ~100 ms once a mission (seen as 2 s of missing states at x20). Between missions
    the last run's garbage goes first."""
    gc.unfreeze()
    gc.collect()
    gc.freeze()


def handle_signals(stop: threading.Event, wake: threading.Event) -> None:
    """SIGTERM and SIGINT set `stop` and `wake` (the loop returns, the process exits);
    SIGUSR1 dumps every thread's stack to the log."""

    def on_signal(*_) -> None:
        stop.set()
        wake.set()
        # A C-level watchdog: if the process has not exited in SHUTDOWN_TIMEOUT (a handler
        # or the Zenoh session stuck, even holding the GIL), dump every thread's stack to
        # the log and exit, rather than wait for the launcher's SIGKILL.
        sys.stderr.write(f"stop requested; exiting within {SHUTDOWN_TIMEOUT:.0f} s\n")
        faulthandler.dump_traceback_later(SHUTDOWN_TIMEOUT, exit=True)

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, on_signal)
    # ...and one that needs no Python at all: if the main thread is stuck in a C call, the
    # handler above cannot run; SIGUSR1 then dumps every thread's stack to the log.
    faulthandler.register(signal.SIGUSR1, all_threads=True)


class MissionRun:
    """One mission of this process: its Service on a bus and a clock of its own, its
    liveliness token, and the gates of the two messages that begin and end it."""

    def __init__(self, service_class: type[Service], session, loop: EventLoop, args,
                 mission: Mission, keys: Keys, log: logging.Logger, *,
                 after: float | None, wake: threading.Event):
        role = service_class.role
        self.loop, self.keys, self.log, self.wake = loop, keys, log, wake
        self.after = after  # the last run's start: only a later one begins this run
        self.taken: float | None = None  # the start of this run (its wall_start)
        self.start_msg: MissionStart | None = None
        self.stop_msg: MissionStop | None = None
        self.started = self.ended = self.over = self.closed = False
        self.bus = zb.ZenohBus(session, loop)
        self.clock = _MissionClock(loop)
        state = None
        if args.state:
            state = Checkpoints(args.state, process_name(role, args.id), role, args.mission,
                                log=log)
        try:
            self.service = service_class(Context(
                self.bus, self.clock, keys, mission, ident=args.id,
                options=_options(args, first_run=after is None), log=log, state=state))
        except ValueError:
            self.bus.close()
            raise
        self.ctx = self.service.ctx
        self.bus.subscribe(keys.start(), MissionStart, self.on_start)
        self.bus.subscribe(keys.stop(), MissionStop, self.on_stop)
        self._token = zb.ZenohBus(session, loop)  # a bus of its own: withdrawn at the end
        self._token.declare_alive(keys.alive(role, args.id))
        self.bus.query(keys.start(), MissionStart, self.on_start)  # a late joiner asks
        log.info("ready: %s %d on mission %s%s", role, args.id, keys.mission,
                 "" if after is None else " (for its next run)")

    # -- the gates of the start and the stop ---------------------------------------------------
    def on_start(self, key: str, ms: MissionStart) -> None:
        """Begin this run at a start of this mission later than the last run's; a start
        while this run has one is counted and ignored (its own again, silently)."""
        if ms.mission != self.keys.mission:
            return
        if self.start_msg is not None:
            if ms.wall_start != self.start_msg.wall_start:
                self.ctx.rejections("MissionStart", key, "another start while one runs")
            return
        if self.after is not None and ms.wall_start <= self.after:
            if ms.wall_start < self.after:  # the last run's own is still answered: silent
                self.ctx.rejections("MissionStart", key, "older than the last mission's")
            return
        self.start_msg, self.taken = ms, ms.wall_start
        self.clock.start(ms.wall_start, ms.speed)
        if 0 < ms.duration < self.ctx.mission.duration:  # a shorter mission than T_f
            self.ctx.duration = ms.duration
        self.ctx.run = ms.wall_start
        if self.ctx.state is not None:
            self.ctx.state.run = ms.wall_start  # this run's checkpoints, no other's
        self.loop.call_at_wall(ms.wall_start, self._begin)
        self._watch()
        self.log.info("mission %s starts (speed x%g)", ms.mission, ms.speed)

    def on_stop(self, key: str, msg: MissionStop) -> None:
        """End this run's mission at the stop's time, as at its duration's end, if the stop
        is of this run's start and not stamped in the future."""
        ms = self.start_msg
        if ms is None or (msg.mission, msg.wall_start) != (ms.mission, ms.wall_start):
            if msg.wall_start != self.after:  # the last run's stop said again: silent
                self.ctx.rejections("MissionStop", key, "for another start")
            return
        if msg.t > self.clock.now() + self.ctx.gates.future:
            self.ctx.rejections("MissionStop", key, FUTURE)
            return
        if self.stop_msg is not None or self.ended:  # said again, or the end came first
            return
        self.stop_msg = msg
        self.ctx.duration = min(self.ctx.end, msg.t)
        self.log.info("mission %s stopped by the station at t=%.1f", ms.mission, msg.t)
        self._check()

    # -- the end -----------------------------------------------------------------------------
    def _begin(self) -> None:
        if not (self.closed or self.ended):
            self.started = True
            self.service.start()

    def _watch(self) -> None:
        self.loop.call_at_wall(time.time() + END_CHECK, self._check)

    def _check(self) -> None:
        """At the end, withdraw the token; once the service is done, wake the loop."""
        if self.closed or self.over:
            return
        now, ctx = self.clock.now(), self.ctx
        if not self.ended and now >= ctx.end - 1e-9:
            self.ended = True
            self._token.close()
            self.log.info("mission %s ends at t=%.1f%s", self.keys.mission, now,
                          " (stopped)" if self.stop_msg else "")
        if self.ended:
            done = not self.started or self.service.finished()
            if done or now >= ctx.over_by:
                if not done:
                    self.log.warning("not done with the mission by t=%.1f: ending it", now)
                self.over = True
                self.wake.set()
                return
        self._watch()

    def close(self, drain_timeout: float, final: bool) -> None:
        """Handle what was received (the recorder writes it), then stop the service, close
        its bus and cancel its timers."""
        self.closed = True
        self._token.close()
        drained = self.loop.drain(drain_timeout)
        handled = f" (handled {drained} queued event(s) first)" if drained else ""
        if final:
            self.log.info("stopping%s", handled)
        else:
            self.log.info("mission over%s; waiting for the next start", handled)
        try:
            self.service.stop()
        finally:
            self.bus.close()
            self.clock.cancel_all()


class _MissionClock(WallClock):
    """A WallClock whose timers end with its mission run (`cancel_all`)."""

    def __init__(self, loop: EventLoop):
        super().__init__(loop)
        self._timers: weakref.WeakSet = weakref.WeakSet()  # those that may still fire

    def every(self, period, callback, *, first=None):
        timer = super().every(period, callback, first=first)
        self._timers.add(timer)
        return timer

    def call_at(self, t, callback):
        timer = super().call_at(t, callback)
        self._timers.add(timer)
        return timer

    def cancel_all(self) -> None:
        for timer in list(self._timers):
            timer.cancel()


def _options(args, first_run: bool) -> dict:
    """The service-specific options of a run (the recorder's log and its bounds, the
    bridge's MAVLink link, the viewer's address)."""
    if getattr(args, "mavlink", None):
        return {"mavlink": args.mavlink}
    if getattr(args, "port", None) is not None or getattr(args, "host", None):
        return {k: v for k, v in (("port", args.port), ("host", args.host)) if v is not None}
    if not args.log:
        return {}
    options = {"path": args.log, "first_run": first_run}
    for name in ("max_segment_mb", "max_log_mb", "vehicle"):
        if getattr(args, name, None) is not None:
            options[name] = getattr(args, name)
    return options


def vehicle_ids(text: str) -> tuple[int, ...]:
    """--id: N, A-B or A,B,C (roles.parse_ids); argparse's one-line error otherwise."""
    try:
        return roles.parse_ids(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def tcp_port(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = -1
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"expected a TCP port 0..65535, got {text}")
    return v


def _megabytes(text: str) -> float:
    v = float(text)
    if not 0 < v < float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number of MB, got {text}")
    return v


SHUTDOWN_TIMEOUT = 8.0  # s: a clean stop takes milliseconds; past this, say so and exit
DRAIN_TIMEOUT = 5.0  # s to handle what was queued before the stop (within the above)
END_CHECK = 0.1  # wall s between two looks at whether the mission has ended, or is over
