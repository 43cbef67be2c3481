"""Attacks a hostile or broken peer makes, replayed in process from a seed (issue: trust
boundaries). A rogue node on the in-process bus publishes on the real keys; the services'
real code must turn it away at its gate (smc.gates), count it, report it (Health), and keep
every vehicle inside its fence, flying the real coordinator's commands again within one
replan period of the attack's end.

`bimodal`, 2 vehicles, perfect network; the attack runs from T_ATTACK for DURATION s.
"""

from __future__ import annotations

import numpy as np
import pytest

from smc import gates, scenario
from smc.app.simulated import build
from smc.messages import Health, MissionStatus, TrajectoryCommand, TruePose, VehicleState
from smc.mission import Mission

SC = scenario.load("bimodal")
T_ATTACK, DURATION, END = 30.0, 20.0, 80.0


def flown(attack, period=0.1, seed=0):
    """A mission with attack(rogue_bus, keys, now) called every `period` s of the attack."""
    m = Mission.from_scenario(SC, vehicles=2, duration=120.0, seed=seed)
    sm = build(m)
    rogue, _ = sm.sim.node()
    n = int(round(DURATION / period))
    for k in range(n):
        t = T_ATTACK + k * period
        sm.sim.schedule(t, attack, rogue, sm.keys, t)
    sm.run_until(END)
    return m, sm


def truth(sm, vehicle):
    return np.array([(msg.t, msg.x, msg.y) for _, _, msg in sm.sink.messages
                     if isinstance(msg, TruePose) and msg.vehicle == vehicle])


def assert_inside_the_fence_all_along(m, sm):
    fence = m.vehicle_fence
    for v in range(m.n_vehicles):
        p = truth(sm, v)
        assert len(p) > 0.9 * END * SC.vehicle_sim.state_rate
        assert fence.contains(p[:, 1], p[:, 2]).all(), f"vehicle {v} left its fence"


def health(sm, role, ident=0) -> Health | None:
    last = None
    for _, _, msg in sm.sink.messages:
        if isinstance(msg, Health) and (msg.role, msg.ident) == (role, ident):
            last = msg
    return last


def status(sm) -> list[MissionStatus]:
    return [msg for _, _, msg in sm.sink.messages if isinstance(msg, MissionStatus)]


def tracks_real_commands_after(sm, vehicle, t_end):
    """The vehicle's true pose stays within a few lengths of the real coordinator's latest
    command from one replan period after t_end on."""
    real = [msg for _, _, msg in sm.sink.messages if isinstance(msg, TrajectoryCommand)
            and msg.vehicle == vehicle and msg.issued > t_end]
    assert real, "the real coordinator never commanded the vehicle again"
    p = truth(sm, vehicle)
    after = p[p[:, 0] >= t_end + SC.mission.replan_period + SC.vehicle_sim.latency + 0.2]
    cmds = {round(c.issued, 6): c for c in real}
    errors = []
    for t, x, y in after:
        c = max((c for c in cmds.values() if c.issued + SC.vehicle_sim.latency <= t),
                key=lambda c: c.issued, default=None)
        if c is None or not c.t[0] <= t <= c.t[-1]:
            continue
        errors.append(np.hypot(np.interp(t, c.t, c.x) - x, np.interp(t, c.t, c.y) - y))
    assert errors and np.percentile(errors, 95) < 5.0, np.percentile(errors, 95)


def test_a_future_dated_state_is_turned_away_and_the_vehicle_flies_on():
    """t = 9.9e8 on vehicle 1's own key (a bad clock, or a forger) used to become the
    coordinator's newest state for good; it planned from (-7777, -7777) ever after."""
    def attack(bus, keys, now):
        bus.publish(keys.state(1), VehicleState(vehicle=1, t=9.9e8, x=-7777.0, y=-7777.0,
                                                z=75.0, heading=0.0, speed=5.0, turn_rate=0.0))

    m, sm = flown(attack)
    coord = sm.nodes[("coordinator", 0)].service
    assert coord.latest[1].t <= END  # never the forged one
    counts = coord.ctx.rejections.by_reason()
    assert counts == {f"VehicleState: {gates.FUTURE}": 200}
    h = health(sm, "coordinator")
    assert h is not None and h.rejected[f"VehicleState: {gates.FUTURE}"] >= 190
    assert h.keys == {sm.keys.state(1): h.rejected[f"VehicleState: {gates.FUTURE}"]}
    assert status(sm)[-1].rejected == 200  # the status says so too
    assert_inside_the_fence_all_along(m, sm)
    tracks_real_commands_after(sm, 1, T_ATTACK + DURATION)


