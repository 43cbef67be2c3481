"""A deployment over many hosts (smc.launch.hosts, host_configs, host_security): the hosts
file's checks, each host's configs as Zenoh loads them, and a real topology on loopback:
a ground router and two vehicle routers, each its own process started from its generated
config, with plain Zenoh clients on them. Messages cross the linked routers both ways; a
vehicle router whose first router is dead links to its alternate; a link gone silent is
seen within the lease and linked again within about a second of its peer coming back.
Secure: the same over mutual TLS with users and access control on every router, where a
vehicle router's link may put only its own vehicle's keys at the ground, and a router
whose certificate is not of the mission's CA is refused."""

import copy
import signal
import subprocess
import sys
import time
from contextlib import ExitStack, contextmanager
from pathlib import Path

import msgspec
import pytest
import zenoh

from smc.app import cli
from smc.launch import denials, security
from smc.launch.host_configs import host_configs
from smc.launch.host_security import host_access_control, make_hosts_profile
from smc.launch.hosts import Hosts, HostsError, HostSpec, load_hosts, loads_hosts
from smc.launch.processes import Proc, free_port, wait_port
from smc.runtime import zenoh_bus as zb
from smc.runtime.bus import Keys

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "deploy" / "hosts.example.toml"
MISSION = "hosts"
KEYS = Keys(MISSION)
GOOD = """mission = "m"
vehicles = 2
[[hosts]]
name = "ground"
address = "10.77.0.1"
roles = ["recorder", "fusion", "coordinator"]
[[hosts]]
name = "uav0"
address = "10.77.0.10"
vehicles = [0]
connect = ["ground"]
[[hosts]]
name = "uav1"
address = "uav1.field.example"
port = 7448
vehicles = [1]
connect = ["ground", "uav0"]
"""


# -- the hosts file -------------------------------------------------------------------------
def test_the_example_file_loads_and_places_every_process():
    hosts = load_hosts(EXAMPLE)
    assert hosts.names == ["ground", "uav0", "uav1"] and hosts.optional == ("viewer",)
    assert hosts.processes("uav1") == [("vehicle-sim", 1), ("atr-sensor", 1)]
    assert hosts.where("station") == "ground"  # with the coordinator, unless named
    assert hosts.processes("ground") == [("station", 0), ("recorder", 0), ("fusion", 0),
                                         ("coordinator", 0), ("viewer", 0)]
    assert Hosts.of_mission("field-test", 2, ["10.77.0.1", "10.77.0.10", "10.77.0.11"],
                            optional=("viewer",)) == msgspec.structs.replace(hosts, source="")


def test_what_a_link_may_carry_is_what_the_hosts_behind_it_run():
    hosts = loads_hosts(GOOD)
    assert hosts.behind("ground", "uav0") == ["uav0", "uav1"]  # uav1 links to uav0 too
    assert hosts.behind("uav0", "ground") == ["ground", "uav1"]
    assert hosts.neighbours("uav0") == ["ground", "uav1"]


