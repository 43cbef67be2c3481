"""Fleet hosts (smc.launch.fleet): one process hosting several vehicles' services, seen on
the bus by a plain Zenoh client (zenoh and msgpack only, none of the project's decoding)
exactly as vehicles of a process each; `smc run --per-host`; bad `--id` forms. Real
processes on loopback, explicit endpoints, multicast scouting off; every process a test
starts is stopped by it, also when it fails."""

import json
import re
import subprocess
import sys
import threading
import time

import msgpack
import pytest
import zenoh

from smc import scenario
from smc.launch import launcher
from smc.runtime import roles

pytestmark = pytest.mark.zenoh

MISSION = "fleet"
OFF = {"multicast": {"enabled": False}, "delay": 0}  # never scout off the machine


def config(mode: str, endpoint: str) -> dict:
    where = "listen" if mode == "router" else "connect"
    return {"mode": mode, "scouting": OFF, where: {"endpoints": [endpoint]}}


@pytest.fixture
def procs():
    """Processes a test starts: SIGTERM, then SIGKILL, whatever happened."""
    started: list[subprocess.Popen] = []
    yield started
    for p in reversed(started):
        if p.poll() is None:
            p.terminate()
    for p in reversed(started):
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def spawn(procs, log, *argv) -> subprocess.Popen:
    with open(log, "wb") as f:
        p = subprocess.Popen([sys.executable, *argv], stdout=f, stderr=subprocess.STDOUT,
                             stdin=subprocess.DEVNULL)
    procs.append(p)
    return p


class Listener:
    """A plain Zenoh client: every sample under smc/<mission>/** and every liveliness
    token, by key, as msgpack decodes them."""

    def __init__(self, session: zenoh.Session):
        self.samples: dict[str, list] = {}
        self.tokens: set[str] = set()
        self.lock = threading.Lock()
        live = session.liveliness()
        self._subs = [session.declare_subscriber(f"smc/{MISSION}/**", self._on_sample)] + [
            live.declare_subscriber(k, self._on_token, history=True)  # advanced pub's too
            for k in (f"smc/{MISSION}/**", f"smc/{MISSION}/**/@adv/**")]

    def _on_sample(self, s: zenoh.Sample) -> None:
        try:
            msg = msgpack.unpackb(s.payload.to_bytes())
        except ValueError:  # the test's own garbage, below
            return
        with self.lock:
            self.samples.setdefault(str(s.key_expr), []).append((str(s.encoding), msg))

    def _on_token(self, s: zenoh.Sample) -> None:
        with self.lock:
            (self.tokens.add if s.kind == zenoh.SampleKind.PUT else self.tokens.discard)(
                str(s.key_expr))

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()


def seen_as(listener: Listener, vehicle: int) -> tuple:
    """What the client sees of one vehicle, its id and the session ids taken out: the
    keys it puts on and their encodings, message types and fields; its tokens."""
    mine = re.compile(rf"/{vehicle}(/|$)")

    def plain(key: str) -> str:  # the id as <i>; an advanced publisher's Zenoh session and
        # entity ids (which differ from process to process anyway) as <zid>/<eid>
        return re.sub(r"/@adv/pub/[0-9a-f]+/\d+/", "/@adv/pub/<zid>/<eid>/",
                      mine.sub(r"/<i>\1", key))

    with listener.lock:
        keys = {plain(k): sorted({(enc, m["type"], tuple(sorted(m))) for enc, m in v})
                for k, v in listener.samples.items() if mine.search(k)}
        tokens = sorted(plain(t) for t in listener.tokens if mine.search(t))
    return keys, tokens


