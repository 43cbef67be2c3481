"""`smc stop`: end a deployment's running mission, as its duration's end would.

    smc stop --zenoh CONFIG --mission NAME [--timeout S]

The station side of a stop (it runs as the station, so in the secure profile it opens
with the station's config): it asks the mission's station (the `smc start` that started
it) for the start, announces a MissionStop stamped with that start on
smc/<m>/mission/stop, and waits until every service of the mission has withdrawn its
liveliness token, which each does as it ends the mission (smc.launch.node). Vehicles then
return and land, the recorder closes the mission's segment once they have, the `smc start`
that started it returns, and every service waits for the next `smc start`. Both commands
open the station here (`open_station`).

Exit codes (smc.app.errors): 0 stopped; 1 no such mission runs (no station answered, or
its duration has run out), or a service did not end it within --timeout (named); 2 a bad
flag or Zenoh config; 3 no Zenoh session or router; 130 interrupted.
"""

from __future__ import annotations

import signal
import sys
import threading
import time

from smc.app import errors
from smc.app.errors import UsageError

ANSWER_WAIT = 2.0  # wall s for the mission's station to answer (a query's own timeout)
SETTLE = 0.3  # wall s for the liveliness tokens already up to be heard
RESEND = 1.0  # wall s between two announcements of the stop, until every service ends it


def stop(args) -> int:
    interrupted = interrupt_event()
    station = open_station(args.zenoh, args.mission)
    if station is None:
        return errors.NO_ZENOH
    try:
        return _stop(station, args.timeout, interrupted)
    finally:
        station.close()


def open_station(zenoh_config, mission: str):
    """The ground station on a Zenoh session of its own (`smc start`, `smc stop`): a bad
    config is a UsageError; no router, one line said and None (exit NO_ZENOH)."""
    from smc.launch.station import ZenohStation
    from smc.runtime import zenoh_bus as zb

    try:
        return ZenohStation(zb.load_config(zenoh_config), mission)
    except (FileNotFoundError, ValueError) as e:
        raise UsageError(f"--zenoh: {e}") from None
    except Exception as e:  # zenoh's error: no router at the configured endpoint
        print(f"smc: error: no Zenoh session with {zenoh_config}: {e}", file=sys.stderr)
        return None


def interrupt_event() -> threading.Event:
    """An Event that SIGINT and SIGTERM set: the main thread waits on it, interruptibly."""
    event = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: event.set())
    signal.signal(signal.SIGTERM, lambda *_: event.set())
    return event


def _stop(station, timeout: float, interrupted: threading.Event) -> int:
    mission, deadline = station.mission, time.monotonic() + timeout
    station.ask_started()
    answer_by = time.monotonic() + min(ANSWER_WAIT, timeout)
    while station.running is None and time.monotonic() < answer_by:
        if interrupted.wait(0.05):
            return errors.INTERRUPTED
    interrupted.wait(SETTLE)
    start = station.running
    if start is None:
        print(f"smc: error: mission {mission} is not running (no station answered on "
              f"{station.keys.start()} within {min(ANSWER_WAIT, timeout):g} s)",
              file=sys.stderr)
        return errors.MISSION_FAILED
    flown = (time.time() - start.wall_start) * start.speed
    if 0 < start.duration <= flown:
        print(f"smc: error: mission {mission} is not running (its {start.duration:g} s "
              "are over)", file=sys.stderr)
        return errors.MISSION_FAILED
    marks = station.present()  # every service of the mission: each withdraws its token
    sent = station.stop_mission(start)
    resend = time.monotonic() + RESEND
    while station.left(marks) != marks.keys():
        if interrupted.wait(0.05):
            return errors.INTERRUPTED
        if time.monotonic() > deadline:
            still = sorted(k.split("/alive/", 1)[-1] for k in marks.keys() - station.left(marks))
            print(f"smc: error: mission {mission} stopped at t={sent.t:.1f} s, but not ended "
                  f"within {timeout:g} s by: {', '.join(still)}", file=sys.stderr)
            return errors.MISSION_FAILED
        if time.monotonic() > resend:  # one lost before its routes were up: say it again
            station.stop_mission(start)
            resend = time.monotonic() + RESEND
    print(f"mission {mission} stopped at t={sent.t:.1f} s: {len(marks)} service(s) ended it; "
          "vehicles return and land, then every service waits for the next start")
    return errors.OK
