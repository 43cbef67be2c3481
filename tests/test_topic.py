"""`smc topic list | echo | hz` against a live mission (a real router and services, as
`smc run` starts them), the documented plain-Zenoh reader against the same mission, and
`smc check` and `smc --version`."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import threading
from dataclasses import dataclass
from importlib.metadata import version
from pathlib import Path

import msgspec
import pytest
from processes import kill_left
from test_cli_run import started, wait_for

from smc import scenario
from smc.app import cli
from smc.messages import VehicleState
from smc.runtime import zenoh_bus as zb
from smc.runtime.event_loop import EventLoop

MISSION = "topics"
SPEED = 5.0


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """The client config of a live mission: bimodal, one vehicle at x5, its router on a
    free port (smc run writes OUT/zenoh-client.json5); every process killed at the end."""
    out = tmp_path_factory.mktemp("topic") / "run"
    err = out.parent / "smc-run.err"
    with open(err, "w") as f:
        run = subprocess.Popen(
            [sys.executable, "-m", "smc.app.cli", "run", "bimodal", "--vehicles", "1",
             "--speed", f"{SPEED:g}", "--duration", "600", "--mission", MISSION,
             "--out", str(out), "--quiet"],
            stdout=subprocess.DEVNULL, stderr=f, stdin=subprocess.DEVNULL)
    try:
        assert wait_for(lambda: started(out) or run.poll() is not None, 90), "never started"
        assert run.poll() is None, err.read_text()
        yield out / "zenoh-client.json5"
    finally:
        kill_left(out, [run])


READER_WAIT = 1.5  # wall s the documented reader listens


@pytest.fixture(scope="module")
def heard(live, tmp_path_factory):
    """What each listener printed, all listening to the live mission at once (each start
    of `smc` costs a second or more of this loaded machine): echo, echo of a wildcard with
    the keys, hz, list, echo of a key where garbage comes too, the documented reader."""
    session = zb.open_session(zb.load_config(live))
    bus, stop = zb.ZenohBus(session, EventLoop()), threading.Event()
    good = VehicleState(vehicle=7, t=1.0, x=0.0, y=0.0, z=50.0, heading=0.0, speed=5.0,
                        turn_rate=0.0)

    def publish() -> None:
        while not stop.wait(0.05):
            bus.publish_raw(f"smc/{MISSION}/junk/1", b"\xc1 not msgpack")
            bus.publish(f"smc/{MISSION}/junk/2", good)

    pub = threading.Thread(target=publish)
    pub.start()
    args = {"echo": ["echo", "vehicle/0/state", "--count", "5", "--seconds", "30"],
            "keys": ["echo", "vehicle/*/state", "--key", "--count", "2", "--seconds", "30"],
            "hz": ["hz", f"smc/{MISSION}/vehicle/0/state", "--seconds", "2"],
            "list": ["list", "--seconds", "1.5"],
            "junk": ["echo", "junk/**", "--count", "3", "--seconds", "30"]}
    procs = {name: subprocess.Popen(
        [sys.executable, "-m", "smc.app.cli", "topic", *a, "--zenoh", str(live),
         "--mission", MISSION], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        stdin=subprocess.DEVNULL) for name, a in args.items()}
    procs["reader"] = documented_reader(live, tmp_path_factory.mktemp("reader"))
    try:
        yield {name: Finished(p.returncode, *p.communicate(timeout=60))
               for name, p in procs.items()}
    finally:
        for p in procs.values():
            p.kill()
            p.wait()
        stop.set()
        pub.join()
        bus.close()
        session.close()


@dataclass
class Finished:
    returncode: int | None
    stdout: str
    stderr: str

    def __post_init__(self) -> None:
        assert self.returncode in (None, 0), self.stderr


def documented_reader(cfg, folder) -> subprocess.Popen:
    """docs/messages.md's example, as written but for its endpoint, mission and wait, run
    with the real `msgpack` package (a decoder we did not write); it imports no smc."""
    doc = (Path(__file__).parents[1] / "docs" / "messages.md").read_text()
    code = re.search(r"```python\n(.*?)```", doc, re.S).group(1)
    endpoint = json.loads(cfg.read_text())["connect"]["endpoints"][0]
    code = re.sub(r"ENDPOINT, MISSION = .*", f'ENDPOINT, MISSION = "{endpoint}", "{MISSION}"',
                  code).replace("time.sleep(10)", f"time.sleep({READER_WAIT})")
    assert endpoint in code and f"time.sleep({READER_WAIT})" in code
    assert "smc" not in re.findall(r"^\s*(?:import|from) (\w+)", code, re.M)
    (folder / "reader.py").write_text(code)
    return subprocess.Popen([sys.executable, "reader.py"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=folder,
                            stdin=subprocess.DEVNULL)


@pytest.mark.zenoh
def test_echo_prints_the_vehicles_states_as_json_lines(heard):
    lines = heard["echo"].stdout.splitlines()
    assert len(lines) == 5
    states = [msgspec.json.decode(line, type=VehicleState) for line in lines]
    assert all(json.loads(line)["type"] == "vehicle_state/1" for line in lines)
    assert {s.vehicle for s in states} == {0}
    assert [s.t for s in states] == sorted(s.t for s in states)
    # a wildcard, each message with its key
    assert [json.loads(line)["key"] for line in heard["keys"].stdout.splitlines()] == \
        [f"smc/{MISSION}/vehicle/0/state"] * 2


@pytest.mark.zenoh
def test_hz_gives_the_state_rate_of_the_mission_speed(heard):
    out = heard["hz"].stdout
    found = re.search(r"vehicle/0/state: average rate: ([0-9.]+) Hz  min: ([0-9.]+)s "
                      r"max: ([0-9.]+)s std dev: ([0-9.]+)s window: (\d+)", out)
    assert found, out
    rate, lo, hi, _std, n = map(float, found.groups())
    nominal = scenario.load("bimodal").vehicle_sim.state_rate * SPEED  # 50 Hz of wall time
    assert nominal / 2 < rate < nominal * 2, out  # within a factor 2: the machine is loaded
    assert lo <= 1 / rate <= hi and n >= nominal * 2 / 3


@pytest.mark.zenoh
def test_list_names_every_key_heard_with_its_type_and_the_tokens(heard):
    lines = heard["list"].stdout.splitlines()
    assert lines[0].split() == ["KEY", "TYPE", "RATE", "SAMPLES"]
    rows = {line.split()[0]: line.split()[1:] for line in lines[1:]}
    m = f"smc/{MISSION}"
    assert rows[f"{m}/vehicle/0/state"][0] == "vehicle_state/1"
    assert rows[f"{m}/coordinator/status"][0] == "mission_status/1"
    assert rows[f"{m}/vehicle/0/command"][0] == "trajectory_command/1"
    assert rows[f"{m}/alive/vehicle-sim/0"] == ["(liveliness", "token)"]


@pytest.mark.zenoh
def test_undecodable_samples_are_counted_never_fatal(heard):
    junk = heard["junk"]
    assert [json.loads(line)["vehicle"] for line in junk.stdout.splitlines()] == [7, 7, 7]
    assert re.search(rf"\d+ undecodable sample\(s\) skipped: smc/{MISSION}/junk/1 \d+",
                     junk.stderr), junk.stderr
    assert "Traceback" not in junk.stderr


@pytest.mark.zenoh
def test_the_documented_reader_decodes_the_mission_without_the_project(heard):
    out = heard["reader"].stdout
    assert f"smc/{MISSION}/vehicle/0/state vehicle_state/1" in out
    assert f"smc/{MISSION}/coordinator/status mission_status/1" in out


def smc_here(capsys, *args) -> tuple[int, str, str]:
    """`smc ARGS` in this process (what fails here fails before any signal handler is
    set): exit code, stdout, stderr."""
    try:
        code = cli.main(list(args))
    except SystemExit as e:  # argparse's errors
        code = e.code
    out = capsys.readouterr()
    return code, out.out, out.err


def test_topic_without_a_router_or_with_bad_input(tmp_path, capsys):
    down = zb.write_config(tmp_path / "down.json5", zb.client_config("tcp/127.0.0.1:9"))
    for args, expected, words in [
        (["list", "--zenoh", str(down)], 3, "no Zenoh session"),
        (["list", "--zenoh", str(tmp_path / "none.json5")], 2, "no such Zenoh config"),
        (["echo", "a//b", "--zenoh", str(down), "--mission", "m"], 2, "empty chunks"),
        (["echo", "vehicle/0/state", "--zenoh", str(down)], 2, "--mission"),
        (["hz", "x", "--zenoh", str(down), "--mission", "a/b"], 2, "plain word"),
    ]:
        code, _, err = smc_here(capsys, "topic", *args)
        lines = err.strip().splitlines()
        assert code == expected and len(lines) == 1, (args, err)
        assert lines[0].startswith("smc") and words in lines[0], lines[0]


@pytest.mark.parametrize("name", scenario.shipped())
def test_check_prints_the_resolved_scenario_as_toml_that_loads_back(name, capsys):
    assert cli.main(["check", name]) == 0
    text = capsys.readouterr().out
    sc = scenario.load(name)
    assert scenario.loads(text, source=sc.source) == sc
    assert "[vehicle_sim]" in text and "state_rate = " in text  # the defaults too


def test_check_a_bad_file_is_one_line_and_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\n[vehicles]\nspeed = [10.0, 5.0]\n')
    code, out, err = smc_here(capsys, "check", str(bad))
    assert code == 2 and out == ""
    assert err.splitlines() == [f"smc: error: {bad}: at `vehicles.speed`: expected [min, "
                                "max] with min < max, got [10.0, 5.0]"]
    code, _, err = smc_here(capsys, "check", "no-such-scenario")
    assert code == 2 and "no such scenario file" in err


def test_version():
    p = subprocess.run([sys.executable, "-m", "smc.app.cli", "--version"], capture_output=True,
                       text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert p.returncode == 0 and p.stdout == f"smc {version('smc-search')}\n"
