"""A fleet host: one process running several vehicles' services of one role over Zenoh
(`smc service vehicle-sim --id 0-15`, `smc run --per-host K`), as a SIL rig runs many
vehicles per machine.

    ids         --id N, A-B or A,B,C (roles.parse_ids): the vehicles it hosts, of a fleet
                role (roles.FLEET: vehicle-sim, atr-sensor), each inside the scenario's
    subscribes  what each vehicle's service subscribes to, on that vehicle's keys
    publishes   what each vehicle's service publishes, on that vehicle's keys; each
                vehicle's own liveliness token smc/<m>/alive/<role>/<id> and Health
    parameters  those of `smc service ROLE` (smc.launch.node); --state: a checkpoint per
                vehicle (vehicle-sim-3.ckpt), as its own process would keep

Every vehicle keeps its own Service object, unchanged, on a bus and a mission clock of its
own (`node.MissionRun`): its subscriptions, keys, token, gates, Health and random draws are
those of a process of its own, so a Zenoh client cannot tell the two apart. What they share
is what made a process per vehicle dear: one Zenoh session (one set of links to the
router, one runtime's threads), one event loop (`smc.runtime.event_loop`: every vehicle's events in
turn on one thread, no GIL contention between them), one interpreter's imports. A mission
run of the host is over when every vehicle's is (each withdraws its token at the
mission's end, as alone); then the next mission's runs are built together.

Failures, chosen so that one vehicle's looks on the bus as far as it can as its own
process's would, and none is silent:
- an exception in one vehicle's handler or timer is caught around that one call and
  logged with its traceback (the event loop), and the others fly on, as alone;
- a vehicle whose mission run cannot be built (a bad id: exit 2 before anything flies) or
  fails to end is named in the log; the others end the mission as usual (they land), and
  then the host exits 1 rather than begin the next mission without it: systemd
  (Restart=on-failure) or the launcher, which names the process, restarts it whole;
- a crash of the process itself (a fault in a compiled kernel, the OOM killer, SIGKILL)
  takes its vehicles down together: each one's token goes at once, so the coordinator
  drops each and the launcher's watch says "vehicle lost" for each. That is the price of
  one address space; a vehicle that must outlive its neighbours runs alone (--id N).
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading

from smc.launch import node
from smc.runtime import roles
from smc.runtime import zenoh_bus as zb
from smc.runtime.event_loop import EventLoop
from smc.runtime.service import Service


def run(service_class: type[Service], args, ids: tuple[int, ...]) -> int:
    """Host the vehicles `ids` of the service's role, mission after mission, until
    SIGTERM/SIGINT; exit codes as node.run's, and 1 if a vehicle failed (module doc)."""
    role = service_class.role
    host = roles.host_name(role, ids)
    _log_by_vehicle(role, ids)
    log = logging.getLogger(f"smc.{role}.{roles.ids_text(ids)}")
    if not roles.role(role).fleet:
        log.error("--id %s: %s runs one process per id; several vehicles in one process: "
                  "%s only", roles.ids_text(ids), role, ", ".join(roles.FLEET))
        return 2
    ready = node.prepare(service_class, args, log)
    if isinstance(ready, int):
        return ready
    mission, keys, cfg = ready
    outside = [i for i in ids if i >= mission.n_vehicles]
    if outside:
        log.error("--id %s: vehicle %s outside 0..%d of the scenario", roles.ids_text(ids),
                  roles.ids_text(tuple(outside)), mission.n_vehicles - 1)
        return 2
    stop, wake = threading.Event(), threading.Event()
    node.handle_signals(stop, wake)
    try:
        session = zb.open_session(cfg)
    except Exception as e:  # zenoh.ZError: endpoint down, bad credentials
        log.error("cannot open a Zenoh session: %s", e)
        return 3
    failed: list[int] = []
    with session:
        loop = EventLoop()
        last: float | None = None  # the start (wall_start) of the last mission run
        log.info("%s: hosting %d vehicles on one session and one loop", host, len(ids))
        while not stop.is_set() and not failed:
            try:
                runs = FleetRun(service_class, session, loop, args, ids, mission, keys,
                                after=last, wake=wake)
            except ValueError as e:
                log.error("%s", e)
                return 2
            except VehicleFailed as e:
                log.error("%s: exiting (1)", e)
                return 1
            node.between_missions()
            loop.run(wake)
            wake.clear()
            failed = runs.close(node.DRAIN_TIMEOUT, final=stop.is_set())
            last = runs.taken or last
    if failed:
        log.error("vehicle %s of %s failed (above): exiting (1) rather than fly the next "
                  "mission without it", roles.ids_text(tuple(failed)), host)
        return 1
    log.info("stopped")
    return 0


