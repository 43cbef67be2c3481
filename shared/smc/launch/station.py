"""The ground station of a mission, on the Bus: it watches liveliness and mission status,
announces mission time 0 (MissionStart: a wall-clock start and a speed shared by every
service) and answers late joiners' queries for it. The launcher (`smc run`) and `smc start`
run it over Zenoh (`ZenohStation`); on the in-process bus it runs like any service.

    subscribes  smc/<m>/coordinator/status        MissionStatus
                liveliness smc/<m>/alive/**        who is up
    publishes   smc/<m>/mission/start             MissionStart, once
    answers     smc/<m>/mission/start             the MissionStart, to late joiners
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from smc.messages import MissionStart, MissionStatus
from smc.runtime import zenoh_bus as zb
from smc.runtime.bus import Bus, Keys

START_LEAD = 0.5  # s between the announcement and mission time 0


class Station:
    """Handlers run on the bus's loop; the launcher's thread reads what they keep, so that
    is behind a lock."""

    def __init__(self, bus: Bus, mission: str, wall: Callable[[], float] = time.time):
        self.bus, self.mission, self.keys = bus, mission, Keys(mission)
        self.wall = wall
        self.alive: set[str] = set()
        self.status: list[MissionStatus] = []
        self.wall_start: float | None = None
        self.speed = 1.0
        self._start: MissionStart | None = None
        self.running: MissionStart | None = None  # a start another station announced
        self._lock = threading.Lock()
        bus.watch_alive(self.keys.alive_all(), self._on_alive)
        bus.subscribe(self.keys.status(), MissionStatus, self._on_status)
        bus.declare_queryable(self.keys.start(), lambda _key: self._start)

    def ask_started(self) -> None:
        """Ask whether another station already started this mission (its answer comes
        to `running`)."""
        self.bus.query(self.keys.start(), MissionStart, self._on_started)

    def _on_started(self, _key: str, msg: MissionStart) -> None:
        if msg.mission == self.mission:
            with self._lock:
                self.running = msg

    def missing(self, want: set[str]) -> set[str]:
        with self._lock:
            return want - self.alive

    def start_mission(self, speed: float, duration: float) -> None:
        """Announce mission time 0, START_LEAD seconds from now, to every service."""
        self.speed = speed
        self.wall_start = self.wall() + START_LEAD
        self._start = MissionStart(mission=self.mission, wall_start=self.wall_start,
                                   speed=speed, duration=duration)
        self.bus.publish(self.keys.start(), self._start)

    def mission_time(self) -> float:
        if self.wall_start is None:
            return 0.0
        return max(0.0, (self.wall() - self.wall_start) * self.speed)

    def _on_alive(self, key: str, alive: bool) -> None:
        with self._lock:
            if alive:
                self.alive.add(key)
            else:
                self.alive.discard(key)

    def _on_status(self, _key: str, msg: MissionStatus) -> None:
        with self._lock:
            self.status.append(msg)


class ZenohStation(Station):
    """A Station over its own Zenoh session, its loop on a thread of its own."""

    def __init__(self, zenoh_config, mission: str):
        self.session = zb.open_session(zenoh_config)
        self._loop, self._stop = zb.EventLoop(), threading.Event()
        self._thread = threading.Thread(target=self._loop.run, args=(self._stop,),
                                        name="station", daemon=True)
        super().__init__(zb.ZenohBus(self.session, self._loop), mission)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.bus.close()
        self.session.close()
