"""The ground station on the in-process bus: the same code the launcher runs over Zenoh sees
liveliness and status, announces the start, and answers a late joiner's query for it."""

from __future__ import annotations

from smc.launch.station import START_LEAD, Station
from smc.messages import MissionStart, MissionStatus
from smc.runtime.bus import Keys
from smc.runtime.inproc import Simulation


def test_station_watches_announces_and_answers_late_joiners():
    sim = Simulation(0, delay=0.01)
    wall = [1000.0]
    station = Station(sim.node()[0], "m", wall=lambda: wall[0])
    keys = Keys("m")
    coordinator, _ = sim.node()
    coordinator.declare_alive(keys.alive("coordinator", 0))
    sim.run_until(0.1)
    assert station.missing({keys.alive("coordinator", 0), keys.alive("fusion", 0)}) == \
        {keys.alive("fusion", 0)}

    asked: list[MissionStart] = []
    joiner, _ = sim.node()
    joiner.query(keys.start(), MissionStart, lambda key, msg: asked.append(msg))
    sim.run_until(0.2)
    assert asked == []  # nothing announced yet: no reply

    heard: list[MissionStart] = []
    joiner.subscribe(keys.start(), MissionStart, lambda key, msg: heard.append(msg))
    station.start_mission(speed=20.0, duration=300.0)
    sim.run_until(0.3)
    assert [m.wall_start for m in heard] == [1000.0 + START_LEAD]
    joiner.query(keys.start(), MissionStart, lambda key, msg: asked.append(msg))
    sim.run_until(0.4)
    assert asked == heard  # a late joiner gets the same start

    wall[0] += START_LEAD + 2.0
    assert station.mission_time() == 40.0  # 2 wall seconds at x20
    coordinator.publish(keys.status(), MissionStatus(t=40.0, phi=0.5, live=[0], altitudes=[50.0],
                                                     replans=3))
    coordinator.close()
    sim.run_until(0.5)
    assert [s.replans for s in station.status] == [3]
    assert keys.alive("coordinator", 0) in station.missing({keys.alive("coordinator", 0)})
