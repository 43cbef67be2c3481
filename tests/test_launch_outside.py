"""Launch from outside the region: real vehicles take off at a launch point beyond the
search region and transit in. Allowed inside the vehicle fence; the boundary control of
eq. 31-32 brings each vehicle in, and none leaves its fence on the way."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest

from smc import scenario
from smc.app.simulated import build
from smc.messages import MissionStatus, TruePose
from smc.mission import Mission

END = 120.0


def launched_outside(points):
    sc = scenario.load("bimodal")
    start = [scenario.StartSpec(x=x, y=y, heading=h) for x, y, h in points]
    return msgspec.structs.replace(sc, vehicles=msgspec.structs.replace(sc.vehicles,
                                                                        start=start))


def flown(sc):
    """The mission, each vehicle's true (t, x, y), and phi at the end (eq. 2)."""
    m = Mission.from_scenario(sc, duration=END)
    sm = build(m)
    sm.run_until(END)
    phi = [msg.phi for _, _, msg in sm.sink.messages if isinstance(msg, MissionStatus)]
    return m, {v: np.array([(msg.t, msg.x, msg.y) for _, _, msg in sm.sink.messages
                            if isinstance(msg, TruePose) and msg.vehicle == v])
               for v in (0, 1)}, phi[-1]


def test_vehicles_launched_outside_the_region_fly_in_and_keep_their_fence():
    # 60 ft south-west and south-east of the 200 ft region, heading away from it
    m, paths, phi = flown(launched_outside([(-60.0, -60.0, -2.4), (260.0, -60.0, -0.8)]))
    assert not m.region.contains(-60.0, -60.0)
    for v in (0, 1):
        p = paths[v]
        assert m.vehicle_fence.contains(p[:, 1], p[:, 2]).all(), f"vehicle {v} left its fence"
        inside = m.region.contains(p[:, 1], p[:, 2])
        first = p[np.argmax(inside), 0]
        assert inside.any() and first < 40.0, (v, first)  # in within 40 s
    # and the team has covered the region about as well as one launched inside it (as
    # shipped) by the end: the transit costs a few tens of seconds of a 10-minute mission
    _, _, usual = flown(scenario.load("bimodal"))
    assert phi < 1.25 * usual, (phi, usual)


def test_a_launch_point_beyond_the_fence_is_refused_naming_it():
    with pytest.raises(scenario.ScenarioError, match=r"vehicles.start\[1\].*vehicle fence"):
        Mission.from_scenario(launched_outside([(-60.0, -60.0, 0.0), (900.0, 0.0, 0.0)]))
