"""deploy/: the shipped Zenoh configs and unit files, and a walk-through of a per-service
deployment on loopback: router from its config, each service from its own entry point
(as systemd starts them), `smc start` announcing the mission."""

import configparser
import os
import re
import shutil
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


UNITS = DEPLOY / "systemd"
NUMBA = {"smc-coordinator.service", "smc-vehicle-sim@.service"}  # their processes JIT-compile


def _unit(path: Path) -> configparser.ConfigParser:
    cp = configparser.ConfigParser(interpolation=None, strict=False)
    cp.optionxform = str  # systemd's keys are case-sensitive
    cp.read(path)
    return cp


def test_a_unit_for_every_service_and_entry_points_exist():
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    units = sorted(p.name for p in UNITS.glob("*.service"))
    assert units == sorted(["smc-router.service", "smc-coordinator.service",
                            "smc-fusion.service", "smc-recorder.service",
                            "smc-vehicle-sim@.service", "smc-atr-sensor@.service",
                            "smc-autopilot-bridge@.service", "smc-viewer.service"])
    for u in units:
        cp = _unit(UNITS / u)
        exe = cp["Service"]["ExecStart"].split()[0]
        assert exe.startswith("@BIN@/") and Path(exe).name in scripts, (u, exe)
        if "@" in u:
            assert "--id %i" in cp["Service"]["ExecStart"]
        # checkpoints for a restart, in systemd's state folder (the viewer keeps no state)
        if u not in ("smc-router.service", "smc-viewer.service"):
            assert "--state ${SMC_STATE}" in cp["Service"]["ExecStart"], u
            assert cp["Service"]["StateDirectory"] == "smc", u
    env = dict(line.split("=", 1) for line in (DEPLOY / "smc.env").read_text().splitlines()
               if line and not line.startswith("#"))
    assert env["SMC_STATE"].startswith("/var/lib/smc/")
    used = {v for u in units for v in re.findall(r"\$\{(\w+)\}", (UNITS / u).read_text())}
    assert used <= set(env), used - set(env)  # an unset one would vanish from ExecStart=


@pytest.mark.parametrize("unit", sorted(p.name for p in UNITS.glob("*.service")))
def test_each_unit_waits_for_its_router_restarts_within_limits_and_is_hardened(unit):
    cp = _unit(UNITS / unit)
    u, s = cp["Unit"], cp["Service"]
    if unit != "smc-router.service":  # this host's router (a vehicle host has its own)
        assert "smc-router.service" in u["After"].split(), unit
        assert "smc-router.service" in u["Wants"].split(), unit
    assert int(u["StartLimitBurst"]) > 1 and int(u["StartLimitIntervalSec"]) > 0
    assert s["Restart"] == "on-failure" and float(s["RestartSec"]) > 0
    assert s["User"] == "@USER@" and s["UMask"] == "0077"
    assert s["ProtectSystem"] == "strict" and s["NoNewPrivileges"] == "yes"
    assert s["CapabilityBoundingSet"] == "" and s["AmbientCapabilities"] == ""
    assert s.get("StateDirectoryMode", "0700") == "0700"
    # the autopilot's serial port: /dev kept, only the serial devices open
    bridge = unit == "smc-autopilot-bridge@.service"
    assert ("PrivateDevices" in s) != bridge and ("DevicePolicy" in s) == bridge


def test_memory_deny_write_execute_only_where_no_numba_runs():
    """MemoryDenyWriteExecute= stops numba's JIT (it cannot allocate executable memory):
    a unit sets it only if its entry point's imports leave numba out."""
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    probes = {}
    for path in sorted(UNITS.glob("*.service")):
        exe = Path(_unit(path)["Service"]["ExecStart"].split()[0]).name
        module = scripts[exe].split(":")[0]
        probes[path.name] = subprocess.Popen(
            [sys.executable, "-c", f"import sys, {module}; print('numba' in sys.modules)"],
            stdout=subprocess.PIPE, text=True)
    jits = {name for name, p in probes.items() if p.communicate(timeout=120)[0].strip() == "True"}
    assert jits == NUMBA
    for name in probes:
        assert (_unit(UNITS / name)["Service"].get("MemoryDenyWriteExecute") == "yes") \
            == (name not in NUMBA), name


def _render(out: Path, *args: str) -> int:
    from smc.app import cli

    return cli.main(["deploy", "units", "--out", str(out), *args])


