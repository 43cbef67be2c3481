"""Each host keeps its own log, and `smc export` merges the logs of all hosts into one
timeline: the recorder on board a vehicle's host records that vehicle's keys alone
(`--vehicle I`), and a message two recorders heard is kept once, one that only the vehicle's
log has (its states while its datalink was down) is kept. Unit level with real messages
(an in-process mission, its ground and on-board recorders); a real `smc run --hosts` with a
cut, merged, is tests/test_hosts_netns.py's."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from smc import scenario
from smc.app.export import collect
from smc.app.simulated import build
from smc.messages import MissionStart, TruePose, VehicleState
from smc.mission import Mission
from smc.runtime.bus import Keys, key_matches
from smc_services.recorder import MemorySink
from smc_services.recorder.log_merge import OtherRun, merge_logs, run_logs
from smc_services.recorder.mcap_log import McapSink, read_log
from smc_services.recorder.recorded import recorded

BIN = Path(sys.executable).parent
ROOT = os.geteuid() == 0
GAP = (4.0, 6.0)  # mission s: vehicle 1 unheard at the ground (its link down)
HEARD_LATER = 0.01  # s: the on-board recorder hears its own vehicle this much earlier
PERIOD = 0.1  # s: the states' period (bimodal's [vehicle_sim] state_rate, 10 Hz)


@pytest.fixture(scope="module")
def flown():
    """10 s of bimodal in process with 2 vehicles, a recorder on board vehicle 1 beside the
    ground's: (scenario, the ground's messages, the on-board one's)."""
    sm = build(Mission.from_scenario(scenario.load("bimodal"), vehicles=2, duration=10.0))
    on_board = MemorySink()
    node = sm.add("recorder", 2, sink=on_board, vehicle=1)
    sm.sim.schedule(0.0, node.service.start)
    sm.run_until(10.0)
    return sm.mission.scenario, sm.sink.messages, on_board.messages


def write(path: Path, sc, messages, mission: str = "sim", run: float = 1.0e9) -> Path:
    sink = McapSink(path, sc, mission, run=run, speed=1.0)
    sink.write(0.0, f"smc/{mission}/mission/start",
               MissionStart(mission=mission, wall_start=run, speed=1.0, duration=10.0))
    for t, key, msg in messages:
        sink.write(t, key, msg)
    sink.close()
    return path


def in_gap(t: float, key: str) -> bool:
    return GAP[0] <= t < GAP[1] and "/1/" in key


def _states(messages, vehicle: int) -> list[VehicleState]:
    return [m for _, _, m in messages if isinstance(m, VehicleState) and m.vehicle == vehicle]


def _longest_gap(messages, vehicle: int) -> float:
    """The longest time between two samples of the vehicle's track (export.collect)."""
    tracks, _, _ = collect(messages)
    return float(np.diff(tracks.by_vehicle[vehicle][:, 0]).max())


def test_the_on_board_recorder_records_its_vehicle_alone(flown):
    _, ground, on_board = flown
    keys = {k for _, k, _ in on_board}
    mine = recorded(Keys("sim"), 1, 2).messages
    assert keys and all(any(key_matches(e, k) for e in mine) for k in keys)
    assert {"smc/sim/vehicle/1/state", "smc/sim/sim/vehicle/1/truth",
            "smc/sim/vehicle/1/command", "smc/sim/sensor/1/look"} <= keys
    assert not any("/0/" in k or "coordinator" in k or "fusion" in k for k in keys)
    # ...every state of its vehicle the ground recorder heard, it heard too
    assert _states(on_board, 1) == _states(ground, 1)
    with pytest.raises(ValueError, match="--id 2"):
        recorded(Keys("sim"), 1, 0)


def test_merging_keeps_every_message_once_fills_a_gap_in_time_order(flown, tmp_path):
    sc, ground, on_board = flown
    cut = [(t, k, m) for t, k, m in ground if not in_gap(t, k)]
    run = tmp_path / "run"
    write(run / "mission.mcap", sc, cut)
    write(run / "hosts" / "uav1" / "mission.mcap", sc,
          [(max(0.0, t - HEARD_LATER), k, m) for t, k, m in on_board])
    assert run_logs(run) == [run / "mission.mcap", run / "hosts/uav1/mission.mcap"]
    merged = merge_logs(run_logs(run))
    _, alone = read_log(run / "mission.mcap")
    filled = [(k, m) for t, k, m in on_board if in_gap(t, k)]
    assert filled and merged.added == [len(alone), len(filled)]
    # every message once: the ground's (at its times) and what only the vehicle's log had
    got = [(k, m) for _, k, m in merged.messages]
    assert sorted(map(repr, got)) == sorted(map(repr, [(k, m) for _, k, m in alone]
                                                + filled))
    times = [t for t, _, _ in merged.messages]
    assert times == sorted(times)
    # vehicle 1's track: no gap over 2 state periods merged; the ground's alone has one
    assert _longest_gap(alone, 1) > GAP[1] - GAP[0] - PERIOD
    assert _longest_gap(merged.messages, 1) <= 2 * PERIOD + 1e-6
    assert sum(isinstance(m, TruePose) for _, m in filled) > 0


def test_a_log_of_another_mission_or_run_is_refused(flown, tmp_path):
    sc, ground, on_board = flown
    ours = write(tmp_path / "a" / "mission.mcap", sc, ground)
    other = write(tmp_path / "b" / "mission.mcap", sc, on_board, mission="other")
    later = write(tmp_path / "c" / "mission.mcap", sc, on_board, run=2.0e9)
    with pytest.raises(OtherRun, match="'other'"):
        merge_logs([ours, other])
    with pytest.raises(OtherRun, match="run 2000000000.0"):
        merge_logs([ours, later])
    p = subprocess.run([str(BIN / "smc"), "export", str(ours), str(later), "--out",
                        str(tmp_path / "e")], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and p.stderr.count("\n") == 1, p.stderr
    assert "not merged" in p.stderr and not (tmp_path / "e").exists()
