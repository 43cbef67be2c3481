"""A whole mission's services on the in-process transport, in one process (`smc sim`).

The same service classes that run as Zenoh processes, wired to a seeded discrete-event
simulation: the recorder writes into memory, and any node can be killed and restarted at
a mission time (`Fault`), so a mission with faults is a pure function of its seed and its
fault schedule: a failing one is a bug report anyone can replay.

A restart is what smc/launch/node.py does for a late joiner: a new bus and clock, the
service's class (`smc_services.service_class`: subscriptions, then the liveliness token),
the mission's run given to its checkpoints, and start() at once, since mission time 0
has passed; the service restores its checkpoint there. Checkpoints live in
`SimulatedMission.checkpoints`, a dict of bytes by process name that the mission owns, so
one survives its node's kill; they go through the same encoding and checks as the files
(smc/runtime/checkpoint.py). A restarted recorder writes on into the same `MemorySink`, as
`smc export` reads the segments of an MCAP log in order as one log.
"""

from __future__ import annotations

import gc
import logging
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from smc.mission import Mission
from smc.runtime import roles
from smc.runtime.bus import Keys
from smc.runtime.checkpoint import Checkpoints
from smc.runtime.inproc import InProcBus, SimClock, Simulation
from smc.runtime.service import Context, Service
from smc_services import service_class
from smc_services.recorder import MemorySink

RUN = 0.0  # the mission's run in its checkpoints: the start on the simulated clock


@dataclass(frozen=True)
class Fault:
    """At mission time t, kill or restart one service node (role, id), or withdraw its
    liveliness token while it runs on ("unseen")."""

    t: float
    action: str  # "kill" | "restart" | "unseen"
    role: str
    ident: int = 0

    def __post_init__(self) -> None:
        if self.action not in ("kill", "restart", "unseen"):
            raise ValueError(f"fault action {self.action!r}: expected 'kill', 'restart' or "
                             "'unseen'")
        if self.role not in roles.SERVICES:
            raise ValueError(f"fault role {self.role!r}: expected one of "
                             f"{', '.join(roles.SERVICES)}")
        if not self.t > 0:
            raise ValueError(f"fault at t={self.t}: expected a time after the start")


@dataclass
class Node:
    service: Service
    bus: InProcBus
    clock: SimClock
    state: Checkpoints | None = None


