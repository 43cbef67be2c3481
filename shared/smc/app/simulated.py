"""A whole mission's services on the in-process transport, in one process (`smc sim`).

The same service classes that run as Zenoh processes, wired to a seeded discrete-event
simulation: the recorder writes into memory, and any node can be killed or restarted to
replay a fault from a seed.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field

from smc.mission import Mission
from smc.runtime import roles
from smc.runtime.bus import Keys
from smc.runtime.inproc import InProcBus, SimClock, Simulation
from smc.runtime.service import Context, Service
from smc_services import registry
from smc_services.recorder import MemorySink


@dataclass
class Node:
    service: Service
    bus: InProcBus
    clock: SimClock


@dataclass
class SimulatedMission:
    mission: Mission
    sim: Simulation
    keys: Keys
    nodes: dict[tuple[str, int], Node] = field(default_factory=dict)

    @property
    def sink(self):
        return self.nodes[("recorder", 0)].service.sink

    def add(self, role: str, ident: int = 0, **options) -> Node:
        """Create a service node (subscriptions, then its liveliness token)."""
        bus, clock = self.sim.node()
        log = logging.getLogger(f"smc.{role}.{ident}")
        ctx = Context(bus, clock, self.keys, self.mission, ident=ident, options=options, log=log)
        svc = registry()[role](ctx)
        bus.declare_alive(self.keys.alive(role, ident))
        node = self.nodes[(role, ident)] = Node(svc, bus, clock)
        return node

    def kill(self, role: str, ident: int = 0) -> None:
        """Crash a node: its timers stop, its subscriptions and liveliness vanish."""
        node = self.nodes.pop((role, ident))
        node.clock.close()
        node.bus.close()

    def run_until(self, t: float, progress: Callable[[float], None] | None = None,
                  step: float = 10.0) -> None:
        while self.sim.t < t:
            self.sim.run_until(min(t, self.sim.t + step))
            if progress is not None:
                progress(self.sim.t)

    def stop(self) -> None:
        for node in self.nodes.values():
            node.service.stop()
            node.clock.close()


def build(mission: Mission, mission_name: str = "sim") -> SimulatedMission:
    """Every service of the mission, started at mission time 0."""
    net = mission.scenario.network
    sim = Simulation(mission.seed, delay=net.delay, jitter=net.jitter, loss=net.loss)
    sm = SimulatedMission(mission, sim, Keys(mission_name))
    for role, ident in roles.services(mission.n_vehicles):
        sm.add(role, ident, **({"sink": MemorySink()} if role == "recorder" else {}))
    for node in list(sm.nodes.values()):
        sim.schedule(0.0, node.service.start)
    return sm