def test_a_state_far_outside_the_fence_is_turned_away():
    def attack(bus, keys, now):
        bus.publish(keys.state(1), VehicleState(vehicle=1, t=now, x=-7777.0, y=-7777.0,
                                                z=75.0, heading=0.0, speed=5.0, turn_rate=0.0))

    m, sm = flown(attack)
    coord = sm.nodes[("coordinator", 0)].service
    assert coord.ctx.rejections.by_reason() == {f"VehicleState: {gates.OUTSIDE}": 200}
    assert_inside_the_fence_all_along(m, sm)
    tracks_real_commands_after(sm, 1, T_ATTACK + DURATION)


def test_a_command_issued_in_the_future_does_not_latch():
    """issued = 1e8 used to make the vehicle refuse every real command after it."""
    def attack(bus, keys, now):
        t = [now + 0.1 * k for k in range(51)]
        bus.publish(keys.command(0), TrajectoryCommand(
            vehicle=0, seq=10**6, issued=1e8, t=t, x=[50.0] * 51, y=[50.0] * 51,
            heading=[0.0] * 51, speed=[5.0] * 51, turn_rate=[0.0] * 51, z=75.0))

    m, sm = flown(attack, period=1.0)
    vehicle = sm.nodes[("vehicle-sim", 0)].service
    assert vehicle.ctx.rejections.by_reason() == {f"TrajectoryCommand: {gates.FUTURE}": 20}
    assert health(sm, "vehicle-sim", 0).rejected == {f"TrajectoryCommand: {gates.FUTURE}": 20}
    assert vehicle.last_issued <= END
    assert_inside_the_fence_all_along(m, sm)
    tracks_real_commands_after(sm, 0, T_ATTACK + DURATION)


@pytest.mark.parametrize("where", ["outside", "inside"])
def test_forged_commands_never_take_a_vehicle_out_of_its_fence(where):
    """40 forged commands, each freshly stamped, used to fly vehicle 0 1,039 ft out of the
    region. Ones that leave the fence are refused; ones inside it (which the default
    profile cannot tell from the coordinator's: over Zenoh the secure profile's access
    control refuses them) may steer it, but only inside, and the coordinator takes it back
    once they stop."""
    heard = {}  # the attacker listens to vehicle 0's state and commands it from there

    def attack(bus, keys, now):
        if "listening" not in heard:
            heard["listening"] = True
            bus.subscribe(keys.state(0), VehicleState, lambda k, st: heard.update(st=st))
            return
        st = heard.get("st")
        if st is None:
            return
        if where == "outside":  # straight out, away from the region's centre, for 5 s
            h = float(np.arctan2(st.y - 100.0, st.x - 100.0))
        else:  # along a circle around the centre, well inside
            h = float(np.arctan2(st.y - 100.0, st.x - 100.0)) + np.pi / 2
        t = [now + 0.1 * k for k in range(51)]
        r = 10.0 * (np.array(t) - now)
        x = st.x + r * np.cos(h) if where == "outside" else 100 + 40 * np.cos(h + r / 40)
        y = st.y + r * np.sin(h) if where == "outside" else 100 + 40 * np.sin(h + r / 40)
        bus.publish(keys.command(0), TrajectoryCommand(
            vehicle=0, seq=10**6, issued=now + 0.001, t=t, x=x.tolist(), y=y.tolist(),
            heading=[h] * 51, speed=[10.0] * 51, turn_rate=[0.0] * 51, z=75.0))

    m, sm = flown(attack, period=DURATION / 40)
    vehicle = sm.nodes[("vehicle-sim", 0)].service
    counts = vehicle.ctx.rejections.by_reason()
    if where == "outside":  # those that stay inside steer it, up to the fence's edge
        assert list(counts) == [f"TrajectoryCommand: {gates.LEAVES_FENCE}"]
        assert 10 <= counts[f"TrajectoryCommand: {gates.LEAVES_FENCE}"] <= 40
    else:
        assert counts == {}
    assert_inside_the_fence_all_along(m, sm)
    tracks_real_commands_after(sm, 0, T_ATTACK + DURATION)


