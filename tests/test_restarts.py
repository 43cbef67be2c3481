"""Kill and restart each kind of service at a seeded mission time, in one process.

The services' real code on the in-process bus (smc.app.simulated), with their checkpoints
in memory through the same encoding and checks as the files: a mission with a fault
schedule is a pure function of (seed, schedule), so what a restart keeps and what it loses
are asserted exactly, from the schedule and the bus, with no wall-clock window. (One
restart of real processes over Zenoh is in test_faults.py.)

`search` with 2 vehicles; the network is perfect (no delay), so a message is delivered at
the mission time it is sent. Each service is killed at T_KILL and restarted at T_BACK, both
off every timer's grid (states every 0.1 s from 0.1, looks every 1 s from 1, replans every
1 s from 0.1, fusion's repeats every 2 s), so nothing falls on either instant.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from smc import scenario
from smc.app.simulated import RUN, Fault, build
from smc.messages import (
    Look,
    MissionStatus,
    TargetBeliefs,
    TrajectoryCommand,
    TruePose,
    VehicleState,
)
from smc.mission import Mission
from smc.runtime.checkpoint import Checkpoints
from smc_services.fusion import tracker_for
from smc_services.vehicle_sim import CHECKPOINT_PERIOD

SEARCH = scenario.load("search")
T_F = 120.0  # the flight time: nobody returns or lands in these tests
END = 50.0
T_KILL, T_BACK = 30.05, 34.95
STATE_PERIOD = 1.0 / SEARCH.vehicle_sim.state_rate  # 0.1 s, the first at 0.1
LOOK_PERIOD = 1.0 / SEARCH.sensor.look_rate  # 1 s, the first at 1
REPLAN_PERIOD, FIRST_REPLAN = SEARCH.mission.replan_period, 0.1 * SEARCH.mission.replan_period
REPEATS = SEARCH.sensor.repeats  # each look is sent again with the next 2


def mission(seed=0, sc=SEARCH):
    return Mission.from_scenario(sc, vehicles=2, duration=T_F, seed=seed)


def down(role, ident=0, kill=T_KILL, back=T_BACK):
    return [Fault(kill, "kill", role, ident), Fault(back, "restart", role, ident)]


def ticks(first, period, after, before):
    """The times first + k period of a timer (as SimClock computes them) in (after, before)."""
    ks = range(max(0, math.floor((after - first) / period)),
               math.ceil((before - first) / period) + 1)
    return [first + k * period for k in ks if after < first + k * period < before]


def received(sm, kind, after=-math.inf, before=math.inf, **match):
    """(delivery time, message) of a kind that the recorder got in (after, before)."""
    return [(t, m) for t, _, m in sm.sink.messages if isinstance(m, kind)
            and after < t < before and all(getattr(m, k) == v for k, v in match.items())]


def encoded(messages):
    return [(t, k, msgspec.msgpack.encode(m)) for t, k, m in messages]


def saved_at(sm, t, name, role):
    """The checkpoint `name` held at mission time t (after what happens then), decoded
    through the same class a restart uses."""
    sm.run_until(t)
    ck = Checkpoints(dict(sm.checkpoints), name, role, sm.keys.mission)
    ck.run = RUN
    return ck.load()


@pytest.fixture(scope="module")
def faultless():
    """The same mission with no fault (and its checkpoints kept, which changes nothing)."""
    sm = build(mission(), checkpoints=True)
    sm.run_until(END)
    return sm


def same_until(sm, ref, t):
    """Everything up to t is what the faultless mission did."""
    mine = encoded([e for e in sm.sink.messages if e[0] <= t])
    theirs = encoded([e for e in ref.sink.messages if e[0] <= t])
    assert mine == theirs and len(mine) > 1000


# -- each kind of service ------------------------------------------------------------------------
def test_a_restarted_vehicle_flies_on_from_its_checkpoint(faultless):
    sm = build(mission(), faults=down("vehicle-sim", 1))
    ck = saved_at(sm, T_KILL, "vehicle-sim-1", "vehicle-sim")
    sm.run_until(T_BACK)
    node = sm.nodes[("vehicle-sim", 1)]
    sm.run_until(END)
    same_until(sm, faultless, T_KILL)
    # kept: the checkpoint is a state it had at one of its last ticks before the kill ...
    assert ck.restarts == 0 and node.state.restarts == 1  # its draws are seeded anew
    assert T_KILL - CHECKPOINT_PERIOD - 2 * STATE_PERIOD < ck.t < T_KILL
    pose = {t: p for t, p in received(sm, TruePose, vehicle=1)}[ck.t]
    state = ck.data["state"]
    assert (pose.x, pose.y, pose.z) == (state[0], state[1], state[2])  # bit for bit
    assert node.service.wind == tuple(ck.data["wind"])
    # ... from which it flew on through the down time, and reports again at once
    after = received(sm, TruePose, after=T_KILL, vehicle=1)
    first = after[0][1]
    assert after[0][0] == first.t == T_BACK
    spec = SEARCH.vehicle_sim
    reach = (spec.speed_max + spec.wind_speed + 4 * spec.gust_sigma) * (T_BACK - ck.t)
    assert math.hypot(first.x - pose.x, first.y - pose.y) <= reach
    start = received(sm, TruePose, vehicle=1)[0][1]
    assert math.hypot(first.x - start.x, first.y - start.y) > 50.0, "back at its start"
    assert abs(first.z - pose.z) < 1.0  # at its layer
    # its command went stale while it was down: it loiters, until the next replan's command
    states = received(sm, VehicleState, after=T_KILL, vehicle=1)
    assert states[0][1].t == T_BACK and states[0][1].mode == "loiter"
    # lost: every state and pose of the down time, and it was out of the plan meanwhile
    gap = ticks(STATE_PERIOD, STATE_PERIOD, T_KILL, T_BACK)
    assert len(gap) == 49
    for kind in (VehicleState, TruePose):
        assert received(sm, kind, T_KILL, T_BACK, vehicle=1) == []
        assert len(received(faultless, kind, T_KILL, T_BACK, vehicle=1)) == len(gap)
    replans = ticks(FIRST_REPLAN, REPLAN_PERIOD, T_KILL, T_BACK)
    status = [m for _, m in received(sm, MissionStatus, T_KILL, END)]
    assert [s.live for s in status if s.t < T_BACK] == [[0]] * len(replans)
    assert {tuple(s.live) for s in status if s.t > T_BACK} == {(0, 1)}
    assert received(sm, TrajectoryCommand, T_KILL, T_BACK, vehicle=1) == []
    cmd = received(sm, TrajectoryCommand, T_BACK, END, vehicle=1)[0][1]
    assert cmd.issued == ticks(FIRST_REPLAN, REPLAN_PERIOD, T_BACK, END)[0]  # the next replan
    tracking = [m.t for _, m in received(sm, VehicleState, T_BACK, END, vehicle=1)
                if m.mode == "tracking"]
    assert tracking[0] <= cmd.issued + spec.latency + STATE_PERIOD + 1e-9


def test_a_vehicle_whose_token_vanished_while_it_flies_on_rejoins_on_its_next_state():
    """vehicle-sim-1's token withdrawn at T_KILL, the process running on (what Zenoh's
    routers may leave after a datalink returns): the coordinator drops it at once, and
    takes it back at its first state stamped beyond the trust gates' future tolerance
    after that (none of a dead one's states in flight could be), for good."""
    sm = build(mission(), faults=[Fault(T_KILL, "unseen", "vehicle-sim", 1)])
    sm.run_until(END)
    future = SEARCH.trust.future_tolerance
    back = next(m.t for _, m in received(sm, VehicleState, after=T_KILL, vehicle=1)
                if m.t > T_KILL + future)
    status = [m for _, m in received(sm, MissionStatus, after=T_KILL)]
    assert [s.live for s in status if s.t < back] == \
        [[0]] * len(ticks(FIRST_REPLAN, REPLAN_PERIOD, T_KILL, back))
    assert {tuple(s.live) for s in status if s.t > back} == {(0, 1)}
    cmds = [m.issued for _, m in received(sm, TrajectoryCommand, after=T_KILL, vehicle=1)]
    assert cmds[0] == ticks(FIRST_REPLAN, REPLAN_PERIOD, back, END)[0]  # the next replan
    assert len(cmds) == len(ticks(FIRST_REPLAN, REPLAN_PERIOD, back, END))
    assert ("vehicle-sim", 1) in sm.nodes and not any(
        k.endswith("vehicle-sim/1") for k in sm.sim._alive)  # still unseen, still flying


def test_a_restarted_sensor_counts_on_and_does_not_repeat_old_looks(faultless):
    sm = build(mission(), faults=down("atr-sensor", 0))
    sm.run_until(T_BACK)
    node = sm.nodes[("atr-sensor", 0)]
    sm.run_until(END)
    same_until(sm, faultless, T_KILL)
    before = received(sm, Look, before=T_KILL, vehicle=0)
    last = before[-1][1]
    assert last.t == 30.0 and last.seq == 29  # one look a second from t = 1 (seq 0)
    # lost: every look of the down time, copies too: none until a look period after the
    # restart (its timer starts then), where the faultless sensor sent 3 per look
    gap = ticks(LOOK_PERIOD, LOOK_PERIOD, T_KILL, T_BACK + LOOK_PERIOD)
    assert len(gap) == 5
    assert received(sm, Look, T_KILL, T_BACK + LOOK_PERIOD, vehicle=0) == []
    assert len(received(faultless, Look, T_KILL, T_BACK + LOOK_PERIOD, vehicle=0)) == \
        (REPEATS + 1) * len(gap)
    # kept: the look counter, from its checkpoint (the next seq) plus one skipped; the looks
    # before the kill are not sent again, and new ones come a look period apart from the
    # restart, each with the ones before it since the restart
    after = received(sm, Look, after=T_BACK, vehicle=0)
    by_time: dict[float, list[int]] = {}
    for t, look in after:
        by_time.setdefault(t, []).append(look.seq)
    times = sorted(by_time)
    assert times[:3] == [T_BACK + LOOK_PERIOD + k * LOOK_PERIOD for k in range(3)]
    first = last.seq + 2
    assert [by_time[t] for t in times[:4]] == [
        [first], [first, first + 1], [first, first + 1, first + 2],
        [first + 1, first + 2, first + 3]]
    assert node.state.restarts == 1  # its ATR draws are seeded anew: no replayed looks
    # the other sensor never stopped
    assert len(received(sm, Look, T_KILL, T_BACK, vehicle=1)) == \
        (REPEATS + 1) * len(ticks(LOOK_PERIOD, LOOK_PERIOD, T_KILL, T_BACK))


def track_state(tracker):
    return [(t.ident, t.status, t.llr, t.detections, t.looks, t.weight, t.p_adversarial,
             t.kf.x.tolist(), t.kf.P.tolist()) for t in tracker.tracks]


def test_a_restarted_fusion_keeps_its_tracks_and_loses_the_looks_it_missed(faultless):
    sm = build(mission(), faults=down("fusion"))
    dead = sm.nodes[("fusion", 0)].service  # frozen at the kill
    sm.run_until(T_BACK)
    new = sm.nodes[("fusion", 0)].service
    same_until(sm, faultless, T_KILL)
    # kept: every track as it was at the kill (each change was checkpointed before it was
    # published), so the first beliefs after the restart are the last before, seq + 1
    assert len(dead.tracker.tracks) >= 2, "nothing to keep: the test would not test"
    assert track_state(new.tracker) == track_state(dead.tracker)
    last = received(sm, TargetBeliefs, before=T_KILL)[-1][1]
    (t, first), = received(sm, TargetBeliefs, T_KILL, T_BACK + 0.01)
    assert t == first.t == T_BACK and first.seq == last.seq + 1
    assert first.tracks == last.tracks
    # lost: every look delivered while it was down (each sensor's looks and their copies)
    # ...
    looks = ticks(LOOK_PERIOD, LOOK_PERIOD, T_KILL, T_BACK)
    assert len(received(sm, Look, T_KILL, T_BACK)) == 2 * (REPEATS + 1) * len(looks)
    # ... but only those whose every copy came then are lost as evidence: the next looks
    # carry the last REPEATS again, and fusion fuses those after its restart
    sm.run_until(T_BACK + LOOK_PERIOD)
    for v in (0, 1):
        seq = {m.t: m.seq for _, m in received(sm, Look, vehicle=v)}
        missed = [seq[t] for t in looks if t + REPEATS * LOOK_PERIOD < T_BACK]
        recovered = [seq[t] for t in looks if t + REPEATS * LOOK_PERIOD > T_BACK]
        assert len(missed) == 2 and len(recovered) == 2
        assert not set(missed) & set(new.seen[v]) and set(recovered) <= set(new.seen[v])
    assert track_state(new.tracker) == track_state(fused_after(sm, dead, T_BACK))
    sm.run_until(END)
    beliefs = [m for _, m in received(sm, TargetBeliefs)]  # one sequence over the mission
    assert all(b.seq > a.seq or b == a for a, b in zip(beliefs, beliefs[1:], strict=False))


def fused_after(sm, dead, t_back):
    """The dead fusion's tracks plus every look delivered since t_back that it had not
    fused, once each, in the order they came: what the restarted fusion must hold."""
    tracker = tracker_for(SEARCH)
    tracker.load_state_dict(dead.tracker.state_dict())
    done = {(v, q) for v, seqs in dead.seen.items() for q in seqs}
    for _, look in received(sm, Look, after=t_back):
        if (look.vehicle, look.seq) not in done:
            done.add((look.vehicle, look.seq))
            tracker.process_look(look.x, look.y, look.radius,
                                 [(d.x, d.y, d.adversarial) for d in look.detections])
    return tracker


def test_a_fusion_down_for_less_than_the_repeats_fuses_no_look_twice():
    """Back before the copies of its last looks are all sent: those it had fused come again
    and are not fused again (its checkpoint has their seqs), the ones it missed are. Killed
    just after looks that changed the tracks (beliefs seq 9 at t = 35), whose evidence
    would count twice if they were fused again."""
    kill, back = 35.05, 36.05
    sm = build(mission(), faults=down("fusion", kill=kill, back=back))
    dead = sm.nodes[("fusion", 0)].service
    sm.run_until(back + LOOK_PERIOD)  # the first looks since: with copies of two before
    new = sm.nodes[("fusion", 0)].service
    assert received(sm, TargetBeliefs, kill - 1.0, kill)[-1][1].seq == 9
    fused = {(v, q) for v, seqs in dead.seen.items() for q in seqs}
    again = [m for _, m in received(sm, Look, after=back) if (m.vehicle, m.seq) in fused]
    assert {m.t for m in again} == {35.0}  # the looks of the change, sent again at t = 37
    assert new.duplicates == len(again)
    assert track_state(new.tracker) == track_state(fused_after(sm, dead, back))


def test_a_restarted_coordinator_goes_on_from_its_coverage_state(faultless):
    sm = build(mission(), faults=down("coordinator"))
    dead = sm.nodes[("coordinator", 0)].service  # frozen at the kill
    sm.run_until(T_BACK)
    new = sm.nodes[("coordinator", 0)].service
    same_until(sm, faultless, T_KILL)
    # kept: S_k, mu_k, t, N t, the replan count, layers, beliefs and the command seq of the
    # last replan before the kill (checkpointed with it; nothing changes them in between)
    cov, old = new.coverage, dead.coverage
    assert np.array_equal(cov.S, old.S) and np.array_equal(cov.mu, old.mu)
    assert (cov.t, cov.vehicle_time) == (old.t, old.vehicle_time) and old.vehicle_time > 0
    assert (new.replans, new.layers, new.seq) == (dead.replans, dead.layers, dead.seq + 1)
    t_last = received(sm, MissionStatus, before=T_KILL)[-1][0]
    assert new.beliefs == received(sm, TargetBeliefs, before=t_last + 1e-9)[-1][1]
    # lost: its statuses and commands of the down time; the vehicles fly their last
    # command while it is fresh, then loiter
    replans = ticks(FIRST_REPLAN, REPLAN_PERIOD, T_KILL, T_BACK)
    assert len(replans) == 5
    assert received(sm, MissionStatus, T_KILL, T_BACK) == []
    assert received(sm, TrajectoryCommand, T_KILL, T_BACK) == []
    assert len(received(faultless, MissionStatus, T_KILL, T_BACK)) == len(replans)
    assert len(received(faultless, TrajectoryCommand, T_KILL, T_BACK)) == 2 * len(replans)
    last_cmd = received(sm, TrajectoryCommand, before=T_KILL)[-1][1]
    # (a state's mode is the one its vehicle flew the state period before it in)
    stale = last_cmd.issued + SEARCH.vehicle_sim.command_timeout + STATE_PERIOD
    for v in (0, 1):
        modes = {m.t: m.mode for _, m in received(sm, VehicleState, T_KILL, T_BACK, vehicle=v)}
        assert {m for t, m in modes.items() if t < stale - 0.05} == {"tracking"}
        assert {m for t, m in modes.items() if t > stale + 0.05} == {"loiter"}
    # and on: its first replan after the restart plans for both (their states since the
    # restart), counts one more replan, sends commands above every seq before, and counts
    # nothing of the down time as coverage (reports wait the reorder window to count)
    sm.run_until(END)
    t_next = ticks(FIRST_REPLAN, REPLAN_PERIOD, T_BACK, END)[0]
    (t, status), = received(sm, MissionStatus, T_BACK, t_next + 0.01)
    assert t == t_next
    assert status.live == [0, 1] and status.replans == dead.replans + 1
    last_status = received(sm, MissionStatus, before=T_KILL)[-1][1]
    assert status.phi == last_status.phi  # the same coverage: nothing added, nothing lost
    cmds = [m for _, m in received(sm, TrajectoryCommand, T_BACK, t_next + 0.01)]
    assert [c.vehicle for c in cmds] == [0, 1] and {c.seq for c in cmds} == {last_cmd.seq + 2}
    for v in (0, 1):
        seqs = [m.seq for _, m in received(sm, TrajectoryCommand, vehicle=v)]
        assert all(b > a for a, b in zip(seqs, seqs[1:], strict=False))


def test_a_restarted_recorder_loses_exactly_the_down_time(faultless):
    sm = build(mission(), faults=down("recorder"))
    probe, _ = sm.sim.node()  # hears everything, never killed: what the log should hold
    heard, alive = [], []
    probe.subscribe(sm.keys.everything(), None, lambda k, m: heard.append((sm.sim.t, k, m)))
    probe.watch_alive(sm.keys.alive_all(), lambda k, a: alive.append((sm.sim.t, k, a)))
    sm.run_until(END)
    same_until(sm, faultless, T_KILL)
    # the log is what was said, less exactly what was said while the recorder was down;
    # the restarted recorder writes on into the same log
    kept = [e for e in heard if not T_KILL < e[0] < T_BACK]
    assert encoded(sm.sink.messages) == encoded(kept)
    lost = [m for t, _, m in heard if T_KILL < t < T_BACK]
    n_states = len(ticks(STATE_PERIOD, STATE_PERIOD, T_KILL, T_BACK))
    n_looks = len(ticks(LOOK_PERIOD, LOOK_PERIOD, T_KILL, T_BACK))
    n_replans = len(ticks(FIRST_REPLAN, REPLAN_PERIOD, T_KILL, T_BACK))
    count = {kind: sum(isinstance(m, kind) for m in lost) for kind in (
        VehicleState, TruePose, Look, MissionStatus, TrajectoryCommand)}
    assert count == {VehicleState: 2 * n_states, TruePose: 2 * n_states,
                     Look: 2 * (REPEATS + 1) * n_looks, MissionStatus: n_replans,
                     TrajectoryCommand: 2 * n_replans}
    # liveliness: what it saw before, then at its restart every token alive (its own
    # last), then what changed after
    own = sm.keys.alive("recorder", 0)
    up = sorted(k for k in {k for _, k, _ in alive} if k != own)
    before = [e for e in sm.sink.alive if e[0] < T_KILL]
    assert sorted(before) == sorted(e for e in alive if e[0] < T_KILL)  # t = 0: any order
    assert sm.sink.alive[len(before):] == [(T_BACK, k, True) for k in up] + \
        [(T_BACK, own, True)] + [e for e in alive if e[0] > T_BACK]


# -- the whole schedule ---------------------------------------------------------------------------
# every kind killed in turn and restarted, on a lossy, jittery network (seeded draws)
SCHEDULE = [f for i, (role, ident) in enumerate([
    ("vehicle-sim", 1), ("atr-sensor", 0), ("fusion", 0), ("coordinator", 0),
    ("recorder", 0)]) for f in down(role, ident, 8.05 + 6 * i, 11.05 + 6 * i)]
LOSSY = msgspec.structs.replace(SEARCH, network=msgspec.structs.replace(
    SEARCH.network, loss=0.1, delay=0.02, jitter=0.05))


def fly(faults, seed=0, until=45.0, checkpoints=True):
    sm = build(mission(seed, LOSSY), faults=faults, checkpoints=checkpoints)
    sm.run_until(until)
    return sm


def test_the_same_seed_and_schedule_give_the_same_bytes():
    a, b = fly(SCHEDULE), fly(SCHEDULE)
    assert encoded(a.sink.messages) == encoded(b.sink.messages)
    assert a.sink.alive == b.sink.alive and a.checkpoints == b.checkpoints
    assert a.sim.dropped == b.sim.dropped > 0  # the lossy network drew the same losses
    for role, ident in {(f.role, f.ident) for f in SCHEDULE} - {("recorder", 0)}:
        assert a.nodes[(role, ident)].state.restarts == 1  # each restored its checkpoint
    # another schedule or seed is another mission, from its first difference on
    later = [f if f.action == "kill" or f.role != "fusion" else
             Fault(f.t + 1.0, f.action, f.role, f.ident) for f in SCHEDULE]
    c = fly(later)
    first_diff = 20.05 + 3.0  # fusion's restart, moved
    assert encoded([e for e in c.sink.messages if e[0] < first_diff]) == \
        encoded([e for e in a.sink.messages if e[0] < first_diff])
    assert encoded(c.sink.messages) != encoded(a.sink.messages)
    assert encoded(fly(SCHEDULE, seed=1).sink.messages) != encoded(a.sink.messages)


def test_checkpoints_in_memory_change_nothing_but_a_restart():
    """What `smc sim` flies (no checkpoints, no faults) is what a mission that keeps
    checkpoints flies until a fault; a restart without checkpoints starts clean."""
    plain, kept = fly([], checkpoints=False), fly([], checkpoints=True)
    assert plain.checkpoints is None and len(kept.checkpoints) == 6
    assert encoded(plain.sink.messages) == encoded(kept.sink.messages)
    clean = build(mission(), faults=down("fusion"))
    clean.checkpoints = None  # as if built without: the restarted node gets none
    clean.run_until(T_BACK)
    (_, first), = received(clean, TargetBeliefs, T_KILL, T_BACK + 1e-3)
    assert first.seq == 0 and first.tracks == []


def test_a_damaged_checkpoint_in_memory_is_a_clean_start(caplog):
    sm = build(mission(), faults=down("fusion"))
    sm.run_until(T_KILL)
    raw = bytearray(sm.checkpoints["fusion"])
    raw[40] ^= 4  # one flipped bit: the CRC no longer matches
    sm.checkpoints["fusion"] = bytes(raw)
    sm.run_until(T_BACK)
    assert "memory:fusion is corrupt (CRC mismatch): clean start" in caplog.text
    (_, first), = received(sm, TargetBeliefs, T_KILL, T_BACK + 0.01)
    assert first.seq == 0 and first.tracks == []
    assert sm.nodes[("fusion", 0)].state.restarts == 0


def test_faults_are_checked():
    with pytest.raises(ValueError, match="kill"):
        Fault(1.0, "pause", "fusion")
    with pytest.raises(ValueError, match="station"):
        Fault(1.0, "kill", "station")
    sm = build(mission(), checkpoints=True)
    with pytest.raises(ValueError, match="kill it first"):
        sm.restart("fusion")