def wait_until(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, f"not within {timeout:g} s: {what}"
        time.sleep(0.05)


def test_a_fleet_host_is_seen_on_the_bus_as_a_process_per_vehicle(tmp_path, procs):
    """vehicle-sim 0-1 in one process and 2 alone; atr-sensor 1-2 in one and 0 alone:
    every vehicle's keys, encodings, messages and tokens look alike to a plain client."""
    endpoint = f"tcp/127.0.0.1:{launcher.free_port()}"
    (tmp_path / "router.json5").write_text(json.dumps(config("router", endpoint)))
    client = tmp_path / "client.json5"
    client.write_text(json.dumps(config("client", endpoint)))
    sc = tmp_path / "scenario.toml"
    sc.write_bytes(scenario.dumps(scenario.effective(scenario.load("bimodal"), vehicles=3)))
    router = spawn(procs, tmp_path / "router.log", "-m", "smc.launch.router", "--config",
                   str(tmp_path / "router.json5"))
    launcher.wait_port(int(endpoint.rsplit(":", 1)[1]),
                       launcher.Proc("router", "router", 0, router, tmp_path / "router.log"))
    for role, ids in (("vehicle_sim", "0-1"), ("vehicle_sim", "2"), ("atr_sensor", "1-2"),
                      ("atr_sensor", "0")):
        spawn(procs, tmp_path / f"{role}-{ids}.log", "-m", f"smc_services.{role}",
              "--scenario", str(sc), "--zenoh", str(client), "--mission", MISSION,
              "--id", ids)
    cfg = zenoh.Config.from_json5(json.dumps(config("client", endpoint)))
    with zenoh.open(cfg) as session:
        heard = Listener(session)
        try:
            want = {f"smc/{MISSION}/alive/{r}/{i}" for r in ("vehicle-sim", "atr-sensor")
                    for i in range(3)}
            wait_until(lambda: want <= heard.tokens, 25, f"tokens {want}")
            assert all(p.poll() is None for p in procs), [p.returncode for p in procs]
            start = {"type": "mission_start/1", "mission": MISSION,
                     "wall_start": time.time() + 0.2, "speed": 10.0, "duration": 30.0}
            session.put(f"smc/{MISSION}/mission/start", msgpack.packb(start),
                        encoding=zenoh.Encoding("application/x-msgpack"))
            time.sleep(0.5)
            for i in range(3):  # not a message: counted, and said in the vehicle's Health
                session.put(f"smc/{MISSION}/vehicle/{i}/command", b"\x00\xffnot msgpack")
            looks = [f"smc/{MISSION}/sensor/{i}/look" for i in range(3)]
            health = [f"smc/{MISSION}/health/vehicle-sim/{i}" for i in range(3)]
            wait_until(lambda: all(len(heard.samples.get(k, ())) >= 5 for k in looks)
                       and all(k in heard.samples for k in health), 15,
                       "five looks and a Health report of every vehicle")
            time.sleep(0.5)
        finally:
            heard.close()
    views = [seen_as(heard, i) for i in range(3)]
    keys, tokens = views[2]  # vehicle 2: its simulator alone, its sensor in a fleet host
    assert set(keys) == {"smc/fleet/vehicle/<i>/state", "smc/fleet/sim/vehicle/<i>/truth",
                         "smc/fleet/sensor/<i>/look", "smc/fleet/health/vehicle-sim/<i>"}, keys
    assert {"smc/fleet/alive/vehicle-sim/<i>", "smc/fleet/alive/atr-sensor/<i>"} <= \
        set(tokens) and any("/@adv/" in t for t in tokens), tokens
    assert views[0] == views[1] == views[2]
    for i in range(3):  # each its own Health: its id, its count
        h = heard.samples[f"smc/{MISSION}/health/vehicle-sim/{i}"][-1][1]
        assert (h["role"], h["ident"]) == ("vehicle-sim", i), h
        assert h["rejected"] == {"TrajectoryCommand: not a valid message": 1}, h
    for i in range(3):  # each at its own rate: 10 Hz of mission time at x10
        states = heard.samples[f"smc/{MISSION}/vehicle/{i}/state"]
        assert {m["vehicle"] for _, m in states} == {i} and len(states) >= 50, len(states)


def test_smc_run_per_host_flies_a_mission_on_fleet_hosts(tmp_path, reap):
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "smc.app.cli", "run", "bimodal", "--vehicles",
                        "4", "--per-host", "2", "--speed", "10", "--duration", "30", "--out",
                        str(out), "--quiet", "--no-figures"],
                       capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stderr
    assert "4 vehicle(s) over Zenoh, 2 per host process" in r.stdout, r.stdout
    logs = sorted(p.stem for p in (out / "logs").glob("*.log"))
    assert logs == ["atr-sensor-0-1", "atr-sensor-2-3", "coordinator", "fusion", "recorder",
                    "router", "vehicle-sim-0-1", "vehicle-sim-2-3"], logs
    flown = (out / "trajectory.csv").read_text().splitlines()[1:]
    assert {row.split(",")[1] for row in flown} == {"0", "1", "2", "3"}
    for host in ("vehicle-sim-0-1", "atr-sensor-2-3"):
        assert "stopped" in (out / "logs" / f"{host}.log").read_text(), host


