"""The services' real code on the in-process transport: the vehicle simulator's autopilot
and failsafes, the coordinator's joins and leaves, determinism of a whole mission."""

import msgspec
import numpy as np
import pytest

from smc import scenario
from smc.app.simulated import build
from smc.messages import MissionStatus, TrajectoryCommand, TruePose, VehicleState
from smc.mission import Mission
from smc.runtime.bus import Keys
from smc.runtime.inproc import Simulation
from smc.runtime.service import Context
from smc_services.vehicle_sim import VehicleSim


def one_vehicle(flight_time=600.0, **sim_spec):
    sc = scenario.load("bimodal")
    sc = msgspec.structs.replace(
        sc, mission=msgspec.structs.replace(sc.mission, duration=flight_time),
        vehicle_sim=msgspec.structs.replace(sc.vehicle_sim, **sim_spec))
    mission = Mission.from_scenario(sc, vehicles=1)
    sim = Simulation()
    keys = Keys("t")
    bus, clock = sim.node()
    vs = VehicleSim(Context(bus, clock, keys, mission, ident=0))
    ground, gclock = sim.node()
    truth, states = [], []
    ground.subscribe(keys.truth(0), TruePose, lambda k, m: truth.append(m))
    ground.subscribe(keys.state(0), VehicleState, lambda k, m: states.append(m))
    sim.schedule(0.0, vs.start)
    return sim, vs, ground, gclock, keys, truth, states


def line_command(t0, x0, y0, speed=8.0, seq=0, z=75.0):
    t = t0 + 0.1 * np.arange(51)
    return TrajectoryCommand(vehicle=0, seq=seq, issued=t0, t=t.tolist(),
                             x=(x0 + speed * (t - t0)).tolist(), y=[y0] * 51,
                             heading=[0.0] * 51, speed=[speed] * 51, turn_rate=[0.0] * 51,
                             z=z)


def test_tracks_a_commanded_line_closely():
    sim, vs, ground, gclock, keys, truth, _ = one_vehicle()
    x0 = 20.0

    def command():
        t = sim.t
        ground.publish(keys.command(0), line_command(t, x0 + 8.0 * t, 20.0, seq=int(t)))

    gclock.every(1.0, command, first=0.0)
    sim.run_until(20.0)
    late = [p for p in truth if p.t >= 8.0]
    err = [np.hypot(p.x - (x0 + 8.0 * p.t), p.y - 20.0) for p in late]
    assert np.median(err) < 1.5 and max(err) < 4.0, (np.median(err), max(err))
    assert vs.mode == "tracking"
    assert abs(late[-1].z - 75.0) < 2.0  # climbed/descended to the commanded layer


def test_loiters_when_commands_stop_then_resumes():
    sim, vs, ground, gclock, keys, truth, states = one_vehicle()
    for t in range(5):
        sim.schedule(float(t), lambda t=t: ground.publish(
            keys.command(0), line_command(float(t), 20.0 + 8.0 * t, 20.0, seq=t)))
    sim.run_until(20.0)
    modes = [(s.t, s.mode) for s in states]
    first_loiter = next(t for t, m in modes if m == "loiter")
    # last command received at t = 4, timeout 2 s (+ one state period to notice)
    assert 6.0 <= first_loiter <= 6.2 + 1e-9
    held = [p for p in truth if p.t > first_loiter + 8.0]
    # holds within a few feet; residual speed is the 1 ft/s gusts being rejected
    assert np.ptp([p.x for p in held]) < 3.0 and max(p.speed for p in held) < 3.0
    ground.publish(keys.command(0), line_command(sim.t, held[-1].x, held[-1].y, seq=9))
    sim.run_until(21.5)  # one command only: tracking for command_timeout, then loiter again
    assert states[-1].mode == "tracking"


def test_returns_to_start_and_lands_when_flight_time_is_spent():
    sim, vs, ground, gclock, keys, truth, states = one_vehicle(flight_time=15.0)
    gclock.every(1.0, lambda: ground.publish(
        keys.command(0), line_command(sim.t, 20.0 + 8.0 * sim.t, 20.0, seq=int(sim.t))),
        first=0.0)
    sim.run_until(120.0)
    modes = [s.mode for s in states]
    assert "rtl" in modes and modes[-1] == "landed"
    home = (vs.home[0], vs.home[1])
    last = truth[-1]
    assert np.hypot(last.x - home[0], last.y - home[1]) < 3.0 and last.z == 0.0