@pytest.mark.parametrize("edit, field, said", [
    (("roles = [\"recorder\", ", "roles = [\"vehicle-sim\", \"recorder\", "),
     "hosts[0].roles[0]", "runs per vehicle"),
    (("\"coordinator\"]", "\"coordinator\", \"boss\"]"), "hosts[0].roles[3]", "unknown role"),
    (("\"fusion\", ", ""), "hosts", "role 'fusion' runs on no host"),
    (("vehicles = [1]", "vehicles = [0]"), "hosts[2].vehicles[0]", "vehicle 0 already at"),
    (("vehicles = [1]", "vehicles = [1, 2]"), "hosts[2].vehicles[1]", "not of this fleet"),
    (("vehicles = [1]", "vehicles = []"), "hosts", "vehicle 1 is on no host"),
    (("name = \"uav1\"", "name = \"uav0\""), "hosts[2].name", "already at"),
    (("name = \"uav1\"", "name = \"UAV 1\""), "hosts[2].name", "plain name"),
    (("name = \"uav1\"", "name = \"fusion\""), "hosts[2].name", "names a process"),
    (("address = \"10.77.0.10\"", "address = \"10.77.0.300\""), "hosts[1].address",
     "IP address or a host name"),
    (("address = \"10.77.0.10\"", "address = \"0.0.0.0\""), "hosts[1].address",
     "other hosts reach"),
    (("port = 7448", "port = 70000"), "hosts[2].port", "<= 65535"),
    (("port = 7448", "port = 0"), "hosts[2].port", ">= 1"),
    (("address = \"uav1.field.example\"\nport = 7448", "address = \"10.77.0.1\"\nport = 7447"),
     "hosts[2].port", "10.77.0.1:7447 already at"),
    (("connect = [\"ground\", \"uav0\"]", "connect = [\"gound\"]"), "hosts[2].connect[0]",
     "no host 'gound'"),
    (("connect = [\"ground\", \"uav0\"]", "connect = [\"uav1\"]"), "hosts[2].connect[0]",
     "is this host"),
    (("connect = [\"ground\", \"uav0\"]", "connect = [\"ground\", \"ground\"]"),
     "hosts[2].connect[1]", "listed twice"),
    (("connect = [\"ground\"]", "connect = [\"ground\", \"uav1\"]"), "hosts[1].connect[1]",
     "list a link on one side only"),
    (("connect = [\"ground\", \"uav0\"]", "connect = []"), "hosts[2].connect",
     "linked to no router"),
    (("vehicles = 2", "vehicles = 2\nvehicle = 3"), "top level", "unknown field `vehicle`"),
    (("port = 7448", "port = 7448\nrole = []"), "hosts[2]", "unknown field `role`"),
    (("mission = \"m\"", "mission = \"a/b\""), "mission", "plain word"),
    (("mission = \"m\"", "mission = \"m\"\nautopilot = \"px4\""), "autopilot", "'px4'"),
    (("vehicles = 2", "vehicles = 0"), "vehicles", ">= 1"),
    (("mission = \"m\"", "mission = \"m\"\nsource = \"x\""), "source", "set by the loader"),
])
def test_a_bad_hosts_file_is_one_line_naming_its_field(edit, field, said):
    old, new = edit
    assert old in GOOD
    loads_hosts(GOOD)  # the control: the file before the edit is good
    with pytest.raises(HostsError) as e:
        loads_hosts(GOOD.replace(old, new, 1), source="h.toml")
    msg = str(e.value)
    assert msg.startswith(f"h.toml: at `{field}`: ") and said in msg and "\n" not in msg, msg


