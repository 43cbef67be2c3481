"""What every service is given (`Context`) and the shape of a service (`Service`).

A service declares its subscriptions in __init__, and its timers in start(), which the
transport calls at mission time 0 (DESIGN.md: subscribers first, then the liveliness token,
then the go from the launcher); a process (re)started after mission time 0 gets start()
at once. A service with state worth keeping restores it in start() (`Context.restore`) and
saves it as it goes (`Context.checkpoint`): into a file with a state folder (`smc service
--state DIR`), into memory in the in-process simulator when it may restart a node
(smc.app.simulated), the same checkpoint either way; both do nothing without one.

A mission ends at `Context.end` (its duration, or a stop's time); a service whose work goes
on after that (a vehicle flying home) says when it is done (`Service.finished`), and the
transport then stops it (a process then waits for the next mission: smc.launch.node).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from smc.gates import Gates
from smc.mission import Mission
from smc.runtime.bus import Bus, Clock, Handler, Keys
from smc.runtime.checkpoint import Checkpoints, Restored
from smc.runtime.health import HealthReporter, Rejections


@dataclass
class Context:
    bus: Bus
    clock: Clock
    keys: Keys
    mission: Mission
    ident: int = 0
    options: dict = field(default_factory=dict)  # service-specific (e.g. the recorder's path)
    log: logging.Logger = field(default_factory=lambda: logging.getLogger("smc"))
    state: Checkpoints | None = None  # this process's checkpoint (file or memory), if any
    # when the mission ends (mission s): the launcher's MissionStart says, within the
    # scenario's T_f; until it does, the mission model's (T_f, or smc sim --duration)
    duration: float | None = None
    run: float | None = None  # the mission run: its announced start (wall s), set at the go
    rejections: Rejections = field(init=False)
    gates: Gates = field(init=False)  # the plausibility gates of this mission (smc.gates)

    def __post_init__(self) -> None:
        self.rejections = Rejections(self.log)
        self.gates = Gates.of(self.mission)

    @property
    def end(self) -> float:
        """Mission time at which this mission ends: vehicles return and land then."""
        return self.mission.duration if self.duration is None else self.duration

    @property
    def over_by(self) -> float:
        """Mission time by which an ended mission is over for every service, whatever it
        waits for: the end, plus twice the time to cross the vehicle fence at v_max and
        descend from the top of the altitude band at the climb limit, plus 30 s (a vehicle
        that has not landed by then is not waited for)."""
        v = self.gates.fence.vertices
        across = float(np.hypot(*np.ptp(v, axis=0))) / self.mission.limits.v_max
        down = self.gates.z_range[1] / self.mission.scenario.vehicle_sim.climb_rate_max
        return self.end + 2.0 * (across + down) + 30.0

    def rng(self, role: str) -> np.random.Generator:
        """A generator seeded by (mission seed, role, id): reproducible and independent.
        After a restart (a checkpoint restored) the restart count joins the seed, so the
        new process does not replay the draws of the one before."""
        seed = [self.mission.seed, _role_code(role), self.ident]
        if self.state is not None and self.state.restarts:
            seed.append(self.state.restarts)
        return np.random.default_rng(seed)

    def restore(self) -> Restored | None:
        """This process's checkpoint of the running mission, or None: a clean start."""
        return self.state.load() if self.state is not None else None

    def checkpoint(self, data: dict) -> None:
        """Save the service's state (atomically; a failure is logged, never raised)."""
        if self.state is not None:
            self.state.save(self.clock.now(), data)


class Service:
    """Base of the services; `role` names it in keys, logs and the command line."""

    role: ClassVar[str] = ""

    def __init__(self, ctx: Context):
        self.ctx = ctx
        self.report_health = HealthReporter(ctx, self.role)  # call it from a timer

    def gated(self, gate, handler: Handler) -> Handler:
        """handler behind a plausibility gate (smc.gates): what fails is counted and
        dropped, never handled. gate(msg, now) returns None or the reason."""
        clock, reject = self.ctx.clock, self.ctx.rejections

        def on_message(key: str, msg) -> None:
            if not clock.running():  # before the go no time can be judged: nothing counts
                return
            reason = gate(msg, clock.now())
            if reason is None:
                handler(key, msg)
            else:
                reject(type(msg).__name__, key, reason)

        return on_message

    def start(self) -> None:
        """Mission time 0: declare timers here."""

    def finished(self) -> bool:
        """Once the mission has ended: is this service done with it? By default at once;
        one with work after the end (a vehicle to land) says when it is done."""
        return True

    def stop(self) -> None:
        """Clean shutdown (timers are cancelled by the transport)."""


def _role_code(role: str) -> int:
    return sum((i + 1) * ord(c) for i, c in enumerate(role))
