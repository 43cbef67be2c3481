"""Run one service as its own process over Zenoh (`smc service NAME ...`).

Lifecycle, as Zenoh's examples: config from arguments, a session in a `with` block,
declarations (subscribers, then the liveliness token), a wait for the launcher's go
(MissionStart, also fetched by query for a late joiner), the event loop, an explicit close.
SIGTERM and SIGINT stop it cleanly.

A restarted process is a late joiner: it asks for the mission start, starts at once, and
with `--state DIR` restores its checkpoint of that mission run (smc/checkpoint.py).
"""

from __future__ import annotations

import argparse
import faulthandler
import gc
import logging
import signal
import sys
import threading

from smc import scenario as scenarios
from smc.messages import MissionStart
from smc.mission import Mission
from smc.runtime import zenoh_bus as zb
from smc.runtime.bus import Keys
from smc.runtime.checkpoint import Checkpoints
from smc.runtime.roles import process_name
from smc.runtime.service import Context, Service


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", required=True, help="scenario file or shipped name")
    p.add_argument("--zenoh", required=True, help="Zenoh config file (JSON5)")
    p.add_argument("--id", type=int, default=0, help="vehicle id (vehicle-sim, atr-sensor)")
    p.add_argument("--mission", default="default", help="mission name: the key namespace")
    p.add_argument("--log", help="recorder: MCAP file to write (a restart adds a segment)")
    p.add_argument("--state", help="folder for this service's checkpoints, restored when it "
                   "is restarted during the same mission (e.g. /var/lib/smc/state)")


def main(service: type[Service], argv: list[str] | None = None) -> int:
    """Entry point of a service's own console script (`python -m smc_services.NAME`)."""
    p = argparse.ArgumentParser(prog=f"smc-{service.role}",
                                description=f"the {service.role} service")
    add_arguments(p)
    return run(service, p.parse_args(argv))


def run(service_class: type[Service], args) -> int:
    """Run one service over Zenoh until SIGTERM/SIGINT; exit codes 0 (stopped), 2 (bad
    scenario, config or option), 3 (no Zenoh session)."""
    role = service_class.role
    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format=f"%(asctime)s {role}[{args.id}] %(levelname)s %(message)s")
    log = logging.getLogger(f"smc.{role}.{args.id}")
    try:
        mission = Mission.from_scenario(scenarios.load(args.scenario))
        keys = Keys(args.mission)
        cfg = zb.load_config(args.zenoh)
    except (scenarios.ScenarioError, ValueError, FileNotFoundError) as e:
        log.error("%s", e)
        return 2

    stop = threading.Event()

    def on_signal(*_) -> None:
        stop.set()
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
    try:
        session = zb.open_session(cfg)
    except Exception as e:  # zenoh.ZError: endpoint down, bad credentials
        log.error("cannot open a Zenoh session: %s", e)
        return 3
    with session:
        loop = zb.EventLoop()
        clock = zb.WallClock(loop)
        bus = zb.ZenohBus(session, loop)
        options = {"path": args.log} if args.log else {}
        state = None
        if args.state:
            state = Checkpoints(args.state, process_name(role, args.id), role, args.mission,
                                log=log)
        try:
            service = service_class(Context(bus, clock, keys, mission, ident=args.id,
                                             options=options, log=log, state=state))
        except ValueError as e:
            log.error("%s", e)
            bus.close()
            return 2
        started = threading.Event()

        def on_start(_key: str, ms: MissionStart) -> None:
            if started.is_set() or ms.mission != args.mission:
                return
            started.set()
            clock.start(ms.wall_start, ms.speed)
            if 0 < ms.duration < mission.duration:  # a shorter mission than T_f
                service.ctx.duration = ms.duration
            if state is not None:
                state.run = ms.wall_start  # this run's checkpoints, no other's
            loop.call_at_wall(ms.wall_start, service.start)
            log.info("mission %s starts (speed x%g)", ms.mission, ms.speed)

        bus.subscribe(keys.start(), MissionStart, on_start)
        bus.declare_alive(keys.alive(role, args.id))
        bus.query(keys.start(), MissionStart, on_start)  # a late joiner asks the station
        log.info("ready: %s %d on mission %s", role, args.id, args.mission)
        # Everything loaded so far (numpy, numba, scipy: ~10^5 objects) lives as long as the
        # process: freeze it out of the cyclic GC, whose full passes over it stalled a
        # service for ~100 ms once a mission (seen as 2 s of missing states at x20).
        gc.collect()
        gc.freeze()
        loop.run(stop)
        # what was received before the stop is still handled (the recorder writes it),
        # then the service stops
        drained = loop.drain(DRAIN_TIMEOUT)
        log.info("stopping%s", f" (handled {drained} queued event(s) first)" if drained else "")
        try:
            service.stop()
        finally:
            bus.close()
    log.info("stopped")
    return 0


SHUTDOWN_TIMEOUT = 8.0  # s: a clean stop takes milliseconds; past this, say so and exit
DRAIN_TIMEOUT = 5.0  # s to handle what was queued before the stop (within the above)
