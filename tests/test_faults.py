"""Checkpoint files, log segments and the tracker's state (units, no processes), and one
smoke test of a restart of real processes over Zenoh.

What each kind of restart keeps and loses is asserted exactly in test_restarts.py, in
process and from a seed; here a SIGKILLed coordinator, respawned mid-mission, rejoins from
its checkpoint file and the mission flies on. Timeouts are hang guards only: how long a
respawned process takes to rejoin is a figure of `make bench`, not an assertion.
"""

from __future__ import annotations

import logging
import re

import numpy as np
import pytest

from smc import scenario as scenarios
from smc.launch import launcher
from smc.messages import MissionStatus, TrajectoryCommand, VehicleState
from smc.mission import Mission as MissionModel
from smc.runtime import checkpoint
from smc.runtime.checkpoint import Checkpoints
from smc.runtime.service import Context
from smc_services.fusion import tracker_for
from smc_services.recorder import mcap_log
from smc_services.recorder.mcap_log import read_log, read_mcap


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


# -- a restart over Zenoh --------------------------------------------------------------------------
@pytest.mark.zenoh
def test_a_killed_coordinator_respawns_from_its_checkpoint_file_and_the_mission_flies_on(
        tmp_path):
    sc = scenarios.load("bimodal")
    # mission s, at x10; the mission's T_f (120 s) lies well beyond where the test stops
    # (45 s, or 10 s after a respawn that a loaded machine slowed): a coordinator that came
    # back after T_f would find the mission over, with no status of its own to show
    kill_at, end = 20.0, 45.0
    with launcher.ProcessMission(sc, tmp_path, vehicles=2, speed=10.0, duration=120.0,
                                 mission="restart") as m:
        m.bring_up(timeout=120)
        m.start_mission()
        m.fly_until(kill_at)
        t_kill = m.kill("coordinator")
        t_respawn = m.restart("coordinator", timeout=120)
        m.fly_until(max(end, m.mission_time() + 10.0), check=True)  # every process alive
    returncodes = {p.name: p.popen.returncode for p in m.launch.procs.values()}
    log = m.launch.procs["coordinator"].log.read_text()
    _, messages = read_log(m.launch.mcap)
    assert returncodes == {n: 0 for n in returncodes}, returncodes
    assert "--- restart 1 of coordinator ---" in log and "Traceback" not in log, log[-2000:]
    assert (tmp_path / "state" / "coordinator.ckpt").is_file()
    found = re.search(r"restored the coverage state of t=([\d.]+) .*: phi [\d.e+-]+, "
                      r"(\d+) replans", log)
    assert found, log[-2000:]
    t_ck, replans_ck = float(found[1]), int(found[2])
    status = [msg for _, _, msg in messages if isinstance(msg, MissionStatus)]
    before = [s for s in status if s.t < t_kill]
    after = [s for s in status if s.t > t_respawn]
    assert before and after, "no status on one side of the restart"
    assert t_ck <= t_kill
    assert after[0].replans >= replans_ck > 0  # goes on counting: not a fresh coordinator
    cmds = [msg for _, _, msg in messages if isinstance(msg, TrajectoryCommand)]
    seq_before = max(c.seq for c in cmds if c.issued < t_kill)
    assert {c.vehicle for c in cmds if c.issued > t_respawn} == {0, 1}
    assert min(c.seq for c in cmds if c.issued > t_respawn) > seq_before
    assert [msg for _, _, msg in messages if isinstance(msg, VehicleState)
            and msg.t > t_respawn and msg.mode == "tracking"], "never tracking again"
