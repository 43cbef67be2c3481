"""Kill (SIGKILL) and restart every kind of service mid-mission, over Zenoh.

One mission of real processes (router + 8 services, `search` with 2 vehicles at x20):
vehicle-sim-1, atr-sensor-0, fusion, coordinator and recorder are killed in turn, each
restarted about a second of wall time later (`Mission.restart`), and the mission is flown
to its end with every process watched. The tests below then check each recovery from the
log (every segment of it), the processes' own logs and the files. Unit tests of the
checkpoint files, the tracker's state and the log segments come first (no processes).
"""

from __future__ import annotations

import logging
import math
import re
import time

import numpy as np
import pytest

from smc import scenario as scenarios
from smc.app.export import export_mcap
from smc.launch import launcher
from smc.messages import (
    Look,
    MissionStatus,
    TargetBeliefs,
    TrajectoryCommand,
    TruePose,
    VehicleState,
)
from smc.mission import Mission as MissionModel
from smc.runtime import checkpoint
from smc.runtime.checkpoint import Checkpoints
from smc.runtime.service import Context
from smc_services.fusion import tracker_for
from smc_services.recorder import mcap_log
from smc_services.recorder.mcap_log import read_log, read_mcap

SPEED = 20.0
DOWN_WALL = 1.0  # s of wall time between a kill and its restart
FIRST_KILL = 50.0  # mission s: tracks, commands and states in steady flow by then
SETTLE = 40.0  # mission s flown after a restart is up, before the next kill
ORDER = ["vehicle-sim-1", "atr-sensor-0", "fusion", "coordinator", "recorder"]
STATE_PERIOD = 0.1  # s: [vehicle_sim] state_rate 10 Hz
# mission s from a restarted process's token to its first work: its start (a query for the
# mission start, gc.freeze: ~0.1-0.2 s of wall time, more on a loaded machine), then a
# timer period (looks: 1 s)
JOIN = 10.0
REPLAN_PERIOD = 1.0  # s: [mission] replan_period
IN_FLIGHT = 0.02  # wall s a message may be between its publisher and the recorder's file


# -- checkpoint files ---------------------------------------------------------------------------
def test_a_checkpoint_comes_back_bit_for_bit(tmp_path):
    ck = Checkpoints(tmp_path, "coordinator", "coordinator", "m")
    assert not ck.save(1.0, {"x": 1})  # no mission run yet: nothing saved
    ck.run = 1234.5
    S = np.random.default_rng(0).standard_normal((51, 51))
    data = {"S": S, "layers": {0: 50.0, 1: 60.0}, "beliefs": b"\x00\x01", "seq": 7,
            "none": None, "f": np.float64(0.25)}
    assert ck.save(3.5, data)
    again = Checkpoints(tmp_path, "coordinator", "coordinator", "m")
    again.run = 1234.5
    r = again.load()
    assert r.t == 3.5 and r.restarts == 0 and again.restarts == 1
    assert r.data["S"].dtype == S.dtype and np.array_equal(r.data["S"], S)
    assert r.data["layers"] == {0: 50.0, 1: 60.0} and r.data["beliefs"] == b"\x00\x01"
    assert r.data["seq"] == 7 and r.data["none"] is None and r.data["f"] == 0.25
    again.save(4.0, data)  # the restarted process saves: its restart count goes with it
    third = Checkpoints(tmp_path, "coordinator", "coordinator", "m")
    third.run = 1234.5
    assert third.load().restarts == 1 and third.restarts == 2
    assert not list(tmp_path.glob(".*.tmp"))  # no temporary file left behind


@pytest.mark.parametrize("damage", ["truncated", "garbage", "flipped bit", "version",
                                    "empty"])
