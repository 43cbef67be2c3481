"""The ground station of a mission, on the Bus: it watches liveliness and mission status,
announces mission time 0 (MissionStart: a wall-clock start and a speed shared by every
service) and answers late joiners' queries for it. The launcher (`smc run`) and `smc start`
run it over Zenoh (`ZenohStation`); on the in-process bus it runs like any service.

    subscribes  smc/<m>/coordinator/status        MissionStatus
                smc/<m>/mission/stop              MissionStop: the end of its mission
                liveliness smc/<m>/alive/**        who is up, who has left
    publishes   smc/<m>/mission/start             MissionStart, once
                smc/<m>/mission/stop              MissionStop (`smc stop`: stop_mission)
    answers     smc/<m>/mission/start             the MissionStart, to late joiners, until
                                                  its mission is stopped

Once its mission is stopped (`stopped`) a station answers no more, so that `smc start` may
start the next; the `smc start` that started it returns.
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from collections.abc import Callable

from smc.messages import MissionStart, MissionStatus, MissionStop
from smc.runtime import zenoh_bus as zb
from smc.runtime.bus import Bus, Keys
from smc.runtime.event_loop import EventLoop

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
        self.stopped: MissionStop | None = None  # the stop of this station's mission
        self.departures: Counter[str] = Counter()  # how often each token has vanished
        self._lock = threading.Lock()
        bus.watch_alive(self.keys.alive_all(), self._on_alive)
        bus.subscribe(self.keys.status(), MissionStatus, self._on_status)
        bus.subscribe(self.keys.stop(), MissionStop, self._on_stop)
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

    def present(self) -> dict[str, int]:
        """The liveliness keys up now, each with how often it has vanished so far (a mark
        for `left`)."""
        with self._lock:
            return {key: self.departures[key] for key in self.alive}

    def left(self, marks: dict[str, int]) -> set[str]:
        """Those of the marked keys (`present`) whose token has vanished since."""
        with self._lock:
            return {key for key, n in marks.items() if self.departures[key] > n}

    def start_mission(self, speed: float, duration: float) -> None:
        """Announce mission time 0, START_LEAD seconds from now, to every service."""
        self.speed = speed
        self.wall_start = self.wall() + START_LEAD
        self._start = MissionStart(mission=self.mission, wall_start=self.wall_start,
                                   speed=speed, duration=duration)
        self.bus.publish(self.keys.start(), self._start)

    def stop_mission(self, start: MissionStart) -> MissionStop:
        """Announce the end of the mission that `start` began, now (its mission time by
        that start's clock); every service ends it as at its duration's end."""
        t = max(0.0, (self.wall() - start.wall_start) * start.speed)
        stop = MissionStop(mission=self.mission, wall_start=start.wall_start, t=t)
        self.bus.publish(self.keys.stop(), stop)
        return stop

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
                self.departures[key] += 1

    def _on_stop(self, _key: str, msg: MissionStop) -> None:
        """The stop of this station's mission (one stamped for another start is not)."""
        with self._lock:
            if self._start is not None and (msg.mission, msg.wall_start) == \
                    (self.mission, self._start.wall_start):
                self.stopped, self._start = msg, None

    def _on_status(self, _key: str, msg: MissionStatus) -> None:
        with self._lock:
            self.status.append(msg)


class ZenohStation(Station):
    """A Station over its own Zenoh session, its loop on a thread of its own."""

    def __init__(self, zenoh_config, mission: str):
        self.session = zb.open_session(zenoh_config)
        self._loop, self._stop = EventLoop(), threading.Event()
        self._thread = threading.Thread(target=self._loop.run, args=(self._stop,),
                                        name="station", daemon=True)
        super().__init__(zb.ZenohBus(self.session, self._loop), mission)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.bus.close()
        self.session.close()
