"""`smc run --autopilot mavlink`: each vehicle a simulated PX4 (mavlink-sim, which MAVSDK
flies in tests/test_mavlink_sim.py) flown by an autopilot-bridge over UDP on loopback, in
the vehicle simulator's place. The outputs are what the autopilots reported."""

from __future__ import annotations

import csv
import re
import subprocess
import sys

import pytest
from processes import children_of

from smc.messages import MissionStatus, TrajectoryCommand, TruePose, VehicleState
from smc_services.recorder.mcap_log import read_mcap


@pytest.mark.zenoh
def test_a_mission_flown_through_mavlink_autopilots(tmp_path):
    out = tmp_path / "run"
    p = subprocess.run(
        [sys.executable, "-m", "smc.app.cli", "run", "bimodal", "--vehicles", "2",
         "--autopilot", "mavlink", "--speed", "5", "--duration", "60", "--out", str(out),
         "--quiet"], capture_output=True, text=True, timeout=240, stdin=subprocess.DEVNULL)
    assert p.returncode == 0, p.stderr[-3000:]
    said = re.search(r"through MAVLink autopilots.*tracking error median ([\d.]+) ft, p99 "
                     r"([\d.]+)", p.stdout)
    assert said, p.stdout
    _, messages = read_mcap(out / "mission.mcap")
    assert not any(isinstance(m, TruePose) for _, _, m in messages)  # no simulator's truth
    states = [m for _, _, m in messages if isinstance(m, VehicleState)]
    for v in (0, 1):
        mine = [s for s in states if s.vehicle == v]
        assert len(mine) >= 0.9 * 60 * 10  # the bridge's states at the state rate
        assert {"waiting", "tracking"} <= {s.mode for s in mine}  # armed, then offboard
        assert max(s.z for s in mine) > 40.0  # took off to its layer (ft)
    assert {m.vehicle for _, _, m in messages if isinstance(m, TrajectoryCommand)} == {0, 1}
    # what each autopilot said reached the coordinator's MissionStatus
    status = [m for _, _, m in messages if isinstance(m, MissionStatus)]
    mid = [s for s in status if 20.0 < s.t < 50.0]
    assert mid and all(set(s.autopilots) == {0, 1} for s in mid)
    assert all(a.startswith("offboard, armed, engaged") for a in mid[-1].autopilots.values())
    with open(out / "trajectory.csv") as f:  # what the autopilots reported
        rows = list(csv.DictReader(f))
    assert {r["vehicle"] for r in rows} == {"0", "1"}
    for v in (0, 1):
        log = (out / "logs" / f"autopilot-bridge-{v}.log").read_text()
        for said in ("pre-flight checks passed", "MAV_CMD_DO_SET_MODE: accepted",
                     "MAV_CMD_COMPONENT_ARM_DISARM: accepted",
                     "sent MAV_CMD_NAV_RETURN_TO_LAUNCH"):
            assert said in log, (v, said)
        sim = (out / "logs" / f"mavlink-sim-{v}.log").read_text()
        assert "-> OFFBOARD" in sim and "Armed" in sim
    assert not children_of(out)  # every process stopped, the simulated autopilots too