def test_a_killed_fleet_host_is_restarted_whole_and_each_vehicle_restores_its_own(tmp_path):
    from smc.messages import VehicleState
    from smc_services.recorder.mcap_log import read_mcap

    with launcher.ProcessMission(scenario.load("bimodal"), tmp_path, vehicles=2, speed=10.0,
                                 duration=120.0, mission="again", per_host=2) as m:
        m.bring_up(timeout=60)
        assert sorted(m.launch.procs) == ["atr-sensor-0-1", "coordinator", "fusion",
                                          "recorder", "router", "vehicle-sim-0-1"]
        m.start_mission()
        m.fly_until(10.0)
        m.kill("vehicle-sim-0-1")
        m.restart("vehicle-sim-0-1", timeout=60)  # until both tokens are back
        t_back = m.mission_time()
        m.fly_until(t_back + 8.0)
        assert not m.launch.dead()
    log = (tmp_path / "logs" / "vehicle-sim-0-1.log").read_text().split("--- restart 1")[1]
    for i in (0, 1):
        assert f"vehicle {i}: restored from its checkpoint" in log, log
    _, messages = read_mcap(m.launch.mcap)
    after = {msg.vehicle for _, _, msg in messages
             if isinstance(msg, VehicleState) and msg.t > t_back + 2.0}
    assert after == {0, 1}


@pytest.mark.parametrize("role,ident,said", [
    ("vehicle-sim", "3-1", "the range 3-1 ends before it begins"),
    ("atr-sensor", "0,x", "expected vehicle ids as N, A-B or A,B,C"),
    ("vehicle-sim", "1,0-2", "vehicle 1 given twice"),
    ("vehicle-sim", "0-5", "vehicle 2-5 outside 0..1 of the scenario"),
    ("coordinator", "0-1", "coordinator runs one process per id"),
])
def test_a_bad_id_is_one_line_and_exit_2(tmp_path, role, ident, said):
    client = tmp_path / "client.json5"
    client.write_text(json.dumps(config("client", "tcp/127.0.0.1:9")))
    r = subprocess.run([sys.executable, "-m", "smc.app.cli", "service", role, "--scenario",
                        "bimodal", "--zenoh", str(client), "--id", ident],
                       capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert r.returncode == 2, r.stderr
    assert said in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_hosted_groups_fleet_roles_in_contiguous_ids_and_leaves_the_rest():
    got = roles.hosted(5, per_host=2)
    assert [(r, i) for r, i in got if r == "vehicle-sim"] == [
        ("vehicle-sim", (0, 1)), ("vehicle-sim", (2, 3)), ("vehicle-sim", (4,))]
    assert ("coordinator", (0,)) in got and len(got) == 3 + 2 * 3
    bridged = roles.hosted(3, "mavlink", per_host=4)  # a bridge per autopilot still
    assert [i for r, i in bridged if r == "autopilot-bridge"] == [(0,), (1,), (2,)]
    assert [i for r, i in bridged if r == "atr-sensor"] == [(0, 1, 2)]
    assert roles.hosted(2) == [(r, (i,)) for r, i in roles.services(2)]
    assert [roles.host_name("atr-sensor", ids) for ids in ((0, 1, 2, 3), (4,), (0, 2, 3))] \
        == ["atr-sensor-0-3", "atr-sensor-4", "atr-sensor-0,2-3"]


RIG = """mission = "rig"
vehicles = 5
[[hosts]]
name = "ground"
address = "127.0.0.1"
roles = ["recorder", "fusion", "coordinator"]
[[hosts]]
name = "rig"
address = "127.0.0.1"
port = 7448
vehicles = [0, 1, 2, 4]
fleet = true
connect = ["ground"]
[[hosts]]
name = "uav3"
address = "127.0.0.1"
port = 7449
vehicles = [3]
connect = ["ground"]
"""


def test_a_fleet_host_of_a_hosts_file_runs_a_unit_per_run_of_ids(tmp_path, capsys):
    from smc.app import cli
    from smc.launch.host_configs import host_configs, services_text
    from smc.launch.hosts import loads_hosts

    hosts = loads_hosts(RIG)
    text = services_text(hosts, host_configs(hosts)["rig"], tmp_path)
    assert "smc-vehicle-sim@0-2 smc-atr-sensor@0-2 smc-vehicle-sim@4 smc-atr-sensor@4" in text
    assert "smc service vehicle-sim " in text and "--id 0-2 " in text
    assert "smc-vehicle-sim@3" in services_text(hosts, host_configs(hosts)["uav3"], tmp_path)
    (tmp_path / "hosts.toml").write_text(RIG)
    assert cli.main(["deploy", "config", "--hosts", str(tmp_path / "hosts.toml"), "--out",
                     str(tmp_path / "out"), "--secure"]) == 2
    err = capsys.readouterr().err
    assert "host rig is a fleet host" in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "out").exists()


