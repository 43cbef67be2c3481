"""A fleet of 1,000 vehicles in one process: the services on the in-process bus (what
`smc sim` runs), every vehicle simulated, planned, commanded and recorded."""

from __future__ import annotations

from collections import Counter

from smc import scenario
from smc.app.simulated import build
from smc.messages import MissionStatus
from smc.mission import Mission


def test_a_thousand_vehicles_fly_in_one_process():
    m = Mission.from_scenario(scenario.load("bimodal"), vehicles=1000, duration=3.0)
    sm = build(m)
    sm.run_until(3.0)
    states = Counter(key for _, key, _ in sm.sink.messages if key.endswith("/state"))
    commands = Counter(key for _, key, _ in sm.sink.messages if key.endswith("/command"))
    status = [msg for _, _, msg in sm.sink.messages if isinstance(msg, MissionStatus)]
    sm.stop()
    assert len(states) == 1000 and min(states.values()) >= 20  # 10 Hz for 3 s, each
    assert len(commands) == 1000  # every vehicle was planned and commanded
    assert status and len(status[-1].live) == 1000
    assert len(set(status[-1].altitudes)) < 1000  # the layers are shared
