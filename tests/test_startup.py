"""A CLI that starts at once (issue 17, item 2), checked by what is imported, not by the
clock (the machines are shared; `make bench` shows the times): `smc --help` imports no
numpy, `smc sim` none of what only some missions need, and `--no-figures` writes the data
files without a figure (nor matplotlib)."""

from __future__ import annotations

import json
import subprocess
import sys

from smc import scenario
from smc.app.simulated import build
from smc.mission import Mission
from smc_services.recorder.mcap_log import McapSink

# what a command pays for only when it needs it: the RLS filters' filterpy (and the
# scipy.stats it imports), the figures' matplotlib, the safety filter's daqp, Zenoh
HEAVY = ["filterpy", "scipy.stats", "matplotlib", "daqp", "zenoh"]
DATA = ["trajectory.csv", "commands.csv", "metric.csv", "prior.npz"]


def loaded_after(code: str, modules: list[str]) -> list[str]:
    """Which of `modules` a fresh interpreter has imported after running `code`."""
    probe = (f"{code}\nimport json, sys\n"
             f"print(json.dumps([m for m in {modules!r} if m in sys.modules]))")
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                          timeout=300, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.splitlines()[-1])


def smc(*args):
    proc = subprocess.run([sys.executable, "-m", "smc.app.cli", *args], capture_output=True,
                          text=True, timeout=300, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stderr
    return proc


def test_importing_the_cli_imports_nothing_heavy():
    assert loaded_after("import smc.app.cli", HEAVY + ["numpy"]) == []


def test_help_imports_no_numpy_nor_any_command():
    code = ("from smc.app import cli\ntry:\n    cli.main(['--help'])\n"
            "except SystemExit:\n    pass")
    assert loaded_after(code, HEAVY + ["numpy", "smc.scenario", "smc.mission",
                                       "smc_services"]) == []


def test_a_mission_without_targets_filter_or_figures_imports_none_of_them(tmp_path):
    code = (f"from smc.app import cli\nassert cli.main(['sim', 'bimodal', '--duration', '5', "
            f"'--out', {str(tmp_path)!r}, '--quiet', '--no-figures']) == 0")
    assert loaded_after(code, HEAVY) == []


def test_sim_no_figures_writes_the_data_files_and_no_figure(tmp_path):
    proc = smc("sim", "search", "--vehicles", "2", "--duration", "30", "--seed", "3",
               "--out", str(tmp_path), "--quiet", "--no-figures", "--timings")
    for name in DATA + ["targets.csv", "truth.csv"]:
        assert (tmp_path / name).stat().st_size > 0, name
    assert not list(tmp_path.glob("*.png"))
    assert "search: 2 vehicle(s)" in proc.stdout and "phi" in proc.stdout
    assert "smc: timings: start-up " in proc.stderr and " loop " in proc.stderr


def test_ideal_sim_no_figures_writes_no_figure(tmp_path):
    smc("sim", "bimodal", "--ideal", "--duration", "20", "--out", str(tmp_path), "--quiet",
        "--no-figures")
    assert (tmp_path / "trajectory.csv").stat().st_size > 0
    assert not list(tmp_path.glob("*.png"))


def test_export_no_figures_writes_the_data_files_and_no_figure(tmp_path):
    mission = Mission.from_scenario(scenario.load("bimodal"), vehicles=2, duration=20.0)
    sm = build(mission)
    sm.run_until(mission.duration)
    sm.stop()
    log = tmp_path / "mission.mcap"
    sink = McapSink(log, mission.scenario, "sim", run=0.0)
    for t, key, msg in sm.sink.messages:
        sink.write(t, key, msg)
    sink.close()
    smc("export", str(log), "--out", str(tmp_path / "out"), "--no-figures")
    for name in DATA:
        assert (tmp_path / "out" / name).stat().st_size > 0, name
    assert not list((tmp_path / "out").glob("*.png"))