def test_smc_deploy_config_writes_every_hosts_configs_as_zenoh_loads_them(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(GOOD.replace("vehicles = [1]", "vehicles = [0]"))
    assert cli.main(["deploy", "config", "--hosts", str(bad), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "hosts[2].vehicles[0]" in err and not (tmp_path / "x").exists()
    for secure in ([], ["--secure"]):
        out = tmp_path / f"out{len(secure)}"
        assert cli.main(["deploy", "config", "--hosts", str(EXAMPLE), "--out", str(out),
                         *secure]) == 0
        for host in ("ground", "uav0", "uav1"):
            names = sorted(p.name for p in (out / host).glob("*.json5"))
            want = {"ground": ["coordinator", "fusion", "recorder", "station", "viewer"],
                    "uav0": ["atr-sensor-0", "vehicle-sim-0"],
                    "uav1": ["atr-sensor-1", "vehicle-sim-1"]}[host] if secure else ["client"]
            assert names == sorted([*(f"{n}.json5" for n in want), "router.json5"])
            for f in names:  # every file they name is there (zb.load_config checks),
                zb.load_config(out / host / f)  # in the host's own folder
                text = (out / host / f).read_text()
                assert "/secure/" not in text and (f"{out}/{host}/tls/" in text) == bool(secure)
            assert "systemctl enable --now smc-router" in (out / host / "services.txt").read_text()
        assert cli.main(["deploy", "config", "--hosts", str(EXAMPLE), "--out", str(out)]) == 2
    users = {h: [line.split(":")[0] for line in (tmp_path / "out1" / h / "passwords")
                 .read_text().splitlines()] for h in ("ground", "uav0")}
    assert users == {"ground": ["station", "recorder", "fusion", "coordinator", "viewer",
                                "uav0", "uav1"],  # its processes, the routers linking to it
                     "uav0": ["vehicle-sim-0", "atr-sensor-0"]}


def test_a_vehicle_routers_link_may_put_only_its_vehicles_keys_at_the_ground():
    hosts = Hosts.of_mission(MISSION, 2, "127.0.0.1", [7447, 7448, 7449])
    acl = host_access_control(hosts, "ground")
    subject = {s["id"]: s for s in acl["subjects"]}["router-uav0"]
    assert subject == {"id": "router-uav0", "usernames": ["uav0"], "cert_common_names": ["uav0"]}
    puts = {k for r in acl["rules"] if r["id"] == "router-uav0/put" for k in r["key_exprs"]}
    # ...the history of its looks, states and poses too (Zenoh's advanced publisher:
    # heartbeats under KEY/@adv)
    adv = {k + "/@adv/**" for k in (KEYS.look(0), KEYS.state(0), KEYS.truth(0))}
    assert puts == {KEYS.state(0), KEYS.truth(0), KEYS.look(0), KEYS.health("vehicle-sim", 0),
                    KEYS.health("atr-sensor", 0)} | adv
    # at the vehicle's router the ground's link is known by its certificate only (it did
    # not log in there), and may put what every process of the ground and of uav1 may
    at_uav0 = host_access_control(hosts, "uav0")
    subject = {s["id"]: s for s in at_uav0["subjects"]}["router-ground"]
    assert subject == {"id": "router-ground", "cert_common_names": ["ground"]}
    puts_in = {k for r in at_uav0["rules"] if r["id"] == "router-ground/put"
               for k in r["key_exprs"]}
    assert {KEYS.command(), KEYS.start(), KEYS.state(1), KEYS.look(1)} <= puts_in
    assert KEYS.state(0) not in puts_in  # vehicle 0's own: from this host only
    limits = host_configs(hosts)["uav0"].router["downsampling"][0]["rules"]
    assert {r["key_expr"] for r in limits} == puts - {KEYS.look(0)} - adv | {KEYS.command(0)}


# -- a real topology on loopback ----------------------------------------------------------------
def loopback_hosts(dead_first: bool = True) -> Hosts:
    """ground, uav0 and uav1 on 127.0.0.1 at free ports; uav0's first router `spare`,
    a host whose router never runs, the ground its alternate."""
    hosts = Hosts.of_mission(MISSION, 2, "127.0.0.1", [free_port() for _ in range(3)])
    if not dead_first:
        return hosts
    spare = HostSpec(name="spare", address="127.0.0.1", port=free_port())
    uav0 = msgspec.structs.replace(hosts.hosts[1], connect=["spare", "ground"])
    return msgspec.structs.replace(hosts, hosts=[hosts.hosts[0], uav0, hosts.hosts[2], spare])


@contextmanager
def routers(configs: dict[str, dict], dir: Path):
    """Each config's router as its own process (smc.launch.router), its log dir/NAME.log;
    yields {name: Popen} once all listen, and stops every one on leaving (a stopped one
    continued first)."""
    procs: dict[str, subprocess.Popen] = {}
    try:
        for name, cfg in configs.items():
            procs[name] = start_router(name, cfg, dir)
        for name, cfg in configs.items():
            wait_router(name, cfg, procs[name], dir)
        yield procs
    finally:
        for p in procs.values():
            stop(p)


def start_router(name: str, cfg: dict, dir: Path) -> subprocess.Popen:
    path = security.write_private_config(dir / f"{name}.json5", cfg)
    with open(dir / f"{name}.log", "ab") as log:
        return subprocess.Popen([sys.executable, "-m", "smc.launch.router", "--config",
                                 str(path)], stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL)


def wait_router(name: str, cfg: dict, popen: subprocess.Popen, dir: Path) -> float:
    """Wait until its first listener takes connections; the monotonic time it did."""
    port = int(cfg["listen"]["endpoints"][0].rsplit(":", 1)[1])
    wait_port(port, Proc(name, "router", 0, popen, dir / f"{name}.log"))
    return time.monotonic()


def stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.send_signal(signal.SIGCONT)
        p.terminate()
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def arrival(pub, sub, key: str, timeout: float = 10.0) -> float | None:
    """Seconds until a put on `key` from session `pub` first reaches a subscriber of
    session `sub` (putting every 20 ms); None if none does within `timeout`."""
    got: list[float] = []
    s = sub.declare_subscriber(key, lambda _: got.append(time.monotonic()))
    try:
        t0 = time.monotonic()
        while not got and time.monotonic() - t0 < timeout:
            pub.put(key, b"x")
            time.sleep(0.02)
        return got[0] - t0 if got else None
    finally:
        s.undeclare()


def session(hc, user: str):
    return zb.open_session(hc.clients[user])


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    d = tmp_path_factory.mktemp("hosts")
    hosts = loopback_hosts()
    configs = host_configs(hosts)
    with routers({n: configs[n].router for n in ("ground", "uav0", "uav1")}, d) as procs:
        yield hosts, configs, procs, d


@pytest.mark.zenoh
def test_messages_cross_the_linked_routers_both_ways_and_over_an_alternate(plain):
    _, configs, _, _ = plain
    with session(configs["uav0"], "vehicle-sim-0") as v0, \
            session(configs["uav1"], "vehicle-sim-1") as v1, \
            session(configs["ground"], "coordinator") as ground:
        # uav0's first router is dead: it linked to its alternate, the ground
        assert arrival(v0, ground, KEYS.state(0)) is not None
        assert arrival(ground, v1, KEYS.command(1)) is not None
        assert arrival(v0, v1, KEYS.state(0)) is not None  # vehicle to vehicle, via ground


@pytest.mark.zenoh
def test_a_silent_link_is_seen_within_the_lease_and_linked_again_within_a_second(plain):
    """The ground's router frozen (SIGSTOP: its link says nothing, as a datalink gone):
    uav0's router closes the link once the lease runs out (the ground's token gone);
    continued, it links again (the ground's messages reach uav0). Killed and restarted on
    its port, the same. The token itself need not come back: in 3 of some 50 freezes
    beside CPU-bound processes Zenoh 1.10.2's ground router did not send it over the new link
    (routing debug: "Network graph doesn't contain destination node"), while messages
    crossed and a token declared afterwards did; the coordinator takes a vehicle back on
    its states for this (tests/test_restarts.py)."""
    hosts, configs, procs, d = plain
    seen: list[tuple[float, object]] = []
    with session(configs["ground"], "coordinator") as ground, \
            session(configs["uav0"], "vehicle-sim-0") as v0:
        token = ground.liveliness().declare_token(KEYS.alive("coordinator", 0))
        watch = v0.liveliness().declare_subscriber(
            KEYS.alive_all(), lambda s: seen.append((time.monotonic(), s.kind)), history=True)
        try:
            assert wait_for(lambda: len(seen) == 1, 5)  # the ground's token, over the link
            t_stop = time.monotonic()
            procs["ground"].send_signal(signal.SIGSTOP)
            assert wait_for(lambda: len(seen) == 2, 10)
            dead = seen[1][0] - t_stop
            procs["ground"].send_signal(signal.SIGCONT)
            back = arrival(ground, v0, KEYS.command(0))
            assert back is not None, "no message of the ground's reached uav0 again"
        finally:
            watch.undeclare()
            token.undeclare()
    assert [k for _, k in seen[:2]] == [zenoh.SampleKind.PUT, zenoh.SampleKind.DELETE]
    stop(procs["ground"])
    time.sleep(2.5)  # uav0's router tries again every half second by now (RETRY)
    procs["ground"] = start_router("ground", configs["ground"].router, d)
    t_up = wait_router("ground", configs["ground"].router, procs["ground"], d)
    with session(configs["uav0"], "vehicle-sim-0") as v0, \
            session(configs["ground"], "coordinator") as ground:
        assert arrival(v0, ground, KEYS.state(0)) is not None
        again = time.monotonic() - t_up  # at most: its client's session opened first
    print(f"\nuav0's router: the ground's link dead {dead:.2f} s after it fell silent, "
          f"linked again {back:.2f} s after it spoke again, {again:.2f} s after a "
          "restarted ground router listened")
    assert 1.0 < dead < 4.0  # the lease: 2 s
    assert back < 2.0 and again < 2.5  # a try every half second, then the handshake


def wait_for(cond, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not cond() and time.monotonic() < deadline:
        time.sleep(0.01)
    return cond()


# -- the same, secure ---------------------------------------------------------------------------
@pytest.mark.zenoh
def test_secure_hosts_link_over_mutual_tls_and_each_router_enforces_its_own(tmp_path):
    """Over mutual TLS, with a user per process and access control on every router:
    states reach the ground and commands a vehicle across the linked routers. A router
    showing uav0's certificate and password but enforcing nothing (a vehicle host taken
    over) gets only vehicle 0's keys through the ground; a router whose certificate is
    of another CA is refused by the ground."""
    hosts = loopback_hosts(dead_first=False)
    profile = make_hosts_profile(hosts, tmp_path / "secure")
    configs = host_configs(hosts, profile)
    taken = copy.deepcopy(configs["uav0"].router)  # uav0's identity, no access control
    del taken["access_control"]
    foreign = copy.deepcopy(configs["uav1"].router)  # links with another CA's certificate
    other = security.make_certificates(tmp_path / "other", ("127.0.0.1",))
    fake = security.router_certificate(other, "uav1", ("127.0.0.1",))
    foreign["transport"]["link"]["tls"].update(connect_certificate=str(fake.cert),
                                               connect_private_key=str(fake.key))
    ports = {"taken": free_port(), "foreign": free_port()}
    for name, cfg in (("taken", taken), ("foreign", foreign)):
        cfg["listen"]["endpoints"] = [f"tls/127.0.0.1:{ports[name]}"]
    run = {n: configs[n].router for n in ("ground", "uav0", "uav1")}
    with routers({**run, "taken": taken, "foreign": foreign}, tmp_path) as _, ExitStack() as s:
        ground = s.enter_context(session(configs["ground"], "recorder"))
        v0 = s.enter_context(session(configs["uav0"], "vehicle-sim-0"))
        v1 = s.enter_context(session(configs["uav1"], "vehicle-sim-1"))
        coordinator = s.enter_context(session(configs["ground"], "coordinator"))
        assert arrival(v0, ground, KEYS.state(0)) is not None
        assert arrival(coordinator, v1, KEYS.command(1)) is not None
        # a process of uav0 on its own router may not speak for vehicle 1 (uav0 refuses)
        assert arrival(v0, ground, KEYS.state(1), timeout=1.0) is None
        rogue = s.enter_context(zb.open_session(at(configs["uav0"].clients["vehicle-sim-0"],
                                                   ports["taken"])))
        assert arrival(rogue, ground, KEYS.state(0)) is not None  # its own vehicle's: passes
        for key in (KEYS.state(1), KEYS.command(1)):
            assert arrival(rogue, ground, key, timeout=1.0) is None, key
        outsider = s.enter_context(zb.open_session(at(configs["uav1"].clients["vehicle-sim-1"],
                                                      ports["foreign"])))
        assert arrival(outsider, ground, KEYS.state(1), timeout=1.0) is None
    at_ground = denials.denials(tmp_path / "ground.log")  # the routers have exited: exact
    for key in (KEYS.state(1), KEYS.command(1)):  # the taken-over host's link, by its user
        assert at_ground.get(f"uav0: Put (ingress) on {key}", 0) > 0, at_ground
    assert any(k.startswith("tls: invalid peer certificate") for k in at_ground), at_ground
    assert denials.denials(tmp_path / "uav0.log").get(
        f"vehicle-sim-0: Put (ingress) on {KEYS.state(1)}", 0) > 0


def at(cfg: dict, port: int) -> dict:
    """A client config connecting to the router on `port` instead."""
    cfg = copy.deepcopy(cfg)
    cfg["connect"]["endpoints"] = [f"tls/127.0.0.1:{port}"]
    return cfg