def test_a_damaged_checkpoint_is_a_warning_and_a_clean_start(tmp_path, caplog, damage):
    ck = Checkpoints(tmp_path, "fusion", "fusion", "m")
    ck.run = 1.0
    ck.save(2.0, {"seq": 3, "a": np.arange(100.0)})
    raw = bytearray(ck.path.read_bytes())
    raw = {"truncated": raw[:len(raw) // 2], "garbage": bytearray(b"not a checkpoint" * 4),
           "flipped bit": raw[:40] + bytes([raw[40] ^ 4]) + raw[41:],
           "version": raw[:7] + bytes([99]) + raw[8:], "empty": bytearray()}[damage]
    ck.path.write_bytes(bytes(raw))
    with caplog.at_level(logging.WARNING):
        assert ck.load() is None
    assert "clean start" in caplog.text and ck.restarts == 0


def test_a_checkpoint_of_another_run_or_process_is_not_restored(tmp_path, caplog):
    ck = Checkpoints(tmp_path, "vehicle-sim-1", "vehicle-sim", "m")
    ck.run = 100.0
    ck.save(5.0, {"x": 1})
    other_run = Checkpoints(tmp_path, "vehicle-sim-1", "vehicle-sim", "m")
    other_run.run = 200.0  # the same mission name, started again: a new run
    other_mission = Checkpoints(tmp_path, "vehicle-sim-1", "vehicle-sim", "n")
    other_mission.run = 100.0
    missing = Checkpoints(tmp_path, "vehicle-sim-0", "vehicle-sim", "m")
    missing.run = 100.0
    with caplog.at_level(logging.INFO):
        assert other_run.load() is None and other_mission.load() is None
        assert missing.load() is None
    same = Checkpoints(tmp_path, "vehicle-sim-1", "vehicle-sim", "m")
    same.run = 100.0
    assert same.load().data == {"x": 1}


def test_a_failed_write_keeps_the_last_checkpoint(tmp_path, caplog, monkeypatch):
    ck = Checkpoints(tmp_path, "fusion", "fusion", "m")
    ck.run = 1.0
    ck.save(1.0, {"seq": 1})

    def broken(*_):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(checkpoint.os, "replace", broken)
    with caplog.at_level(logging.WARNING):
        assert not ck.save(2.0, {"seq": 2})
        assert not ck.save(3.0, {"seq": 3})
    assert caplog.text.count("cannot write checkpoint") == 1  # said once
    monkeypatch.undo()
    assert ck.load().data == {"seq": 1}
    assert not list(tmp_path.glob(".*.tmp"))


def test_a_restart_draws_new_random_numbers(tmp_path):
    m = MissionModel.from_scenario(scenarios.load("search"), vehicles=2)
    state = Checkpoints(tmp_path, "atr-sensor-0", "atr-sensor", "m")
    ctx = Context(bus=None, clock=None, keys=None, mission=m, state=state)
    first = ctx.rng("atr-sensor").random(4)
    assert np.array_equal(first, Context(None, None, None, m).rng("atr-sensor").random(4))
    state.restarts = 1
    assert not np.array_equal(first, ctx.rng("atr-sensor").random(4))


def test_tracks_come_back_from_a_checkpoint(tmp_path):
    sc = scenarios.load("search")
    rng = np.random.default_rng(3)
    a = tracker_for(sc)
    for _ in range(40):  # looks around two targets, hits and misses
        cx, cy = rng.uniform(40, 60, 2)
        dets = [(50 + rng.normal(0, 25), 50 + rng.normal(0, 25), bool(rng.random() < .8))
                for _ in range(int(rng.random() < 0.7))]
        a.process_look(cx, cy, 25.0, dets)
        a.process_look(150.0, 150.0, 25.0, [(150 + rng.normal(0, 25), 150.0, False)])
    ck = Checkpoints(tmp_path, "fusion", "fusion", "m")
    ck.run = 1.0
    ck.save(9.0, {"tracker": a.state_dict()})
    b = tracker_for(sc)
    b.load_state_dict(ck.load().data["tracker"])
    assert len(b.tracks) == len(a.tracks) >= 2
    look = (52.0, 48.0, 25.0, [(55.0, 45.0, True)])
    a.process_look(*look)
    b.process_look(*look)
    for ta, tb in zip(a.tracks, b.tracks, strict=True):
        assert (ta.ident, ta.status, ta.detections, ta.looks) == \
            (tb.ident, tb.status, tb.detections, tb.looks)
        np.testing.assert_array_equal(ta.x, tb.x)
        np.testing.assert_array_equal(ta.P, tb.P)
        assert (ta.llr, ta.p_adversarial, ta.weight) == (tb.llr, tb.p_adversarial, tb.weight)
    bad = a.state_dict()
    bad["tracks"][0]["P"] = np.eye(3)
    c = tracker_for(sc)
    with pytest.raises(ValueError):
        c.load_state_dict(bad)
    assert c.tracks == []  # left as it was


def test_log_segments_are_numbered_in_order(tmp_path):
    log = tmp_path / "mission.mcap"
    assert mcap_log.next_segment(log) == log and mcap_log.log_segments(log) == []
    for name in ("mission.mcap", "mission.1.mcap", "mission.2.mcap", "mission.10.mcap",
                 "mission.x.mcap", "missionB.3.mcap"):
        (tmp_path / name).write_bytes(b"")
    assert [p.name for p in mcap_log.log_segments(log)] == [
        "mission.mcap", "mission.1.mcap", "mission.2.mcap", "mission.10.mcap"]
    assert mcap_log.next_segment(log).name == "mission.11.mcap"


def test_a_log_is_readable_record_by_record_and_whole_at_a_clean_close(tmp_path):
    from mcap.reader import make_reader

    from smc_services.recorder.mcap_log import McapSink

    sc = scenarios.load("bimodal")
    state = VehicleState(vehicle=0, t=1.0, x=1.0, y=2.0, z=3.0, heading=0.1, speed=5.0,
                         turn_rate=0.0)
    sink = McapSink(tmp_path / "mission.mcap", sc, "m")
    for i in range(50):
        sink.write(0.1 * i, "smc/m/vehicle/0/state", state)
        # written through: a SIGKILL now would leave every message so far in the file
        assert len(read_mcap(sink.path)[1]) == i + 1
    sink.close()
    with open(sink.path, "rb") as f:  # the footer and summary too: indexed readers work
        reader = make_reader(f)
        assert reader.get_summary().statistics.message_count == 50
        assert sum(1 for _ in reader.iter_messages()) == 50
    again = McapSink(tmp_path / "mission.mcap", sc, "m")  # a restart: the next segment
    again.write(9.0, "smc/m/vehicle/0/state", state)
    again.close()
    assert again.path.name == "mission.1.mcap" and len(read_mcap(sink.path)[1]) == 50
    assert len(read_log(tmp_path)[1]) == 51


# -- kill and restart every service over Zenoh ---------------------------------------------------
class Flown:
    """What the mission with the faults left: times, logs, the whole record."""

    def __init__(self):
        self.kills: dict[str, float] = {}  # name -> mission time of the SIGKILL
        self.restarts: dict[str, float] = {}  # name -> mission time of the respawn
        self.alive: dict[str, float] = {}  # name -> mission time its token was up again
        self.rejoin_wall: dict[str, float] = {}  # name -> wall s from respawn to alive
        self.end = 0.0
        self.out = None
        self.messages: list = []
        self.logs: dict[str, str] = {}
        self.returncodes: dict[str, int] = {}
        self.wall = 0.0
        self.scenario = None

    def of(self, kind, after=-math.inf, before=math.inf, **match):
        """Recorded messages of a kind with after < t < before (a command's t: issued)."""
        when = (lambda m: m.issued) if kind is TrajectoryCommand else (lambda m: m.t)
        return [m for _, _, m in self.messages if isinstance(m, kind)
                and after < when(m) < before
                and all(getattr(m, k) == v for k, v in match.items())]


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    f = Flown()
    f.out = tmp_path_factory.mktemp("faults")
    wall = time.monotonic()
    sc = scenarios.load("search")
    m = launcher.ProcessMission(sc, f.out, vehicles=2, speed=SPEED, mission="faults")  # T_f: 600 s
    try:
        m.bring_up(timeout=90)
        m.start_mission()
        t = FIRST_KILL
        for name in ORDER:
            m.fly_until(t)
            f.kills[name] = m.kill(name)
            m.fly_until(f.kills[name] + SPEED * DOWN_WALL)
            w = time.monotonic()
            f.restarts[name] = m.restart(name, timeout=60)
            f.rejoin_wall[name] = time.monotonic() - w
            f.alive[name] = m.mission_time()
            t = f.alive[name] + SETTLE
        f.end = max(t, m.launch.duration)  # to the end of the mission (the faults take ~500 s)
        m.fly_until(f.end, check=True)  # no LaunchError: every process, restarted too, alive
    finally:
        m.close()
        f.returncodes = {p.name: p.popen.returncode for p in m.launch.procs.values()}
        still = [n for n, rc in f.returncodes.items() if rc is None]
        assert not still, f"processes left running: {still}"
    f.scenario = m.scenario
    f.logs = {n: p.log.read_text() for n, p in m.launch.procs.items()}
    _, f.messages = read_log(m.launch.mcap)
    f.wall = time.monotonic() - wall
    _, old = read_mcap(m.launch.mcap)
    lost = f.kills["recorder"] - max(t for t, _, _ in old)
    print(f"\nfaults mission: {f.end:.0f} mission s in {f.wall:.1f} s wall; restart to "
          f"alive: " + ", ".join(f"{n} {s:.2f} s" for n, s in f.rejoin_wall.items())
          + f"; recorder kill: last record {1000 * lost / SPEED:.1f} ms of wall time before")
    return f


def test_every_process_stopped_cleanly_after_the_faults(flown):
    assert flown.returncodes == {n: 0 for n in flown.returncodes}, flown.returncodes
    for name in ORDER:
        assert f"--- restart 1 of {name} ---" in flown.logs[name]
        assert "Traceback" not in flown.logs[name], flown.logs[name][-2000:]
    # the restarted services came back while the mission ran, in well under its time
    assert all(s < 15.0 for s in flown.rejoin_wall.values()), flown.rejoin_wall


def test_a_restarted_vehicle_rejoins_where_it_was(flown):
    name, v = "vehicle-sim-1", 1
    t_kill, t_back = flown.kills[name], flown.alive[name]
    status = flown.of(MissionStatus, after=t_kill)
    assert [s for s in status if s.t < flown.restarts[name] and s.live == [0]], \
        "the coordinator never dropped the killed vehicle"
    rejoined = [s.t for s in status if s.t > t_back - 1.0 and s.live == [0, 1]]
    assert rejoined and rejoined[0] <= t_back + JOIN, (t_back, rejoined[:3])
    cmds = flown.of(TrajectoryCommand, after=t_back, vehicle=v)
    assert len(cmds) > 10 and cmds[0].issued <= t_back + JOIN
    assert [s for s in flown.of(VehicleState, after=t_back + 5.0, vehicle=v)
            if s.mode == "tracking"], "never tracking its commands again"
    # it resumed from its checkpoint: a state it really had just before the kill ...
    found = re.search(r"vehicle 1: restored from its checkpoint at t=([\d.]+) "
                      r"\(x=([-\d.]+), y=([-\d.]+)", flown.logs[name])
    assert found, flown.logs[name][-1500:]
    t_ck, x_ck, y_ck = map(float, found.groups())
    assert t_kill - 1.0 - 2 * STATE_PERIOD <= t_ck <= t_kill
    before = {round(p.t, 3): p for p in flown.of(TruePose, before=t_kill + 1.0, vehicle=v)}
    p_ck = before[round(t_ck, 3)]
    assert abs(p_ck.x - x_ck) < 2e-3 and abs(p_ck.y - y_ck) < 2e-3
    # ... and flew on from there (continuous, within reach), not from its start pose
    after = flown.of(TruePose, after=flown.restarts[name], vehicle=v)
    first = after[0]
    spec = flown.scenario.vehicle_sim
    reach = (spec.speed_max + spec.wind_speed + 4 * spec.gust_sigma) * (first.t - t_ck)
    assert math.hypot(first.x - p_ck.x, first.y - p_ck.y) <= reach
    start = flown.of(TruePose, vehicle=v)[0]
    assert start.t < 1.0
    assert math.hypot(first.x - start.x, first.y - start.y) > 1.0, "back at its start pose"
    assert abs(first.z - p_ck.z) < 5.0  # still at its layer


def test_a_restarted_sensor_looks_again(flown):
    name, v = "atr-sensor-0", 0
    t_kill, t_back = flown.kills[name], flown.alive[name]
    before = flown.of(Look, before=t_kill + 0.01, vehicle=v)
    down = flown.of(Look, after=t_kill + 1.5, before=flown.restarts[name], vehicle=v)
    after = flown.of(Look, after=flown.restarts[name], vehicle=v)
    assert before and not down, "the sensor was not down"
    assert after and after[0].t <= t_back + JOIN
    assert after[-1].t > flown.end - 3.0
    steady = [a for a in after if a.t < flown.kills["fusion"]]  # 1 Hz, all recorded
    assert len(steady) >= 0.8 * (flown.kills["fusion"] - t_back)
    assert after[0].seq > before[-1].seq  # its looks go on counting, not from 0
    seqs = [a.seq for a in flown.of(Look, vehicle=v)]
    first_copies = [q for k, q in enumerate(seqs) if q not in seqs[:k]]  # looks are repeated
    assert all(b > a for a, b in zip(first_copies, first_copies[1:], strict=False))
    assert "sensor 0: restart 1" in flown.logs[name]


def test_a_restarted_fusion_restores_its_tracks(flown):
    name = "fusion"
    t_kill = flown.kills[name]
    last = flown.of(TargetBeliefs, before=t_kill)[-1]
    first = flown.of(TargetBeliefs, after=flown.restarts[name])[0]
    assert last.tracks, "no tracks before the kill: nothing was tested"
    assert first.seq > last.seq
    assert [b.track for b in first.tracks] == [b.track for b in last.tracks]
    for a, b in zip(last.tracks, first.tracks, strict=True):
        assert (a.x, a.y, a.cov, a.p_detect, a.p_adversarial, a.status) == \
            (b.x, b.y, b.cov, b.p_detect, b.p_adversarial, b.status)
    # and it goes on: new evidence after the restart changes the beliefs again
    later = flown.of(TargetBeliefs, after=first.t)
    assert later and max(b.seq for b in later) > first.seq
    # nothing out of turn on the bus: one sequence of beliefs over the whole mission
    # (fusion sends its last beliefs again, unchanged and with their seq, when idle)
    msgs = flown.of(TargetBeliefs)
    assert all(b.seq > a.seq or b == a for a, b in zip(msgs, msgs[1:], strict=False))


def test_a_restarted_coordinator_goes_on_from_its_coverage_state(flown):
    name = "coordinator"
    t_kill, t_back = flown.kills[name], flown.alive[name]
    timeout = flown.scenario.vehicle_sim.command_timeout
    down = [s for s in flown.of(VehicleState, after=t_kill + timeout + 1.0,
                                before=flown.restarts[name])]
    assert {s.vehicle for s in down} == {0, 1}
    assert {s.mode for s in down} == {"loiter"}, {s.mode for s in down}
    status = flown.of(MissionStatus)
    before = [s for s in status if s.t < t_kill and s.phi is not None]
    after = [s for s in status if s.t > flown.restarts[name]]
    p0, p1 = before[-1].phi, after[0].phi
    # the restored state is the one of the last replan before the kill (checkpointed with
    # it) ...
    found = re.search(r"restored the coverage state of t=([\d.]+) .* phi ([\d.e+-]+),",
                      flown.logs[name])
    assert found, flown.logs[name][-1500:]
    t_ck, phi_ck = map(float, found.groups())
    assert t_kill - 2 * REPLAN_PERIOD <= t_ck <= t_kill
    assert abs(phi_ck - p0) <= 0.02 * p0, (phi_ck, p0)
    # ... and the status goes on from it: the replan count (a fresh coordinator: 0) and a
    # finite phi. Its value is not compared with p0: at its first replan the search prior
    # adapts to the beliefs that changed while the coordinator was down (a new tentative
    # track took phi from 0.017 to 0.19 once), so the restored value is checked above.
    assert after[0].replans >= before[-1].replans
    assert p1 is not None
    cmds_before = flown.of(TrajectoryCommand, before=t_kill + 0.01)
    cmds_after = flown.of(TrajectoryCommand, after=flown.restarts[name])
    assert {c.vehicle for c in cmds_after} == {0, 1}
    assert cmds_after[0].issued <= t_back + JOIN
    assert min(c.seq for c in cmds_after) > max(c.seq for c in cmds_before)
    for v in (0, 1):  # one sequence of commands per vehicle over the whole mission
        seqs = [c.seq for c in flown.of(TrajectoryCommand, vehicle=v)]
        assert all(b > a for a, b in zip(seqs, seqs[1:], strict=False))
    for v in (0, 1):
        assert [s for s in flown.of(VehicleState, after=t_back + 5.0, vehicle=v)
                if s.mode == "tracking"], f"vehicle {v} never tracking again"


def test_a_restarted_recorder_keeps_the_log_and_adds_a_segment(flown, tmp_path):
    name = "recorder"
    t_kill = flown.kills[name]
    old, new = flown.out / "mission.mcap", flown.out / "mission.1.mcap"
    assert mcap_log.log_segments(old) == [old, new]
    _, first = read_mcap(old)
    _, second = read_mcap(new)
    # nothing the recorder had handled is lost at the SIGKILL (it writes through): the last
    # state in the old segment is within one state period of the kill, plus what was still
    # on its way (0.4-4 ms of wall time seen). Buffered (as before: flushed every 0.5 s of
    # wall time) a kill lost 70-500 ms.
    for v in (0, 1):
        last_state = max(m.t for _, _, m in first if isinstance(m, VehicleState)
                         and m.vehicle == v)
        assert t_kill - last_state <= STATE_PERIOD + IN_FLIGHT * SPEED, (v, t_kill, last_state)
    assert {type(m).__name__ for _, _, m in first} >= {
        "MissionStart", "VehicleState", "TruePose", "TrajectoryCommand", "Look",
        "TargetBeliefs", "MissionStatus"}
    # the new segment goes on from the restart to the end, stamped in mission time
    assert min(t for t, _, _ in second) >= flown.restarts[name]
    states = [m.t for _, _, m in second if isinstance(m, VehicleState)]
    assert min(states) <= flown.alive[name] + JOIN and max(states) > flown.end - 2.0
    # the export reads both: the trajectory has no gap but the recorder's down time
    assert len(flown.messages) == len(first) + len(second)
    export_mcap(old, tmp_path)
    table = np.loadtxt(tmp_path / "trajectory.csv", delimiter=",", skiprows=1)
    for v in (0, 1):
        t = table[table[:, 1] == v, 0]
        t = t[t > t_kill - 20.0]  # since before this kill (the earlier faults apart)
        gaps = np.diff(t)
        k = int(np.argmax(gaps))
        assert t[k] >= t_kill - STATE_PERIOD - IN_FLIGHT * SPEED
        assert t[k + 1] <= flown.alive[name] + JOIN
        assert np.sort(gaps)[-2] < 1.0  # and no other gap
        assert t[-1] > flown.end - 2.0
