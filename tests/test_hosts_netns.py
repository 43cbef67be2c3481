"""Hosts in network namespaces (`smc run --hosts`): the ground station and three vehicle
hosts, each with its own Zenoh router, linked over veth datalinks; one vehicle's link cut
for 10 s mid-mission. Needs root (network namespaces); skipped otherwise, with the reason.
Everything the run made (namespaces, links) is gone afterwards, also when it fails."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from processes import children_of

from smc import scenario as scenarios
from smc.launch.netns import Netns, NetnsError, namespaces
from smc.messages import Look, MissionStatus, TrajectoryCommand, VehicleState
from smc.mission import Mission
from smc_services.recorder.log_merge import merge_logs, run_logs
from smc_services.recorder.mcap_log import read_log
from smc_services.vehicle_sim import STATE_HISTORY

BIN = Path(sys.executable).parent
ROOT = os.geteuid() == 0
needs_root = pytest.mark.skipif(not ROOT, reason="network namespaces need root")
CUT_AT, CUT_FOR, SPEED, DURATION = 15.0, 10.0, 2.0, 45.0


def _ours() -> list[str]:
    return [n for n in namespaces() if n.startswith(f"smc{os.getpid()}-")]


@needs_root
def test_namespaces_are_made_linked_and_removed():
    net = Netns(["ground", "uav0", "uav1"])
    with net:
        assert len(_ours()) == 3
        probe = [*net.prefix("uav1"), sys.executable, "-c",
                 "import socket; socket.create_connection(('10.77.0.1', 9), 1)"]
        err = subprocess.run(probe, capture_output=True, text=True).stderr
        assert "ConnectionRefused" in err  # the ground's kernel answered over the link
        net.cut("uav1")
        err = subprocess.run(probe, capture_output=True, text=True).stderr
        assert "ConnectionRefused" not in err  # no route, or a timeout: the link is down
        net.restore("uav1")
    assert _ours() == []
    assert "s" + str(os.getpid()) not in subprocess.run(["ip", "link"], capture_output=True,
                                                         text=True).stdout


def test_without_root_hosts_is_a_usage_error(tmp_path):
    if ROOT:
        with pytest.raises(ValueError):
            Netns(["ground"])  # a ground station alone has no datalink
        return
    with pytest.raises(NetnsError, match="root"):
        Netns(["ground", "uav0"]).up()


@needs_root
@pytest.mark.zenoh
@pytest.mark.timeout(300)
def test_a_cut_vehicle_loiters_on_board_rejoins_and_nothing_it_did_is_lost(tmp_path):
    """3 vehicle hosts, vehicle 1's datalink cut for 10 s mid-mission (issue 15)."""
    out = tmp_path / "run"
    p = subprocess.run(
        [str(BIN / "smc"), "run", "search", "--vehicles", "3", "--speed", f"{SPEED:g}",
         "--duration", f"{DURATION:g}", "--hosts", "--cut", f"1:{CUT_AT:g}:{CUT_FOR:g}",
         "--out", str(out), "--quiet"], capture_output=True, text=True, timeout=280,
        stdin=subprocess.DEVNULL)
    assert _leftovers() == [], "namespaces left behind"
    assert not children_of(out)
    assert p.returncode == 0, p.stderr  # the on-board log filled the cut (merged export)
    sc = scenarios.load("search")
    mission = Mission.from_scenario(sc, vehicles=3)
    back = CUT_AT + CUT_FOR
    # the ground heard vehicle 1 before and after the cut, not in it (it recorded, once the
    # link was back, the states the vehicle's host still kept of the cut: recovered)
    _, ground = read_log(out / "mission.mcap")
    heard = np.array([(at, m.t) for at, _, m in ground
                      if isinstance(m, VehicleState) and m.vehicle == 1])
    at1, t1 = heard.T
    assert (at1 < CUT_AT).any() and (at1 > back).any()
    assert not ((at1 > CUT_AT + 1.0) & (at1 < back - 1.0)).any()
    assert ((t1 > back - STATE_HISTORY) & (t1 < back - 1.0) & (at1 > back)).any()
    # ...and within 5 s of its link it is heard, commanded and tracking again
    assert t1[t1 > back].min() < back + 5.0
    commands = [m for _, _, m in ground if isinstance(m, TrajectoryCommand)]
    again = [c.issued for c in commands if c.vehicle == 1 and c.issued > back]
    assert again and min(again) < back + 5.0
    # the others were replanned through the cut: a command for each every replan period
    for v in (0, 2):
        issued = sorted(c.issued for c in commands if c.vehicle == v
                        and CUT_AT <= c.issued <= back)
        assert len(issued) >= CUT_FOR - 2 and max(np.diff(issued)) < 2.5, (v, issued)
    status = [m for _, _, m in ground if isinstance(m, MissionStatus)]
    assert all(0 in s.live and 2 in s.live for s in status if 5.0 < s.t < DURATION - 2)
    # on board, merged: its whole track, looping in its fence on its last command's
    # end (stale: loiter) while cut off, tracking again after; every look it made
    merged = merge_logs(run_logs(out))
    states = [m for _, _, m in merged.messages if isinstance(m, VehicleState)
              and m.vehicle == 1 and m.t <= DURATION]
    t = np.array([s.t for s in states])
    period = 1.0 / sc.vehicle_sim.state_rate
    assert t.min() < 1.0 and t.max() > DURATION - 1.0
    assert np.diff(t).max() <= 2 * period + 1e-6, np.diff(t).max()
    cut_off = [s for s in states if CUT_AT + 5.0 < s.t < back]
    assert cut_off and {s.mode for s in cut_off} == {"loiter"}
    assert all(mission.vehicle_fence.contains_point(s.x, s.y) for s in states)
    assert "tracking" in {s.mode for s in states if back < s.t < back + 5.0}
    looks = sorted((m.t, m.seq) for _, _, m in merged.messages if isinstance(m, Look)
                   and m.vehicle == 1 and m.t <= DURATION)
    assert np.diff([lt for lt, _ in looks]).max() <= 2.0 / sc.sensor.look_rate + 1e-6
    seqs = sorted({q for _, q in looks})
    assert seqs == list(range(seqs[0], seqs[-1] + 1))  # none missing
    # ...and fusion fused them: replayed from the vehicle's host once its link was back
    made = {(m.vehicle, m.seq) for _, _, m in merged.messages if isinstance(m, Look)
            and m.t <= DURATION - 2.0}
    said = re.search(r"fused (\d+) looks", (out / "logs" / "fusion.log").read_text())
    assert said and int(said.group(1)) >= len(made), (said and said.group(0), len(made))


