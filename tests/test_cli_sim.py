"""`smc sim` end to end, as a user runs it: the files, their layout, determinism, errors."""

import re
import subprocess
import sys

import numpy as np
import pytest

from smc.app import records


def smc(*args, check=True):
    proc = subprocess.run([sys.executable, "-m", "smc.app.cli", *args], capture_output=True,
                          text=True, timeout=300)
    if check and proc.returncode != 0:
        raise AssertionError(f"smc {' '.join(args)} failed:\n{proc.stderr}")
    return proc


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim")
    proc = smc("sim", "bimodal", "--vehicles", "2", "--duration", "120", "--seed", "7",
               "--out", str(out), "--quiet")
    return out, proc


def test_writes_every_file(run):
    out, proc = run
    for name in ("trajectory.csv", "commands.csv", "metric.csv", "prior.npz", "trajectory.png",
                 "metric.png", "tracking.png"):
        assert (out / name).stat().st_size > 0, name
    assert (out / "trajectory.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "bimodal: 2 vehicle(s)" in proc.stdout and "phi" in proc.stdout
    assert re.search(r"tracking error median [\d.]+ ft, p99 [\d.]+ ft", proc.stdout)


def test_trajectory_csv_layout(run):
    out, _ = run
    lines = (out / "trajectory.csv").read_text().splitlines()
    assert lines[0] == "t,vehicle,x,y,z,heading,speed,turn_rate"
    tr = records.read_trajectory(out / "trajectory.csv")
    assert tr["x"].shape[1] == 2
    dt = np.diff(tr["t"])
    assert dt.max() <= 0.1 + 1e-9  # 10 Hz of mission time or finer
    assert tr["t"][0] == 0.0 and tr["t"][-1] == pytest.approx(120.0)
    assert len(set(np.round(tr["z"][-1]))) == 2  # each vehicle its own altitude layer
    cmd = records.read_trajectory(out / "commands.csv")
    assert (open(out / "commands.csv").readline().strip()
            == "t,vehicle,x,y,z,heading,speed,turn_rate")
    # the planner's commands respect its model's limits; the vehicle flies them closely
    assert (cmd["speed"] >= 5.0 - 1e-6).all() and (cmd["speed"] <= 10.0 + 1e-6).all()
    assert sorted(set(cmd["z"][-1])) == [50.0, 100.0]


def test_metric_and_prior_files(run):
    out, _ = run
    assert (out / "metric.csv").read_text().splitlines()[0] == "t,phi"
    metric = np.loadtxt(out / "metric.csv", delimiter=",", skiprows=1)
    assert metric[0, 0] > 0 and metric[-1, 0] == pytest.approx(120.0)
    assert metric[-1, 1] < metric[10, 1]
    prior = np.load(out / "prior.npz")
    assert prior["density"].shape == (50, 50)
    assert prior["x_edges"].shape == (51,) and prior["y_edges"].shape == (51,)
    # indexed [ix, iy]: the narrow Gaussian peaks near (65, 135) ft
    ix, iy = np.unravel_index(np.argmax(prior["density"]), (50, 50))
    assert 55 < prior["x_edges"][ix] < 75 and 125 < prior["y_edges"][iy] < 145


def test_same_seed_gives_identical_files(run, tmp_path):
    out, _ = run
    smc("sim", "bimodal", "--vehicles", "2", "--duration", "120", "--seed", "7",
        "--out", str(tmp_path), "--quiet")
    assert (tmp_path / "trajectory.csv").read_bytes() == (out / "trajectory.csv").read_bytes()
    assert (tmp_path / "metric.csv").read_bytes() == (out / "metric.csv").read_bytes()


def test_bad_scenario_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'x'\n[vehicles]\nspeed = [10.0, 5.0]\n")
    proc = smc("sim", str(bad), "--out", str(tmp_path / "o"), check=False)
    assert proc.returncode == 2
    assert "bad.toml" in proc.stderr and "vehicles.speed" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_bad_arguments_are_rejected(tmp_path):
    proc = smc("sim", "bimodal", "--vehicles", "0", "--out", str(tmp_path), check=False)
    assert proc.returncode == 2 and "positive" in proc.stderr


def test_ideal_model_mode(tmp_path):
    proc = smc("sim", "uniform", "--ideal", "--duration", "60", "--out", str(tmp_path),
               "--quiet")
    assert "ideal model" in proc.stdout
    tr = records.read_trajectory(tmp_path / "trajectory.csv")
    assert (tr["speed"] >= 5.0 - 1e-6).all() and (tr["speed"] <= 10.0 + 1e-6).all()