def test_kinematic_limits_hold():
    sim, vs, ground, gclock, keys, truth, _ = one_vehicle(wind_speed=0.0, gust_sigma=0.0)
    # a command far off: the autopilot must not exceed its limits to catch up
    gclock.every(1.0, lambda: ground.publish(
        keys.command(0), line_command(sim.t, 150.0, 150.0, speed=10.0, seq=int(sim.t))),
        first=0.0)
    sim.run_until(30.0)
    spec = vs.spec
    speed = np.array([p.speed for p in truth])
    assert speed.max() <= spec.speed_max + 1e-6
    v = np.array([[p.speed * np.cos(p.heading), p.speed * np.sin(p.heading)] for p in truth])
    acc = np.linalg.norm(np.diff(v, axis=0), axis=1) / 0.1
    assert acc.max() <= spec.accel_max * 1.01


def stalled(clock, start, end):
    """clock.every as a timer of a process held up from `start` to `end` (mission s): the
    ticks due meanwhile do not fire; the first fires late, at `end` (smc.runtime's timers
    skip what they missed)."""
    every = clock.every

    def late_every(period, callback, **kw):
        held = []

        def tick():
            if start < clock.now() < end:
                if not held:
                    held.append(clock.call_at(end, callback))
                return
            callback()
        return every(period, tick, **kw)
    return late_every


@pytest.mark.parametrize("missed", [3, 6, 19, 21])
def test_a_late_simulator_reports_the_ticks_it_missed_one_period_at_a_time(missed):
    """Held up over `missed` state periods (a loaded machine; at x50 a period is 2 ms of
    wall time), the simulator flies on to now through each tick it missed and reports them
    all, stamped a period apart, in time order, sent at least 2 / HEADROOM of a period apart
    (the router's per-key limit drops samples closer than 1 / HEADROOM), and is on time
    again once those have gone, having flown what it would have flown on time (the same
    true poses); held up beyond the coordinator's stale_timeout (2 s: 20 periods), it
    flies straight on, those states lost (the late tick's own state is sent)."""
    from smc.runtime.rate_limits import HEADROOM
    from smc_services.vehicle_sim import SPACING

    sim, vs, ground, gclock, keys, truth, _ = one_vehicle()
    period = 1.0 / vs.spec.state_rate
    vs.ctx.clock.every = stalled(vs.ctx.clock, 10.05, 10.05 + missed * period)
    sent = []
    ground.subscribe(keys.state(0), VehicleState, lambda k, m: sent.append((gclock.now(), m.t)))
    caught_up = missed * period <= vs.ctx.mission.scenario.coordinator.stale_timeout
    # on time again once what waited has gone, SPACING apart while new ticks come
    drained = missed * SPACING / (1.0 - SPACING) if caught_up else 0.0
    t_end = 10.0 + (missed + 20) * period
    sim.run_until(t_end + (drained + 2) * period)
    stamps = np.array([t for _, t in sent if 10.0 <= t <= t_end + 1e-9])
    if caught_up:
        assert np.allclose(stamps, 10.0 + period * np.arange(missed + 21)), stamps  # every one
    else:
        assert len(stamps) == 21 + 1, stamps
    assert np.all(np.diff([t for _, t in sent]) > 0)  # in time order
    at = np.array([w for w, _ in sent])
    assert np.diff(at).min() >= 2 * period / HEADROOM - 1e-9
    back = 10.05 + (missed + drained + 1) * period
    assert all(abs(w - t) < 1e-9 for w, t in sent if w >= back)
    if caught_up:  # the same flight as on time: the same true poses, bit for bit
        on_time, _, _, _, _, poses, _ = one_vehicle()
        on_time.run_until(t_end + (drained + 2) * period)
        def flight(ps):
            return [(round(p.t, 9), p.x, p.y, p.z) for p in ps if p.t <= t_end + 1e-9]
        assert flight(truth) == flight(poses)