def _leftovers() -> list[str]:
    return [n for n in namespaces() if n.startswith("smc")
            and not n.startswith(f"smc{os.getpid()}-")]


@needs_root
@pytest.mark.zenoh
@pytest.mark.timeout(120)
def test_ctrl_c_leaves_no_namespace_and_a_killed_runs_are_swept(tmp_path):
    import signal
    import time

    out = tmp_path / "run"
    run = subprocess.Popen(
        [str(BIN / "smc"), "run", "bimodal", "--vehicles", "1", "--hosts", "--out", str(out),
         "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        stdin=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while not (out / "mission.mcap").exists() and time.monotonic() < deadline:
            time.sleep(0.2)  # the mission has started: every namespace is up
        assert [n for n in namespaces() if n.startswith(f"smc{run.pid}-")]
        run.send_signal(signal.SIGINT)
        _, err = run.communicate(timeout=60)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    assert run.returncode == 130, err
    assert not [n for n in namespaces() if n.startswith(f"smc{run.pid}-")]
    assert not children_of(out)
    # a run killed outright leaves its namespaces; the next run sweeps them (its pid is gone)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    left = Netns(["ground", "uav0"], run=str(dead.pid)).up()
    assert len([n for n in namespaces() if n.startswith(f"smc{dead.pid}-")]) == 2
    with Netns(["ground", "uav0"]):
        assert not [n for n in namespaces() if n.startswith(f"smc{dead.pid}-")]
    left.made.clear()
