"""A mission's end, in process: every service honours the mission's duration (vehicles come
home and land then, not at T_f), and the log stops growing once they have landed."""

from __future__ import annotations

from smc import scenario
from smc.app.simulated import build
from smc.messages import TruePose, VehicleState
from smc.mission import Mission

SC = scenario.load("bimodal")  # T_f = 600 s


def test_a_shorter_mission_brings_the_vehicles_home_at_its_end_and_the_log_stops():
    m = Mission.from_scenario(SC, vehicles=2, duration=60.0)
    sm = build(m)
    sm.run_until(400.0)
    states = [s for _, _, s in sm.sink.messages if isinstance(s, VehicleState)]
    for v in (0, 1):
        mine = [s for s in states if s.vehicle == v]
        assert {s.mode for s in mine if s.t < 59.9} <= {"waiting", "tracking", "loiter"}
        assert [s.mode for s in mine if 60.05 < s.t < 61.0][0] == "rtl"
        landed = [s for s in mine if s.mode == "landed"]
        assert len(landed) == 1 and landed[0].t < 300.0  # its landing, then nothing
        poses = [p for _, _, p in sm.sink.messages if isinstance(p, TruePose) and p.vehicle == v]
        assert poses[-1].t <= landed[0].t + 0.1
    recorder = sm.nodes[("recorder", 0)].service
    assert recorder.after_landing > 2 * 2 * 10 * 50  # both vehicles, both kinds, 10 Hz


def test_a_forged_landing_cannot_silence_a_flying_vehicle_in_the_log():
    m = Mission.from_scenario(SC, vehicles=1, duration=120.0)
    sm = build(m)
    rogue, _ = sm.sim.node()
    sm.sim.schedule(30.0, rogue.publish, sm.keys.state(0), VehicleState(
        vehicle=0, t=30.0, x=100.0, y=100.0, z=0.0, heading=0.0, speed=0.0, turn_rate=0.0,
        mode="landed"))
    sm.run_until(60.0)
    poses = [p.t for _, _, p in sm.sink.messages if isinstance(p, TruePose)]
    assert max(poses) > 59.0 and len([t for t in poses if t > 30.0]) >= 290