class Flaky:
    """A vehicle-sim stand-in whose vehicle `broken` cannot be built and `stuck` cannot
    stop (made a Service below, so that this module imports no service at collection)."""

    broken: int | None = None
    stuck: int | None = None


def flaky_class():
    from smc.runtime.service import Service

    class FlakySim(Service):
        role = "vehicle-sim"

        def __init__(self, ctx):
            super().__init__(ctx)
            if ctx.ident == Flaky.broken:
                raise RuntimeError("broken on purpose")

        def stop(self) -> None:
            if self.ctx.ident == Flaky.stuck:
                raise RuntimeError("stuck on purpose")

    return FlakySim


def test_one_vehicle_failing_is_named_and_leaves_the_others_of_its_host(tmp_path):
    """In-process, one local session: a vehicle that cannot stop is the only one whose
    close fails (each token withdrawn); one that cannot be built fails the run, naming it,
    with nothing of the others left declared."""
    import argparse

    from smc.launch.fleet import FleetRun, VehicleFailed
    from smc.mission import Mission
    from smc.runtime import zenoh_bus as zb
    from smc.runtime.bus import Keys
    from smc.runtime.event_loop import EventLoop

    mission, keys = Mission.from_scenario(scenario.load("bimodal"), vehicles=3), Keys("m")
    args = argparse.Namespace(id=0, mission="m", log=None, state=None)
    cfg = zb.base_config("peer")
    cfg["listen"] = {"endpoints": ["tcp/127.0.0.1:0"]}
    with zb.open_session(cfg) as session:
        loop, wake = EventLoop(), threading.Event()
        watcher = zb.ZenohBus(session, loop)
        alive: set[str] = set()
        said: list[tuple[str, bool]] = []

        def on_alive(key: str, up: bool) -> None:
            said.append((key, up))
            (alive.add if up else alive.discard)(key)

        watcher.watch_alive(keys.alive_all(), on_alive)
        want = {keys.alive("vehicle-sim", i) for i in range(3)}

        def spin(until) -> None:
            deadline = time.monotonic() + 5
            while not until() and time.monotonic() < deadline:
                threading.Timer(0.05, wake.set).start()
                loop.run(wake)
                wake.clear()

        Flaky.broken, Flaky.stuck = None, 1
        runs = FleetRun(flaky_class(), session, loop, args, (0, 1, 2), mission, keys,
                        after=None, wake=wake)
        spin(lambda: want <= alive)
        assert want <= alive
        assert runs.close(0.1, final=True) == [1]
        spin(lambda: not alive & want)
        assert not alive & want
        Flaky.broken, Flaky.stuck = 2, None
        with pytest.raises(VehicleFailed, match="vehicle 2 of vehicle-sim-0-2"):
            FleetRun(flaky_class(), session, loop, args, (0, 1, 2), mission, keys,
                     after=None, wake=wake)
        spin(lambda: said.count((keys.alive("vehicle-sim", 1), False)) == 2)
        assert not alive & want  # 0 and 1 were up, and withdrawn; 2 never came
        assert [up for k, up in said if k == keys.alive("vehicle-sim", 1)] == [True, False] * 2
        assert [up for k, up in said if k == keys.alive("vehicle-sim", 2)] == [True, False]
        watcher.close()