def test_a_vehicle_with_no_command_loiters_inside_its_fence():
    """No coordinator at all: a vehicle flying out of the region at the start holds its
    velocity only while well inside its fence, then loiters there."""
    m = Mission.from_scenario(SC, vehicles=1, duration=120.0)
    sm = build(m)
    sm.kill("coordinator")
    sm.run_until(60.0)
    v = sm.nodes[("vehicle-sim", 0)].service
    assert v.mode == "loiter" and v.inner.contains(*v.hold)
    assert_inside_the_fence_all_along_for(m, sm, until=60.0)


def assert_inside_the_fence_all_along_for(m, sm, until):
    p = truth(sm, 0)
    assert p[-1, 0] >= until - 0.2
    assert m.vehicle_fence.contains(p[:, 1], p[:, 2]).all()


def test_normal_missions_reject_nothing():
    m, sm = flown(lambda bus, keys, now: None)
    for node in sm.nodes.values():
        assert node.service.ctx.rejections.total == 0
    assert not any(isinstance(msg, Health) for _, _, msg in sm.sink.messages)
    assert status(sm) and not any(s.rejected for s in status(sm))


def test_forged_states_kept_as_evidence_are_no_part_of_the_exported_track():
    """Without a simulator's truth (a real autopilot's mission), trajectory.csv comes from
    the state estimates in the log: the forged ones, recorded as evidence, are left out by
    the same gate the coordinator used."""
    from smc.app.export import collect
    from smc.gates import Gates

    def attack(bus, keys, now):
        bus.publish(keys.state(1), VehicleState(vehicle=1, t=9.9e8, x=-7777.0, y=-7777.0,
                                                z=75.0, heading=0.0, speed=5.0, turn_rate=0.0))

    m, sm = flown(attack)
    estimates = [r for r in sm.sink.messages if not isinstance(r[2], TruePose)]
    assert any(isinstance(msg, VehicleState) and msg.t > 1e8 for _, _, msg in estimates)
    tracks, _, _ = collect(estimates, Gates.of(m))
    a = tracks.by_vehicle[1]
    assert a[:, 0].max() <= END and a[:, 1].min() > -1000.0
    assert len(a) >= 0.95 * END * SC.vehicle_sim.state_rate


def test_a_forged_autopilot_report_never_reaches_the_mission_status():
    """On vehicle 1's key, one claiming to be vehicle 0's, and one stamped in the future."""
    from smc.messages import AutopilotReport

    def attack(bus, keys, now):
        for vehicle, t in ((0, now), (1, now + 1e6)):
            bus.publish(keys.autopilot(1), AutopilotReport(
                vehicle=vehicle, t=t, mode="offboard", armed=True, phase="engaged",
                last="forged"))

    m, sm = flown(attack)
    coord = sm.nodes[("coordinator", 0)].service
    assert coord.ctx.rejections.by_reason() == {
        "AutopilotReport: for another vehicle": 200, f"AutopilotReport: {gates.FUTURE}": 200}
    assert not any(s.autopilots for s in status(sm))


def test_a_forged_look_never_reaches_fusion():
    """A look claiming a footprint wider than the camera's, or a detection outside its
    view, is turned away by the gate fusion applies; a true look passes."""
    from smc.gates import Gates
    from smc.messages import Detection, Look

    m = Mission.from_scenario(scenario.load("search"), vehicles=1)
    g = Gates.of(m)
    ok = Look(vehicle=0, seq=1, t=10.0, x=100.0, y=100.0, radius=25.0,
              detections=[Detection(x=110.0, y=95.0, adversarial=False)])
    assert g.look(ok, 10.0) is None
    wide = Look(vehicle=0, seq=2, t=10.0, x=100.0, y=100.0, radius=1e6, detections=[])
    assert g.look(wide, 10.0) == "footprint larger than the camera's"
    far = Look(vehicle=0, seq=3, t=10.0, x=100.0, y=100.0, radius=25.0,
               detections=[Detection(x=100.0, y=400.0, adversarial=True)])
    assert g.look(far, 10.0) == "detection outside the view"
    assert g.look(Look(vehicle=0, seq=4, t=99.0, x=100.0, y=100.0, radius=25.0,
                       detections=[]), 10.0) == gates.FUTURE