def test_deploy_units_fills_in_the_prefix_and_refuses_what_systemd_would_misread(
        tmp_path, capsys):
    out = tmp_path / "units"
    assert _render(out, "--prefix", "/srv/smc-1.2/") == 0
    router = (out / "smc-router.service").read_text()
    assert "ExecStart=/srv/smc-1.2/.venv/bin/smc-router " in router
    assert "User=smc\n" in router and "EnvironmentFile=/etc/smc/smc.env\n" in router
    assert not re.search(r"@[A-Z]+@|^#@", (out / "smc-vehicle-sim@.service").read_text(), re.M)
    assert _render(out, "--prefix", "/srv/smc-1.2") == 0  # the same units: left as they are
    assert capsys.readouterr().out.count("unchanged") == len(list(UNITS.glob("*.service")))
    for bad, why in [("srv/smc", "expected an absolute path"),
                     ("/srv/my smc", "systemd would not read it"),
                     ("/srv/smc%i", "systemd would not read it"),
                     ("/srv/${HOME}", "systemd would not read it"),
                     ("/srv/../smc", "normalised")]:
        assert _render(tmp_path / "other", "--prefix", bad) == 2
        err = capsys.readouterr().err
        assert err.startswith("smc: error: --prefix") and why in err and err.count("\n") == 1
    assert not (tmp_path / "other").exists()
    # a different install over the units written: refused (nothing written) unless --force
    assert _render(out, "--prefix", "/opt/smc", "--user", "uav") == 2
    assert "--force" in capsys.readouterr().err
    assert "/srv/smc-1.2/" in (out / "smc-router.service").read_text()
    assert _render(out, "--prefix", "/opt/smc", "--user", "uav", "--force") == 0
    assert "User=uav\n" in (out / "smc-fusion.service").read_text()


def _analyze(*args: str) -> subprocess.CompletedProcess:
    exe = shutil.which("systemd-analyze")
    if exe is None:
        pytest.skip("no systemd-analyze on this machine: the units are not checked by systemd")
    return subprocess.run([exe, *args], capture_output=True, text=True, timeout=120,
                          stdin=subprocess.DEVNULL)


def _rendered(tmp_path: Path, bin_dir: Path = BIN) -> list[Path]:
    """The units with this venv's entry points (verify checks ExecStart= is executable)
    and the user smc as shipped: verify does not look User= up (systemd 252 passes a unit
    whose user does not exist), so that the user is missing here changes nothing."""
    out = tmp_path / "units"
    assert _render(out, "--bin", str(bin_dir), "--env", str(DEPLOY / "smc.env")) == 0
    return sorted(out.glob("*.service"))


def test_systemd_accepts_every_rendered_unit(tmp_path):
    units = _rendered(tmp_path)
    r = _analyze("verify", *map(str, units))
    # verify only warns of an unknown or misspelt key (exit 0): any line about a unit fails
    said = [ln for ln in (r.stdout + r.stderr).splitlines() if "smc-" in ln]
    assert r.returncode == 0 and not said, said
    wrong = _rendered(tmp_path / "wrong", Path("/nonexistent/bin"))  # the check bites
    r = _analyze("verify", str(wrong[0]))
    assert r.returncode != 0 and "is not executable" in r.stderr


def test_every_unit_exposure_at_most_5(tmp_path):
    """`systemd-analyze security` of the unit files themselves (--offline: nothing loaded
    into the running systemd, which this machine may not run as PID 1)."""
    exposure = {}
    for unit in _rendered(tmp_path):
        r = _analyze("security", "--offline=true", str(unit))
        if "--offline" in r.stderr and r.returncode != 0:
            pytest.skip(f"systemd-analyze security has no --offline here: {r.stderr.strip()}")
        m = re.search(r"Overall exposure level for \S+: (\d+\.\d)", r.stdout)
        assert m, (unit.name, r.stdout[-500:], r.stderr[-500:])
        exposure[unit.name] = float(m.group(1))
    print("exposure:", exposure)
    assert len(exposure) == 8 and max(exposure.values()) <= 5.0, exposure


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
            # 120 s at x20 (6 s of wall time): the second start below, a new `smc` process
            # (seconds to start on loaded cores), comes while it runs
            [str(BIN / "smc"), "start", *common, "--speed", "20", "--duration", "120",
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


@pytest.mark.parametrize("unit", sorted(p.name for p in UNITS.glob("smc-*.service")
                                        if p.name != "smc-router.service"))
def test_each_unit_runs_at_its_roles_cpu_priority(unit):
    """systemd sets Nice= before the unit's seccomp filter (which denies setpriority) is in
    force, so a niced role (the viewer, roles.Role.nice) is niced by its unit."""
    from smc.runtime import roles

    name = unit.removeprefix("smc-").removesuffix(".service").removesuffix("@")
    assert int(_unit(UNITS / unit)["Service"].get("Nice", "0")) == roles.role(name).nice
