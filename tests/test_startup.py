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
# what only a mission with a [safety] filter loads: its barriers, QP and compiled kernels
SAFETY = ["smc.safety", "smc.safety.barriers", "smc.safety.kernel", "smc.safety.qp",
          "smc.safe_rollout"]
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


def test_a_mission_without_a_safety_filter_imports_none_of_its_modules_nor_scipy_fft(
        tmp_path):
    code = (f"from smc.app import cli\nassert cli.main(['sim', 'bimodal', '--duration', '5', "
            f"'--out', {str(tmp_path)!r}, '--quiet', '--no-figures']) == 0")
    assert loaded_after(code, SAFETY + ["scipy.fft"]) == []  # numpy's DCT: smc.basis.dct2


def test_a_mission_with_a_safety_filter_loads_it():
    """The other side of the boundary: `crowded` builds its filter and flies through it."""
    code = ("from smc import scenario\nfrom smc.mission import Mission, make_planner\n"
            "from smc.coverage import CoverageState\n"
            "m = Mission.from_scenario(scenario.load('crowded'), vehicles=2)\n"
            "p = make_planner(m)\nassert p.safety is not None\n"
            "p.plan(m.start, CoverageState(m.basis, m.region, m.mu), m.altitudes, n_steps=2)")
    assert loaded_after(code, SAFETY) == SAFETY


def test_sim_builds_with_the_gc_off_and_turns_it_back_on(tmp_path):
    """Start-up runs without cyclic GC passes (what it builds is frozen before the loop);
    the GC is on again after the run, and after a mission refused before it was built."""
    code = ("import gc\nfrom smc.app import cli, simulated\nfrozen = []\n"
            "def freeze(f=simulated.freeze_gc):\n    frozen.append(gc.isenabled())\n    f()\n"
            "    assert gc.isenabled()\n"
            "simulated.freeze_gc = freeze\n"
            f"args = ['sim', 'bimodal', '--out', {str(tmp_path)!r}, '--quiet', '--no-figures']\n"
            "assert cli.main(args + ['--duration', '5']) == 0 and gc.isenabled()\n"
            "assert frozen == [False]\n"
            "assert cli.main(args + ['--duration', '1e9', '--force']) == 2 and gc.isenabled()")
    assert loaded_after(code, []) == []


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
