"""Pub/sub integration over Zenoh: real processes (router + every service) on loopback,
explicit endpoints on free ports, multicast scouting off. Every process a test starts is
stopped by the fixture, also when the test fails."""

import math

import msgspec
import numpy as np
import pytest

from smc import scenario
from smc.app.export import collect, commanded, tracking_error
from smc.launch import launcher
from smc.messages import (
    Look,
    MissionStatus,
    TargetBeliefs,
    TrajectoryCommand,
    TruePose,
    VehicleState,
)
from smc_services.recorder.mcap_log import read_mcap

pytestmark = pytest.mark.zenoh

# These check what the system does, not how fast (make bench): x10, which this 2-core
# machine keeps with two CPU-bound processes beside the suite. At x20 those starved the
# vehicle simulator for 70 ms of wall time (a 1.4 s gap in its states) and bunched a
# forger's paced puts at the router's per-key limiter, which dropped some before any gate.
SPEED = 10.0
# Tracking bound: a fifth of the camera footprint radius (R = 25 ft). Far below R, the
# footprint the vehicle actually sweeps is the one the planner meant; the autopilot's
# 0.25 s lag, 1 ft/s gusts and 0.5 ft estimate noise give a median near 0.6 ft.
TRACKING_P99 = 5.0


@pytest.fixture
def mission(tmp_path, request):
    duration = getattr(request, "param", 120.0)
    m = launcher.ProcessMission(scenario.load("bimodal"), tmp_path, vehicles=2, speed=SPEED,
                         duration=duration, mission="itest")
    try:
        m.bring_up(timeout=90)
        yield m
    finally:
        m.close()
        still = [p.name for p in m.launch.procs.values() if p.popen.poll() is None]
        assert not still, f"processes left running: {still}"


def kinds(messages):
    return {type(msg).__name__ for _, _, msg in messages}


def test_two_vehicles_fly_their_commands(mission):
    mission.start_mission()
    mission.fly_until(120.0)
    mission.close()
    assert all(p.popen.returncode == 0 for p in mission.launch.procs.values()), \
        {p.name: p.popen.returncode for p in mission.launch.procs.values()}
    sc, messages = read_mcap(mission.launch.mcap)
    # the log holds all of it
    assert {"VehicleState", "TruePose", "TrajectoryCommand", "Look", "TargetBeliefs",
            "MissionStatus", "MissionStart"} <= kinds(messages)
    tracks, commands, status = collect(messages)
    assert sorted(tracks.by_vehicle) == [0, 1]
    for v in (0, 1):
        t = tracks.by_vehicle[v][:, 0]
        assert t[-1] > 110.0 and np.diff(t).max() < 1.0  # a state every 0.1 s, no gaps
        issued = [c.issued for c in commands[v]]
        assert len(issued) > 100 and max(np.diff(issued)) < 2.0  # commanded every second
    # they fly them
    err = tracking_error(tracks, commanded(tracks, commands))
    for v in (0, 1):
        e = err[v][err[v][:, 0] > 5.0, 1]
        assert len(e) > 1000 and np.percentile(e, 99) < TRACKING_P99, np.percentile(e, 99)
    # phi falls
    phis = [(s.t, s.phi) for s in status if s.phi is not None]
    assert phis[-1][1] < 0.5 * [p for t, p in phis if t >= 10][0]
    # altitudes: the layers differ by at least the minimum separation, and are flown
    z = {v: np.median(tracks.by_vehicle[v][tracks.by_vehicle[v][:, 0] > 30, 3]) for v in (0, 1)}
    assert abs(z[0] - z[1]) >= sc.vehicles.min_vertical_separation
    assert status[-1].live == [0, 1]
    assert abs(status[-1].altitudes[0] - status[-1].altitudes[1]) >= 10.0