class VehicleFailed(RuntimeError):
    """A vehicle's mission run could not be built (not for a bad option: ValueError)."""


class FleetRun:
    """One mission run of every hosted vehicle: a node.MissionRun each, on the host's one
    session and loop, each with its own bus, clock, token and logger; over (`wake` set)
    once every one is over."""

    def __init__(self, service_class: type[Service], session, loop: EventLoop, args,
                 ids: tuple[int, ...], mission, keys, *, after: float | None,
                 wake: threading.Event):
        role = service_class.role
        all_over = _AllOver(len(ids), wake)
        self.runs: dict[int, node.MissionRun] = {}
        for i in ids:
            log = logging.getLogger(f"smc.{role}.{i}")
            try:
                self.runs[i] = node.MissionRun(service_class, session, loop, _of(args, i),
                                               mission, keys, log, after=after,
                                               wake=all_over)
            except ValueError:
                self._abandon()
                raise
            except Exception as e:
                log.exception("vehicle %d: cannot begin its mission run", i)
                self._abandon()
                raise VehicleFailed(f"vehicle {i} of {roles.host_name(role, ids)} could not "
                                    f"begin its mission run ({type(e).__name__}: {e})") from e

    @property
    def taken(self) -> float | None:
        """The start these runs began at (the same for all), None if none began."""
        return max((r.taken for r in self.runs.values() if r.taken is not None),
                   default=None)

    def close(self, drain_timeout: float, final: bool) -> list[int]:
        """Close every vehicle's run (node.MissionRun.close), one's failure not stopping
        the others' closing; returns the ids whose close failed."""
        failed = []
        for i, r in self.runs.items():
            try:
                r.close(drain_timeout, final)
            except Exception:
                r.log.exception("vehicle %d: its service failed to stop", i)
                failed.append(i)
        return failed

    def _abandon(self) -> None:
        """Withdraw what the runs built so far declared (tokens, subscriptions)."""
        for r in self.runs.values():
            r.closed = True
            r._token.close()
            r.bus.close()
            r.clock.cancel_all()


class _AllOver:
    """Stands for the loop's wake event to each vehicle's run: sets it once all are over."""

    def __init__(self, n: int, wake: threading.Event):
        self.left, self.wake = n, wake

    def set(self) -> None:
        self.left -= 1  # each run says it once (node.MissionRun._check), on the loop
        if self.left <= 0:
            self.wake.set()


def _of(args, ident: int) -> argparse.Namespace:
    """The options of vehicle `ident` alone: the host's, with its own --id."""
    return argparse.Namespace(**{**vars(args), "id": ident})


def _log_by_vehicle(role: str, ids: tuple[int, ...]) -> None:
    """Log lines as a process per vehicle's ("vehicle-sim[3]"), the host's own and Zenoh's
    as "vehicle-sim[0-15]"."""
    host = f"{role}[{roles.ids_text(ids)}]"
    mine = f"smc.{role}."

    def who(record: logging.LogRecord) -> bool:
        tail = record.name[len(mine):] if record.name.startswith(mine) else ""
        record.who = f"{role}[{tail}]" if tail.isdigit() else host
        return True

    handler = logging.StreamHandler(sys.stderr)
    handler.addFilter(who)
    logging.basicConfig(level=logging.INFO, handlers=[handler],
                        format="%(asctime)s %(who)s %(levelname)s %(message)s")
