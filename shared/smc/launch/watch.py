"""What the operator is told while a mission flies: named warnings from the coordinator's
MissionStatus, the services' Health reports and their liveliness tokens, each said once
when it begins (again if it comes back after clearing), all kept for the run's summary.

    subscribes  smc/<m>/health/**        Health (what each service turned away)
    reads       the station's MissionStatus list and liveliness set (smc.launch.station)

Warnings (mission time, in replan periods P of the scenario):
    coordinator silent  no MissionStatus for SILENT P
    replans behind      fewer than WARN of the replans due over the last WINDOW P
    vehicle lost        the token of what flies vehicle i gone (vehicle-sim i, or its
                        autopilot-bridge), or i left the coordinator's live set
    service down        any other service's token gone
    start refused       a service turned the MissionStart away
    flood               a service turning away or dropping FLOOD_RATE messages per second
    rejected            a service turned away messages for another reason (once a reason)
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

from smc.messages import Health, MissionStatus
from smc.runtime import roles
from smc.runtime.bus import Bus, Keys, key_id

WARN = 0.8  # fraction of the due replans below which they are behind (sustained)
WINDOW = 20  # replan periods over which the replan rate is judged
SILENT = 3  # replan periods without a MissionStatus
FLOOD_RATE = 50.0  # turned away or dropped by one service per mission second
FLOOD_REASONS = ("not a valid message", "dropped, queue full")


@dataclass(frozen=True)
class Warning:
    name: str  # one of the names in the module docstring
    subject: str  # what it is about: a process, a vehicle, a reason
    t: float  # mission time it began
    detail: str

    def __str__(self) -> str:
        return f"t={self.t:.0f} s: {self.name}: {self.detail}"


class Watch:
    """Feeds on the station's bus; `check(t, status, alive)` from the launcher's thread
    returns the warnings that began since the last call (and keeps every one in `said`)."""

    def __init__(self, bus: Bus, keys: Keys, n_vehicles: int, replan_period: float,
                 autopilot: str = "sim"):
        self.keys, self.n, self.period = keys, n_vehicles, replan_period
        self.autopilot = autopilot
        self.said: list[Warning] = []
        self._active: set[tuple[str, str]] = set()
        self._health: dict[str, list[Health]] = {}  # process -> its last two reports
        self._lock = threading.Lock()
        bus.subscribe(keys.health(), Health, self._on_health)

    def _on_health(self, key: str, msg: Health) -> None:
        role = key.split("/")[-2]
        ident = key_id(key, -1)
        if role not in roles.BY_NAME or ident is None or msg.role != role or msg.ident != ident:
            return  # a report on a key that is not its own is not believed
        with self._lock:
            name = roles.process_name(role, ident)
            self._health[name] = (self._health.get(name, []) + [msg])[-2:]

    def check(self, t: float, status: list[MissionStatus], alive: set[str]) -> list[Warning]:
        found = {(w.name, w.subject): w for w in self._conditions(t, status, alive)}
        new = [w for k, w in found.items() if k not in self._active]
        self._active = set(found)
        self.said += new
        return new

    # -- the conditions --------------------------------------------------------------------
    def _conditions(self, t: float, status: list[MissionStatus], alive: set[str]):
        yield from self._coordinator(t, status)
        yield from self._tokens(t, status, alive)
        with self._lock:
            reports = {name: list(h) for name, h in self._health.items()}
        for name, hs in reports.items():
            yield from self._rejections(t, name, hs)

    def _coordinator(self, t: float, status: list[MissionStatus]):
        last = status[-1] if status else None
        if t > SILENT * self.period and (last is None or t - last.t > SILENT * self.period):
            since = "the start" if last is None else f"t={last.t:.0f} s"
            yield Warning("coordinator silent", "coordinator", t,
                          f"no mission status since {since}")
            return
        if last is None or last.t < WINDOW * self.period:
            return
        then = next((s for s in reversed(status) if s.t <= last.t - WINDOW * self.period),
                    None)
        if then is None:
            return
        due = (last.t - then.t) / self.period
        got = last.replans - then.replans
        if got < WARN * due:
            yield Warning("replans behind", "coordinator", t,
                          f"{got} of {due:.0f} replans in the last {last.t - then.t:.0f} s")

    def _tokens(self, t: float, status: list[MissionStatus], alive: set[str]):
        live = set(status[-1].live) if status else None
        for role, ident in roles.services(self.n, self.autopilot):
            name = roles.process_name(role, ident)
            if self.keys.alive(role, ident) in alive:
                continue
            if roles.flies(role):
                yield Warning("vehicle lost", f"vehicle {ident}", t, f"{name} is gone")
            else:
                yield Warning("service down", name, t, f"{name} is gone")
        if live is not None and t > SILENT * self.period:
            for i in range(self.n):
                if i not in live and self.keys.alive(roles.flier(self.autopilot), i) in alive:
                    yield Warning("vehicle lost", f"vehicle {i}", t,
                                  f"the coordinator has no fresh state of vehicle {i}")

    def _rejections(self, t: float, name: str, hs: list[Health]):
        now = hs[-1]
        before = hs[0] if len(hs) > 1 else None
        for reason, n in now.rejected.items():
            if reason.startswith("MissionStart:"):
                yield Warning("start refused", name, t, f"{name}: {reason} ({n})")
            elif reason.endswith(FLOOD_REASONS):
                if before is not None and now.t > before.t:
                    rate = (n - before.rejected.get(reason, 0)) / (now.t - before.t)
                    if rate >= FLOOD_RATE:
                        yield Warning("flood", f"{name}: {reason}", t,
                                      f"{name}: {reason}, {rate:.0f} per mission second")
            else:
                yield Warning("rejected", f"{name}: {reason}", t, f"{name}: {reason} ({n})")


def summary_line(said: list[Warning]) -> str:
    """'replans behind (2x, first at t=12 s), flood (1x, ...)': what was said, by name."""
    by: dict[str, list[Warning]] = {}
    for w in said:
        by.setdefault(w.name, []).append(w)
    return ", ".join(f"{name} ({len(ws)}x, first at t={ws[0].t:.0f} s)"
                     for name, ws in by.items())