@pytest.mark.parametrize("mission", [80.0], indirect=True)
def test_killed_vehicle_is_dropped_and_the_other_keeps_covering(mission):
    mission.start_mission()
    mission.fly_until(35.0)
    t_kill = mission.kill("vehicle-sim-1")
    mission.fly_until(80.0)
    mission.close()
    survivors = {p.name: p.popen.returncode for p in mission.launch.procs.values()
                 if p.name != "vehicle-sim-1"}
    assert all(rc == 0 for rc in survivors.values()), survivors
    _, messages = read_mcap(mission.launch.mcap)
    status = [m for _, _, m in messages if isinstance(m, MissionStatus)]
    dropped = [s.t for s in status if s.t > t_kill and s.live == [0]]
    assert dropped and dropped[0] <= t_kill + 2.0, (t_kill, dropped[:3])
    assert all(s.live == [0] for s in status if s.t > t_kill + 2.0)
    cmds = [m for _, _, m in messages if isinstance(m, TrajectoryCommand)]
    assert not [c for c in cmds if c.vehicle == 1 and c.issued > t_kill + 2.0]
    after = [c.issued for c in cmds if c.vehicle == 0 and c.issued > t_kill + 2.0]
    assert len(after) > 30 and max(after) > 75.0
    poses = [m for _, _, m in messages if isinstance(m, TruePose) and m.vehicle == 0]
    late = [p for p in poses if p.t > t_kill + 5.0]
    assert late and min(p.speed for p in late) > 2.0  # still flying, not loitering
    phi = [(s.t, s.phi) for s in status if s.phi is not None]
    assert [p for t, p in phi if t > 78.0][0] < [p for t, p in phi if t > t_kill + 2.0][0]


@pytest.mark.parametrize("mission", [40.0], indirect=True)
def test_bad_messages_are_rejected_and_nothing_crashes(mission):
    mission.start_mission()
    mission.fly_until(8.0)
    k, put = mission.keys, mission.session.put
    put(k.command(0), b"\x00\xffnot msgpack")
    put(k.command(0), msgspec.msgpack.encode(  # a valid message of the wrong kind
        VehicleState(vehicle=0, t=1.0, x=1.0, y=2.0, z=3.0, heading=0.0, speed=1.0,
                     turn_rate=0.0)))
    put(k.state(1), msgspec.msgpack.encode(  # NaN where a state enters
        {"type": "vehicle_state/1", "vehicle": 1, "t": 9.0, "x": math.nan, "y": 0.0,
         "z": 0.0, "heading": 0.0, "speed": 1.0, "turn_rate": 0.0}))
    put(k.look(0), msgspec.msgpack.encode({"type": "look/1", "vehicle": "zero"}))
    put(k.targets(), b"")
    mission.fly_until(30.0)
    assert not mission.launch.dead()
    logs = {n: p.log.read_text() for n, p in mission.launch.procs.items()}
    assert "rejected an invalid TrajectoryCommand" in logs["vehicle-sim-0"]
    assert "rejected an invalid VehicleState" in logs["coordinator"]
    assert "rejected an invalid Look" in logs["fusion"]
    assert "rejected an invalid TargetBeliefs" in logs["coordinator"]
    assert "Traceback" not in "".join(logs.values())
    mission.close()
    _, messages = read_mcap(mission.launch.mcap)
    states = [m for _, _, m in messages if isinstance(m, VehicleState) and m.vehicle == 0]
    assert [s.mode for s in states if s.t > 20.0][-1] == "tracking"
    assert any(isinstance(m, Look) for _, _, m in messages)
    assert any(isinstance(m, TargetBeliefs) for _, _, m in messages)


