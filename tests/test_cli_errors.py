"""Bad input a user can give `smc`: one line naming what was wrong, exit code 2 (README
"Exit codes"), nothing written or lost; and an output folder never mixes two runs."""

from __future__ import annotations

import subprocess
import sys

import pytest


def smc(*args):
    return subprocess.run([sys.executable, "-m", "smc.app.cli", *args], capture_output=True,
                          text=True, timeout=300, stdin=subprocess.DEVNULL)


def one_line_error(proc, *words):
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    for w in words:
        assert w in lines[0], lines[0]


@pytest.mark.parametrize("args, words", [
    (["--seed", "-1"], ["--seed", ">= 0"]),
    (["--seed", "x"], ["--seed"]),
    (["--duration", "900"], ["--duration 900", "T_f = 600"]),
    (["--duration", "0.01"], ["--duration 0.01", "one record sample"]),
    (["--duration", "nan"], ["--duration", "positive"]),
])
def test_bad_flags(tmp_path, args, words):
    one_line_error(smc("sim", "bimodal", "--out", str(tmp_path / "o"), *args), *words)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("scenario, vehicles, words", [
    ("bimodal", "1025", ["vehicles.count", "1..1024", "1025"]),
    # the safety filter's QP is over the whole team: a team it cannot filter in time is
    # refused, not flown unfiltered
    ("crowded", "33", ["vehicles.count", "safety filter", "at most 32", "33"]),
])
def test_a_team_too_large_is_refused(tmp_path, scenario, vehicles, words):
    one_line_error(smc("sim", scenario, "--vehicles", vehicles, "--out", str(tmp_path / "o")),
                   *words)
    assert not (tmp_path / "o").exists()


def test_an_empty_out_is_refused_not_taken_for_the_current_folder(tmp_path):
    p = subprocess.run([sys.executable, "-m", "smc.app.cli", "sim", "bimodal", "--out", ""],
                       capture_output=True, text=True, timeout=300, cwd=tmp_path,
                       stdin=subprocess.DEVNULL)
    one_line_error(p, "--out", "empty path")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("command", ["run", "start"])
def test_a_mission_name_that_is_no_plain_word_is_refused(tmp_path, command):
    args = (["run", "bimodal", "--out", str(tmp_path / "o")] if command == "run" else
            ["start", "--scenario", "bimodal", "--zenoh", str(tmp_path / "z.json5")])
    one_line_error(smc(*args, "--mission", "a/b"), "--mission", "'a/b'", "plain word")
    assert not (tmp_path / "o").exists()


def test_a_speed_no_service_can_keep_is_refused(tmp_path):
    one_line_error(smc("run", "bimodal", "--speed", "1e7", "--out", str(tmp_path)),
                   "--speed", "at most")


def test_an_out_that_is_a_file_is_refused(tmp_path):
    f = tmp_path / "file"
    f.write_text("keep me")
    one_line_error(smc("sim", "bimodal", "--duration", "5", "--out", str(f)), str(f),
                   "is a file")
    assert f.read_text() == "keep me"


def test_an_earlier_run_is_kept_unless_forced(tmp_path):
    out = tmp_path / "run"
    first = smc("sim", "bimodal", "--duration", "5", "--out", str(out), "--quiet")
    assert first.returncode == 0, first.stderr
    (out / "notes.txt").write_text("mine")
    before = (out / "trajectory.csv").read_bytes()
    again = smc("sim", "bimodal", "--duration", "10", "--out", str(out), "--quiet")
    one_line_error(again, "holds an earlier run", "--force")
    assert (out / "trajectory.csv").read_bytes() == before
    forced = smc("sim", "bimodal", "--duration", "10", "--out", str(out), "--quiet",
                 "--force")
    assert forced.returncode == 0, forced.stderr
    assert (out / "trajectory.csv").read_bytes() != before
    assert (out / "notes.txt").read_text() == "mine"  # not ours: left alone


def test_smc_start_without_a_config_or_a_router(tmp_path):
    missing = smc("start", "--scenario", "bimodal", "--zenoh", str(tmp_path / "none.json5"),
                  "--mission", "m")
    one_line_error(missing, "--zenoh", "no such Zenoh config file")
    from smc.launch.launcher import free_port
    from smc.runtime import zenoh_bus as zb

    cfg = zb.write_config(tmp_path / "c.json5",
                          zb.client_config(f"tcp/127.0.0.1:{free_port()}"))  # nobody there
    down = smc("start", "--scenario", "bimodal", "--zenoh", str(cfg), "--mission", "m")
    assert down.returncode == 3, down.stderr
    assert "no Zenoh session" in down.stderr and "Traceback" not in down.stderr


def test_smc_service_runs_the_mavlink_simulator_too_and_says_what_it_lacks():
    one_line_error(smc("service", "mavlink-sim", "--scenario", "bimodal", "--mavlink",
                       "udpout:127.0.0.1:9"), "[region] origin")
    assert smc("service", "coordinator", "--help").returncode == 0