def test_a_simulator_reports_each_period_once_however_its_timer_is_late():
    """Its timer late by up to 1.4 periods at each tick for 58 s (a busy machine), and
    skipping the ticks it missed as smc.runtime's timers do: a state for every period, no
    more and no fewer, in time order (a mission's log counts the periods flown as kept)."""
    sim, vs, ground, gclock, keys, truth, _ = one_vehicle()
    period, clock = 1.0 / vs.spec.state_rate, vs.ctx.clock
    late = iter(np.random.default_rng(4).uniform(0.0, 1.4, 1000) * period)

    def jittered(p, callback, **kw):  # smc.runtime.event_loop.WallClock.every, late
        t0 = clock.now() + p

        def fire(k):
            callback()
            k_next = max(k + 1, int((clock.now() - t0) // p) + 1)
            t = t0 + k_next * p
            clock.call_at(t + (next(late) if t < 58.0 else 0.0), lambda: fire(k_next))

        clock.call_at(t0 + next(late), lambda: fire(0))

    clock.every = jittered
    sent = []
    ground.subscribe(keys.state(0), VehicleState, lambda k, m: sent.append(m.t))
    sim.run_until(60.5)  # on time from 58 s on
    t = np.array(sent)
    assert np.all(np.diff(t) > 0)
    assert len(t[t < 60.0 - 1e-9]) == round(60.0 / period)  # at 0, then each period


def test_a_host_too_busy_to_send_its_states_drops_the_old_ones_not_the_new():
    """Held up 1.5 s, then each state waiting to go out held up 0.3 s more (a host whose
    loop stays behind): no state goes out older than the coordinator's stale_timeout, they
    go in time order, and the newest keep coming (else the host falls ever further
    behind)."""
    sim, vs, ground, gclock, keys, truth, _ = one_vehicle()
    clock, stale = vs.ctx.clock, vs.ctx.mission.scenario.coordinator.stale_timeout
    clock.every = stalled(clock, 10.05, 11.55)
    call_at = clock.call_at
    clock.call_at = lambda t, cb: call_at(t + 0.3, cb)  # the outbox's turns, late
    sent = []
    ground.subscribe(keys.state(0), VehicleState, lambda k, m: sent.append((gclock.now(), m.t)))
    sim.run_until(30.0)
    at, t = np.array(sent).T
    assert np.all(np.diff(t) > 0)
    late = at - t
    assert late.max() <= stale + 0.3 + 1e-9 and late.max() > stale - 0.5  # it was behind
    assert t[-1] > 30.0 - stale - 0.4  # and is still sending what is new


@pytest.fixture(scope="module")
def bimodal2():
    return Mission.from_scenario(scenario.load("bimodal"), vehicles=2, duration=120.0)


def statuses(sm):
    return [m for _, _, m in sm.sink.messages if isinstance(m, MissionStatus)]


def test_leave_and_rejoin_within_two_seconds(bimodal2):
    sm = build(bimodal2)
    sm.run_until(30.0)
    sm.kill("vehicle-sim", 1)
    t_kill = sm.sim.t
    sm.run_until(50.0)
    st = statuses(sm)
    first_without = min(s.t for s in st if s.t > t_kill and 1 not in s.live)
    assert first_without - t_kill <= 2.0
    cmds = [m for _, _, m in sm.sink.messages if isinstance(m, TrajectoryCommand)]
    assert not [c for c in cmds if c.vehicle == 1 and t_kill + 1.0 < c.issued < 50.0]
    assert [c for c in cmds if c.vehicle == 0 and c.issued > 45.0]
    node = sm.add("vehicle-sim", 1)  # restart: it rejoins
    sm.sim.schedule(sm.sim.t, node.service.start)
    t_join = sm.sim.t
    sm.run_until(70.0)
    st = statuses(sm)
    first_with = min(s.t for s in st if s.t > t_join and 1 in s.live)
    assert first_with - t_join <= 2.0
    cmds = [m for _, _, m in sm.sink.messages if isinstance(m, TrajectoryCommand)]
    assert [c for c in cmds if c.vehicle == 1 and c.issued > t_join + 2.0]


def test_whole_mission_is_deterministic_for_a_seed(bimodal2):
    def run(seed):
        m = Mission.from_scenario(bimodal2.scenario, vehicles=2, duration=40.0, seed=seed)
        sm = build(m)
        sm.run_until(40.0)
        return [(t, k, msgspec.msgpack.encode(msg)) for t, k, msg in sm.sink.messages]

    a, b, c = run(3), run(3), run(4)
    assert a == b
    assert a != c


def test_phi_falls_and_layers_are_flown(bimodal2):
    sm = build(bimodal2)
    sm.run_until(120.0)
    st = statuses(sm)
    assert st[-1].phi < 0.5 * [s.phi for s in st if s.t >= 10][0]
    truth = [m for _, _, m in sm.sink.messages if isinstance(m, TruePose) and m.t > 60]
    z = {v: np.median([p.z for p in truth if p.vehicle == v]) for v in (0, 1)}
    assert abs(z[0] - z[1]) >= bimodal2.scenario.vehicles.min_vertical_separation


def test_short_horizons_still_command_to_the_plans_end():
    sc = scenario.load("bimodal")
    sc = msgspec.structs.replace(sc, mission=msgspec.structs.replace(
        sc.mission, dt=0.02, replan_period=0.05, horizon=0.05))
    sm = build(Mission.from_scenario(sc, vehicles=1, duration=5.0))
    sm.run_until(5.0)
    cmds = [m for _, _, m in sm.sink.messages if isinstance(m, TrajectoryCommand)]
    assert len(cmds) > 90  # every replan period, none rejected
    assert all(c.t[-1] == pytest.approx(c.issued + 0.04) for c in cmds)  # to the plan's end


def test_a_sensor_stops_looking_when_its_vehicle_is_gone(bimodal2):
    from smc.messages import Look

    sm = build(bimodal2)
    sm.run_until(20.0)
    sm.kill("vehicle-sim", 1)
    sm.run_until(40.0)
    looks = [m for _, _, m in sm.sink.messages if isinstance(m, Look) and m.vehicle == 1]
    assert looks and max(lk.t for lk in looks) <= 21.0


def test_a_timer_started_late_skips_the_ticks_it_missed():
    sim = Simulation()
    _, clock = sim.node()
    sim.run_until(5.0)
    ticks = []
    clock.every(1.0, lambda: ticks.append(sim.t), first=0.5)
    sim.run_until(8.0)
    assert ticks == [5.5, 6.5, 7.5]


def test_odd_beliefs_do_not_cost_the_coordinator_its_replans(bimodal2):
    from smc.messages import TargetBelief, TargetBeliefs

    sm = build(bimodal2)
    sm.run_until(5.0)
    pub, _ = sm.sim.node()
    odd = TargetBelief(track=7, x=50.0, y=50.0, cov=(0.0, 0.0, 0.0), p_detect=0.5,
                       p_adversarial=0.5, status="tentative", weight=1.0)
    pub.publish(sm.keys.targets(), TargetBeliefs(seq=99, t=5.0, tracks=[odd]))
    sm.run_until(10.0)
    late = [s for s in statuses(sm) if s.t > 6.0]
    assert len(late) >= 3 and late[-1].replans > 8


def test_a_command_already_over_never_replaces_the_active_one():
    sim, vs, ground, gclock, keys, truth, states = one_vehicle()
    gclock.every(1.0, lambda: ground.publish(
        keys.command(0), line_command(sim.t, 20.0 + 8.0 * sim.t, 20.0, seq=int(sim.t))),
        first=0.0)
    sim.run_until(10.0)
    ground.publish(keys.command(0), line_command(1.0, 0.0, 0.0, seq=999))  # t in [1, 6]
    sim.run_until(12.0)
    # turned away at the vehicle's gate (smc.gates), counted there
    assert vs.ctx.rejections.by_reason() == {"TrajectoryCommand: too old": 1}
    assert states[-1].mode == "tracking"


def test_a_command_older_than_the_one_in_effect_is_dropped_and_counted():
    """A reordering network: the command issued at 9.6 s comes after the one of 10 s."""
    sim, vs, ground, gclock, keys, truth, states = one_vehicle()
    sim.run_until(10.0)
    ground.publish(keys.command(0), line_command(10.0, 100.0, 20.0, seq=2))
    ground.publish(keys.command(0), line_command(9.6, 40.0, 60.0, seq=1))
    sim.run_until(12.0)
    assert vs.ctx.rejections.by_reason() == {
        "TrajectoryCommand: older than the command in effect": 1}
    assert vs.last_issued == 10.0


def test_the_sensor_looks_where_the_vehicle_is_believed_to_be_without_a_simulator():
    """A real autopilot's vehicle has no TruePose: the camera looks at the estimate."""
    from smc.messages import Look
    from smc_services.atr_sensor import AtrSensor

    mission = Mission.from_scenario(scenario.load("search"), vehicles=1)
    sim = Simulation()
    keys = Keys("t")
    bus, clock = sim.node()
    sensor = AtrSensor(Context(bus, clock, keys, mission, ident=0))
    ground, _ = sim.node()
    looks = []
    ground.subscribe(keys.look(0), Look, lambda k, m: looks.append(m))
    sim.schedule(0.0, sensor.start)
    for k in range(50):  # 5 s of states at 10 Hz flying east at 8 ft/s, no truth
        t = 0.1 * k
        sim.schedule(t, ground.publish, keys.state(0), VehicleState(
            vehicle=0, t=t, x=40.0 + 8.0 * t, y=60.0, z=75.0, heading=0.0, speed=8.0,
            turn_rate=0.0))
    sim.run_until(4.95)
    new = {m.seq: m for m in looks}
    assert sorted(new) == [0, 1, 2, 3]
    for m in new.values():  # at the newest state before the look
        assert m.y == 60.0 and abs(m.x - (40.0 + 8.0 * m.t)) <= 8.0 * 0.1 + 1e-9
    sim.run_until(8.0)  # the states stopped at 4.9 s: no looks once they are stale
    assert max(m.seq for m in looks) <= 4
