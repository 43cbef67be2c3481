"""deploy/: the shipped Zenoh configs and unit files, and a walk-through of a per-service
deployment on loopback: router from its config, each service from its own entry point
(as systemd starts them), `smc start` announcing the mission."""

import configparser
import os
import re
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest
import zenoh

from smc.launch.launcher import Proc, free_port, wait_port
from smc.messages import TrajectoryCommand, TruePose
from smc_services.recorder.mcap_log import read_mcap

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"
BIN = Path(sys.executable).parent


@pytest.mark.parametrize("name", ["router", "client", "router-tls", "client-tls",
                                  "router-secure", "client-secure"])
def test_zenoh_configs_load_and_never_scout_by_multicast(name):
    cfg = zenoh.Config.from_file(str(DEPLOY / "zenoh" / f"{name}.json5"))
    assert cfg.get_json("scouting/multicast/enabled") == "false"
    mode = cfg.get_json("mode").strip('"')
    assert mode == ("router" if name.startswith("router") else "client")
    if name.endswith(("tls", "secure")):
        eps = cfg.get_json("listen/endpoints" if mode == "router" else "connect/endpoints")
        assert "tls/" in eps
    if name == "router-secure":
        assert "dictionary_file" in cfg.get_json("transport/auth/usrpwd")
        assert cfg.get_json("access_control/enabled") == "true"
    if name == "client-secure":
        assert "SERVICE_USER" in cfg.get_json("transport/auth/usrpwd/user")


def test_a_unit_for_every_service_and_entry_points_exist():
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    units = sorted(p.name for p in (DEPLOY / "systemd").glob("*.service"))
    assert units == sorted(["smc-router.service", "smc-coordinator.service",
                            "smc-fusion.service", "smc-recorder.service",
                            "smc-vehicle-sim@.service", "smc-atr-sensor@.service",
                            "smc-autopilot-bridge@.service", "smc-viewer.service"])
    for u in units:
        cp = configparser.ConfigParser(interpolation=None)
        cp.read(DEPLOY / "systemd" / u)
        exe = Path(cp["Service"]["ExecStart"].split()[0]).name
        assert exe in scripts, (u, exe)
        if "@" in u:
            assert "--id %i" in cp["Service"]["ExecStart"]
        # checkpoints for a restart, in systemd's state folder (the viewer keeps no state)
        if u not in ("smc-router.service", "smc-viewer.service"):
            assert "--state ${SMC_STATE}" in cp["Service"]["ExecStart"], u
            assert cp["Service"]["StateDirectory"] == "smc", u
    env = dict(line.split("=", 1) for line in (DEPLOY / "smc.env").read_text().splitlines()
               if line and not line.startswith("#"))
    assert env["SMC_STATE"].startswith("/var/lib/smc/")


def _client_config(tmp: Path, port: int) -> Path:
    text = (DEPLOY / "zenoh" / "client.json5").read_text()
    text = text.replace("GROUND_STATION:7447", f"127.0.0.1:{port}")
    p = tmp / "client.json5"
    p.write_text(text)
    return p


def _router_config(tmp: Path, port: int) -> Path:
    text = (DEPLOY / "zenoh" / "router.json5").read_text()
    text = re.sub(r"tcp/0\.0\.0\.0:7447", f"tcp/127.0.0.1:{port}", text)
    p = tmp / "router.json5"
    p.write_text(text)
    return p


def _peek(path) -> str:
    return path.read_text() if path.exists() else ""


@pytest.mark.zenoh
def test_service_by_service_deployment(tmp_path):
    port = free_port()
    router_cfg, client_cfg = _router_config(tmp_path, port), _client_config(tmp_path, port)
    env = dict(os.environ)
    common = ["--scenario", "bimodal", "--zenoh", str(client_cfg), "--mission", "field"]
    procs: list[Proc] = []
    starters: list[subprocess.Popen] = []

    def start(name, argv):
        log = tmp_path / f"{name}.log"
        with open(log, "wb") as f:
            p = subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT,
                                 stdin=subprocess.DEVNULL, env=env)
        procs.append(Proc(name, name, 0, p, log))
        return procs[-1]

    try:
        router = start("router", [str(BIN / "smc-router"), "--config", str(router_cfg)])
        wait_port(port, router)
        start("recorder", [str(BIN / "smc-recorder"), *common, "--log",
                           str(tmp_path / "field.mcap")])
        start("fusion", [str(BIN / "smc-fusion"), *common])
        start("coordinator", [str(BIN / "smc-coordinator"), *common])
        for i in range(2):
            start(f"vehicle-sim-{i}", [str(BIN / "smc-vehicle-sim"), *common, "--id", str(i)])
            start(f"atr-sensor-{i}", [str(BIN / "smc-atr-sensor"), *common, "--id", str(i)])
        starter = subprocess.Popen(
            [str(BIN / "smc"), "start", *common, "--speed", "20", "--duration", "30",
             "--timeout", "90"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            env=env, stdin=subprocess.DEVNULL)
        starters.append(starter)
        time.sleep(0.5)
        while starter.poll() is None and "starts" not in _peek(tmp_path / "coordinator.log"):
            time.sleep(0.1)
        second = subprocess.run(  # while the first runs: refused, named
            [str(BIN / "smc"), "start", *common, "--speed", "20", "--timeout", "30"],
            capture_output=True, text=True, timeout=120, env=env, stdin=subprocess.DEVNULL)
        assert second.returncode == 1, (second.stdout, second.stderr)
        assert "mission field is already running" in second.stderr
        out, err = starter.communicate(timeout=180)
        assert starter.returncode == 0, err
        assert "mission field started" in out
        assert not [p.name for p in procs if p.popen.poll() is not None]
    finally:
        for st in starters:
            if st.poll() is None:
                st.kill()
                st.wait()
        for p in reversed(procs):
            if p.popen.poll() is None:
                p.popen.terminate()
        for p in reversed(procs):
            try:
                p.popen.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.popen.kill()
                p.popen.wait()
    for p in procs:
        assert p.popen.returncode == 0, (p.name, p.log.read_text()[-2000:])
    _, messages = read_mcap(tmp_path / "field.mcap")
    cmds = {m.vehicle for _, _, m in messages if isinstance(m, TrajectoryCommand)}
    poses = [m for _, _, m in messages if isinstance(m, TruePose)]
    assert cmds == {0, 1} and max(p.t for p in poses) > 25.0  # bimodal has 2 vehicles
