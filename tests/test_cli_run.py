"""`smc run` and `smc export` as a user runs them: real processes over Zenoh, logs,
files, a clean stop on Ctrl-C, a non-zero exit naming a service that died, and a record
that survives a killed recorder."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from processes import children_of
from test_mcap_log import check_log

from smc import scenario
from smc.launch import launcher
from smc_services.recorder.mcap_log import read_mcap

pytestmark = pytest.mark.zenoh

SERVICES = ["router", "recorder", "fusion", "coordinator", "atr-sensor-0", "atr-sensor-1",
            "vehicle-sim-0", "vehicle-sim-1"]


def smc_run(out, *extra, duration="30", speed="10"):
    return subprocess.Popen(
        [sys.executable, "-m", "smc.app.cli", "run", "bimodal", "--vehicles", "2", "--speed", speed,
         "--duration", duration, "--out", str(out), "--quiet", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)


def wait_for(predicate, timeout=60.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.1)
    return False


def started(out) -> bool:
    log = out / "logs" / "coordinator.log"
    return log.exists() and "starts" in log.read_text()


def coordinator_once_started(out) -> int:
    """The pid of the run's coordinator, once the mission has started."""
    assert wait_for(lambda: started(out)), "mission never started"
    found = subprocess.run(["pgrep", "-f", f"smc_services.coordinator --scenario {out}"],
                           capture_output=True, text=True).stdout.split()
    assert found
    return int(found[0])


def test_run_writes_logs_log_and_files_and_export_reproduces_them(tmp_path, reap):
    out = tmp_path / "run"
    wall = time.time()
    p = smc_run(out)
    reap.append(p)
    stdout, stderr = p.communicate(timeout=240)
    assert p.returncode == 0, stderr
    # the log as Foxglove reads it: chunked, indexed, wall clock, valid against its schemas
    kinds = check_log(out / "mission.mcap", (wall, time.time()))
    assert kinds["smc.VehicleState"] > 100 and kinds["smc.MissionStart"] >= 1
    # ...and as a 3D scene: the well-known channels beside the raw ones
    for well_known in ("foxglove.SceneUpdate", "foxglove.Grid", "foxglove.FrameTransforms",
                       "foxglove.PosesInFrame", "smc.view.MissionStatus"):
        assert kinds.get(well_known, 0) >= 3, (well_known, kinds)
    assert "over Zenoh" in stdout and "phi" in stdout
    for name in SERVICES:
        assert (out / "logs" / f"{name}.log").stat().st_size > 0, name
    for name in ("mission.mcap", "trajectory.csv", "commands.csv", "metric.csv", "prior.npz",
                 "trajectory.png", "metric.png", "tracking.png"):
        assert (out / name).stat().st_size > 0, name
    assert not (out / "state").exists()  # smc run cannot restart a service: no checkpoints
    assert not children_of(out)
    again = tmp_path / "again"
    e = subprocess.run([sys.executable, "-m", "smc.app.cli", "export", str(out / "mission.mcap"),
                        "--out", str(again)], capture_output=True, text=True, timeout=120)
    assert e.returncode == 0, e.stderr
    for name in ("trajectory.csv", "commands.csv", "metric.csv"):
        assert (again / name).read_bytes() == (out / name).read_bytes(), name


def test_ctrl_c_stops_everything_cleanly(tmp_path, reap):
    out = tmp_path / "run"
    p = smc_run(out, duration="600")
    reap.append(p)
    assert wait_for(lambda: started(out)), "mission never started"
    time.sleep(1.0)
    p.send_signal(signal.SIGINT)
    stdout, stderr = p.communicate(timeout=60)
    assert p.returncode == 130, stderr
    assert wait_for(lambda: not children_of(out), 10)
    assert (out / "trajectory.csv").exists()  # what was flown is still exported
    for name in SERVICES[1:]:
        assert "stopped" in (out / "logs" / f"{name}.log").read_text(), name


def test_a_dead_service_fails_the_run_by_name(tmp_path, reap):
    out = tmp_path / "run"
    p = smc_run(out, duration="600")
    reap.append(p)
    victim = coordinator_once_started(out)
    os.kill(victim, signal.SIGKILL)
    stdout, stderr = p.communicate(timeout=60)
    assert p.returncode == 1
    assert "service coordinator exited unexpectedly" in stderr
    assert "coordinator.log" in stderr
    assert wait_for(lambda: not children_of(out), 10)


def test_killed_recorder_loses_at_most_a_second(tmp_path):
    speed = 20.0
    with launcher.ProcessMission(scenario.load("bimodal"), tmp_path, vehicles=2, speed=speed,
                          duration=60.0, mission="rec") as m:
        m.bring_up(timeout=90)
        m.start_mission()
        m.fly_until(30.0)
        t_kill = m.kill("recorder")
    _, messages = read_mcap(m.launch.mcap)
    t_last = max(t for t, _, _ in messages)  # the recorder's receipt time, mission s
    lost_wall = (t_kill - t_last) / speed
    assert lost_wall <= 1.0, (t_kill, t_last)
    assert len(messages) > 500
    assert np.isfinite(t_last)


def test_search_runs_over_zenoh_too(tmp_path, reap):
    out = tmp_path / "search"
    p = subprocess.Popen(
        [sys.executable, "-m", "smc.app.cli", "run", "search", "--speed", "10", "--duration",
         "60", "--out", str(out), "--quiet"], stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    reap.append(p)
    stdout, stderr = p.communicate(timeout=240)
    assert p.returncode == 0, stderr
    assert (out / "targets.csv").read_text().startswith(
        "t,track,x,y,cov_trace,p_detect,p_adversarial,status\n")
    truth = (out / "truth.csv").read_text().splitlines()
    assert truth[0] == "target,x,y,adversarial" and len(truth) == 5
    assert (out / "search.png").stat().st_size > 10000
    _, messages = read_mcap(out / "mission.mcap")
    looks = [m for _, _, m in messages if type(m).__name__ == "Look"]
    assert len(looks) >= 50  # one a second, empty ones included


def test_a_frozen_coordinator_fails_the_run_and_says_why(tmp_path, reap):
    """SIGSTOP for 5 s of wall time (50 mission s at x10) of a 60 s mission: the vehicles
    loiter meanwhile; the run says which figure fell short and exits 1, not 0."""
    out = tmp_path / "run"
    p = smc_run(out, duration="60")
    reap.append(p)
    victim = coordinator_once_started(out)
    os.kill(victim, signal.SIGSTOP)
    time.sleep(5.0)
    os.kill(victim, signal.SIGCONT)
    stdout, stderr = p.communicate(timeout=120)
    assert p.returncode == 1, (stdout, stderr)
    assert "smc: error: replans:" in stderr and "expected in 60 s of mission" in stderr
    # said while it happened, by name, and again in the summary
    assert "smc: warning: t=" in stderr and ": coordinator silent: no mission status" in stderr
    assert "smc: warning: during the run: coordinator silent (1x" in stderr
    assert (out / "trajectory.csv").exists()  # what was flown is exported all the same