@dataclass
class SimulatedMission:
    mission: Mission
    sim: Simulation
    keys: Keys
    # process name -> its last checkpoint (bytes); None: services run without checkpoints
    checkpoints: dict[str, bytes] | None = None
    nodes: dict[tuple[str, int], Node] = field(default_factory=dict)
    options: dict[tuple[str, int], dict] = field(default_factory=dict)  # kept for a restart
    run: float | None = None  # set at the go (start)
    sink: MemorySink | None = None  # the recorder's log; outlives the recorder

    def add(self, role: str, ident: int = 0, **options) -> Node:
        """Create a service node (subscriptions, then its liveliness token)."""
        bus, clock = self.sim.node()
        log = logging.getLogger(f"smc.{role}.{ident}")
        state = None
        if self.checkpoints is not None:
            state = Checkpoints(self.checkpoints, roles.process_name(role, ident), role,
                                self.keys.mission, log=log)
            state.run = self.run
        ctx = Context(bus, clock, self.keys, self.mission, ident=ident, options=options,
                      log=log, state=state)
        svc = service_class(role)(ctx)
        bus.declare_alive(self.keys.alive(role, ident))
        self.options[(role, ident)] = options
        node = self.nodes[(role, ident)] = Node(svc, bus, clock, state)
        return node

    def start(self) -> None:
        """The go, at mission time 0: the run known to every checkpoint, then each
        service's start() as an event of its own, in the order the nodes were added."""
        self.run = RUN
        for node in self.nodes.values():
            if node.state is not None:
                node.state.run = self.run
            self.sim.schedule(0.0, node.service.start)

    def kill(self, role: str, ident: int = 0) -> None:
        """Crash a node: its timers stop, its subscriptions and liveliness vanish; its
        checkpoint stays."""
        node = self.nodes.pop((role, ident))
        node.clock.close()
        node.bus.close()

    def unseen(self, role: str, ident: int = 0) -> None:
        """A node's liveliness token gone while it runs on: what Zenoh 1.10's routers may
        do to a token across a link that came back (tests/test_hosts.py)."""
        self.nodes[(role, ident)].bus.withdraw_alive(self.keys.alive(role, ident))

    def restart(self, role: str, ident: int = 0) -> Node:
        """Bring a killed node back as a late joiner: created anew (same options), then
        started now, after what is already due; it restores its checkpoint in start()."""
        if (role, ident) in self.nodes:
            raise ValueError(f"{roles.process_name(role, ident)} is running: kill it first")
        if self.run is None:
            raise ValueError("the mission has not started: nothing to restart into")
        node = self.add(role, ident, **self.options.get((role, ident), {}))
        self.sim.schedule(self.sim.t, node.service.start)
        return node

    def schedule(self, faults: Iterable[Fault]) -> None:
        """Each fault as an event at its mission time (after what is due then already)."""
        for f in faults:
            self.sim.schedule(f.t, getattr(self, f.action), f.role, f.ident)

    def run_until(self, t: float, progress: Callable[[float], None] | None = None,
                  step: float = 10.0, freeze: bool = False) -> None:
        """Run to mission time t in steps of `step` s, `progress` after each.

        freeze (a process that runs one simulation, as `smc sim`, after freeze_gc): what
        the run keeps is frozen out of the cyclic GC after each step too. The recorder's
        log grows by ~10^4 lists a second at 1,000 vehicles (the commands' samples), which
        full passes walked again and again, while no pass over a run found anything to
        collect. 1,000 vehicles, 30 s: the passes took 4.3 s; frozen every 10 s of the
        mission 3.3 s, every second (`smc sim`'s step) 1.4 s."""
        while self.sim.t < t:
            self.sim.run_until(min(t, self.sim.t + step))
            if freeze:
                gc.freeze()
            if progress is not None:
                progress(self.sim.t)

    def stop(self) -> None:
        for node in self.nodes.values():
            node.service.stop()
            node.clock.close()


def freeze_gc() -> None:
    """Everything the process has built so far (the imports, the services of a mission
    just built) lives as long as the run: move it out of the cyclic GC's passes
    (gc.freeze), which walked it again and again and cost a quarter of a 1,000-vehicle
    run's time (as smc.launch.node does for a service between missions). For a process
    that runs one simulation (`smc sim`); one that builds many would keep their garbage.
    Nothing is collected first: `smc sim` runs its start-up with the GC off (missions.sim),
    and a collection here found 2,000-3,100 unreachable objects of 130,000-160,000
    (bimodal, search, crowded) for 50-140 ms of start-up; they stay, frozen with the rest.
    The GC is on again after this (and the run's own keep is frozen as it goes:
    SimulatedMission.run_until's freeze).
    """
    gc.freeze()
    gc.enable()


def build(mission: Mission, mission_name: str = "sim", faults: Iterable[Fault] = (),
          checkpoints: bool | None = None, viewer: dict | None = None) -> SimulatedMission:
    """Every service of the mission, started at mission time 0, and the faults scheduled.
    `checkpoints` (default: only when there are faults) gives every service its
    checkpoint in memory. `viewer`: the options of a viewer service (its port) to add,
    the live view; pace the simulation (`sim.pace`) for it to be watched."""
    faults = list(faults)
    if checkpoints is None:
        checkpoints = bool(faults)
    net = mission.scenario.network
    sim = Simulation(mission.seed, delay=net.delay, jitter=net.jitter, loss=net.loss)
    sm = SimulatedMission(mission, sim, Keys(mission_name),
                          checkpoints={} if checkpoints else None, sink=MemorySink())
    optional = ("viewer",) if viewer is not None else ()
    for role, ident in roles.services(mission.n_vehicles, optional=optional):
        sm.add(role, ident, **({"sink": sm.sink} if role == "recorder" else
                               viewer if role == "viewer" else {}))
    sm.start()
    sm.schedule(faults)
    return sm