@pytest.mark.parametrize("mission", [60.0], indirect=True)
def test_the_gates_and_the_fence_hold_against_a_plain_zenoh_peer(mission):
    """A peer that is not ours (the zenoh package alone, msgpack maps built by hand, as
    docs would let anyone) sends a state stamped 9.9e8 s at (-7777, -7777) on vehicle 1's
    key, a command issued at 1e8 and commands that fly vehicle 0 out of the region, from
    t = 10 s to 35 s. The real processes turn each away at their gate, report it (Health),
    and both vehicles stay inside their fence and fly the coordinator's commands again."""
    import time

    import zenoh

    from smc.mission import Mission
    from smc.runtime import rate_limits
    from smc.runtime import zenoh_bus as zb

    mission.start_mission()
    mission.fly_until(10.0)
    k = mission.keys
    enc = msgspec.msgpack.encode
    # paced within the router's per-key rate limit (smc.runtime.rate_limits: a faster
    # peer is cut at the router, tests/test_rate_limits.py), so every forged message
    # reaches the services and each must be turned away at their gates: 4 limits apart,
    # since two that reach a router held up for longer than gap - limit (the CPU shared
    # with busy processes) arrive together and it drops the second
    gap = 4.0 / (SPEED * rate_limits.HEADROOM / mission.scenario.mission.replan_period)
    with zenoh.open(zenoh.Config.from_json5(
            (mission.launch.client_config).read_text())) as peer:
        t0, sent = time.time(), 0
        while mission.mission_time() < 35.0 and time.time() - t0 < 30.0:
            now = mission.mission_time()
            ts = [now + 0.1 * i for i in range(51)]
            peer.put(k.state(1), enc({
                "type": "vehicle_state/1", "vehicle": 1, "t": 9.9e8, "x": -7777.0,
                "y": -7777.0, "z": 75.0, "heading": 0.0, "speed": 5.0, "turn_rate": 0.0}),
                encoding=zenoh.Encoding(zb.ENCODING))
            for issued, far in ((1e8, 0.0), (now, 2000.0)):
                peer.put(k.command(0), enc({
                    "type": "trajectory_command/1", "vehicle": 0, "seq": 10**6,
                    "issued": issued, "t": ts, "x": [100.0 + far * i / 50 for i in range(51)],
                    "y": [100.0] * 51, "heading": [0.0] * 51, "speed": [10.0] * 51,
                    "turn_rate": [0.0] * 51, "z": 75.0}))
                time.sleep(gap)
            sent += 1
    assert sent >= 20
    mission.fly_until(60.0)
    mission.close()
    assert all(p.popen.returncode == 0 for p in mission.launch.procs.values())
    sc, messages = read_mcap(mission.launch.mcap)
    health = {(m.role, m.ident): m for _, _, m in messages if type(m).__name__ == "Health"}
    coord = health[("coordinator", 0)].rejected
    # every forged state turned away; a loaded machine may also have made the inbox of
    # vehicle 1's key (8 deep) drop a sample, which is counted apart
    assert coord["VehicleState: stamped in the future"] == sent, (coord, sent)
    assert set(coord) <= {"VehicleState: stamped in the future",
                          "VehicleState: dropped, queue full"}, coord
    # commands are newest-wins: one of two put back to back may be superseded unseen
    h = health[("vehicle-sim", 0)]
    vehicle = h.rejected
    assert set(vehicle) == {"TrajectoryCommand: stamped in the future",
                            "TrajectoryCommand: would leave the fence"}, vehicle
    assert sum(vehicle.values()) + h.superseded.get("TrajectoryCommand", 0) >= 2 * sent, h
    fence = Mission.from_scenario(sc).vehicle_fence
    poses = [m for _, _, m in messages if isinstance(m, TruePose)]
    assert fence.contains([p.x for p in poses], [p.y for p in poses]).all()
    # (the log also holds the forged states, as evidence: t = 9.9e8)
    states = [m for _, _, m in messages if isinstance(m, VehicleState) and 40.0 < m.t <= 60.0]
    assert {s.mode for s in states} == {"tracking"}
    assert all(-100 < s.x < 300 and -100 < s.y < 300 for s in states), \
        [(s.vehicle, round(s.t, 1), round(s.x), round(s.y)) for s in states
         if not (-100 < s.x < 300 and -100 < s.y < 300)][:5]
