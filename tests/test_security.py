"""The secure profile over real Zenoh processes on loopback: a router with TLS, a user and
password per service and access control (security.py); clients in this process with one
service's credentials each. An outsider cannot connect; a service that is not a key's
owner cannot reach that key's subscribers, while the owner can (the positive control that
lets each test fail); and `smc run --secure` flies a mission end to end."""

import csv
import json
import signal
import subprocess
import sys
import time
from contextlib import ExitStack, contextmanager
from pathlib import Path

import pytest
import zenoh
from processes import children_of

from smc.launch import denials, security
from smc.launch.launcher import Proc, free_port, wait_port
from smc.messages import Codec, TrajectoryCommand, TruePose, VehicleState
from smc.runtime import zenoh_bus as zb
from smc.runtime.bus import Keys
from smc_services.recorder.mcap_log import read_mcap

ROOT = Path(__file__).resolve().parents[1]
MISSION = "sec"
WINDOW = 2.0  # s during which nothing of the non-owner's may arrive
OWN = "own"  # client(cert=OWN): the user's own certificate


@pytest.fixture(scope="module")
def router(tmp_path_factory):
    """A secure router (its own process) for a 2-vehicle mission; (profile, endpoint)."""
    d = tmp_path_factory.mktemp("secure")
    profile = security.make_profile(d / "secure", MISSION, 2)
    with secure_router(profile, d / "router.log") as endpoint:
        yield profile, endpoint


@contextmanager
def secure_router(profile, log: Path):
    """The profile's router as its own process (smc.launch.router), its output into `log`;
    yields its endpoint, stops it (complete log) on leaving."""
    endpoint = f"tls/127.0.0.1:{free_port()}"
    cfg = security.write_private_config(profile.dir / "router.json5", zb.router_config(
        endpoint, **profile.router_extra()))
    with open(log, "wb") as f:
        popen = subprocess.Popen([sys.executable, "-m", "smc.launch.router", "--config",
                                  str(cfg)], stdout=f, stderr=subprocess.STDOUT,
                                 stdin=subprocess.DEVNULL)
    try:
        wait_port(int(endpoint.rsplit(":", 1)[1]), Proc("router", "router", 0, popen, log))
        yield endpoint
    finally:
        popen.terminate()
        try:
            popen.wait(timeout=10)
        except subprocess.TimeoutExpired:
            popen.kill()
            popen.wait()


def client(profile, endpoint, user, usrpwd: dict | None = None, cert: str | None = OWN):
    """A session with TLS, `user`'s certificate and password (user None: neither);
    `usrpwd` replaces the password part, `cert` names the user whose certificate it shows
    (None: no certificate)."""
    extra = profile.client_extra(user)
    if cert != OWN:
        tls = extra["transport"]["link"]["tls"]
        for k in ("enable_mtls", "connect_certificate", "connect_private_key"):
            tls.pop(k, None)
        if cert is not None:
            tls.update(profile.client_extra(cert)["transport"]["link"]["tls"])
    if usrpwd is not None:
        extra["transport"]["auth"] = {"usrpwd": usrpwd}
    return zb.open_session(zb.client_config(endpoint, **extra))


@pytest.mark.zenoh
def test_a_client_without_valid_credentials_cannot_connect(router):
    profile, endpoint = router
    refused = [
        dict(user=None),  # TLS, but no certificate and no user
        dict(user="coordinator", cert=None),  # the right password, no certificate
        dict(user=None, cert="coordinator",  # a service's certificate, a wrong password
             usrpwd={"user": "coordinator", "password": "guess"}),
        dict(user=None, cert="station",  # a certificate, a user the router does not know
             usrpwd={"user": "intruder", "password": "guess"}),
    ]
    for how in refused:
        with pytest.raises(zenoh.ZError):
            client(profile, endpoint, **how).close()
    with client(profile, endpoint, "recorder"):  # the control: valid credentials open
        pass


@pytest.mark.zenoh
def test_a_password_with_another_services_certificate_reaches_no_one(router):
    """A stolen password without its key (or a key without its password), shown with
    another service's valid pair half: the session opens (TLS and password each check
    out) but it is no service of the access control's, so its puts go nowhere."""
    keys = Keys(MISSION)
    s1 = VehicleState(vehicle=1, t=1.0, x=9.0, y=9.0, z=60.0, heading=0.0, speed=1.0,
                      turn_rate=0.0)
    got = deliveries(router, listeners={"coordinator": keys.state(), "recorder": "**"},
                     sends=[("vehicle-sim-1", keys.state(1), s1),  # the owner
                            ("password of vehicle-sim-1", keys.state(1), s1),
                            ("certificate of vehicle-sim-1", keys.state(1), s1),
                            ("password of vehicle-sim-1", keys.alive("vehicle-sim", 1), s1)],
                     kind=None,
                     impostors={"password of vehicle-sim-1": ("vehicle-sim-1", "atr-sensor-0"),
                                "certificate of vehicle-sim-1": ("atr-sensor-0",
                                                                 "vehicle-sim-1")})
    owner = {keys.state(1): {"vehicle-sim-1"}}
    assert got["coordinator/by-key"] == owner, got["coordinator/by-key"]
    assert got["recorder/by-key"] == owner, got["recorder/by-key"]


@pytest.mark.zenoh
def test_only_the_coordinator_reaches_a_vehicle_with_a_command(router):
    keys = Keys(MISSION)
    cmd = TrajectoryCommand(vehicle=0, seq=0, issued=1.0, t=[1.0, 2.0], x=[0.0, 1.0],
                            y=[0.0, 0.0], heading=[0.0, 0.0], speed=[1.0, 1.0],
                            turn_rate=[0.0, 0.0], z=50.0)
    got = deliveries(router, listeners={"vehicle-sim-0": keys.command(0),
                                        "recorder": keys.command()},
                     sends=[("coordinator", keys.command(0), cmd),  # the owner
                            ("fusion", keys.command(0), cmd),
                            ("atr-sensor-0", keys.command(0), cmd),
                            ("vehicle-sim-0", keys.command(0), cmd),
                            # keys the deny-by-default ACL exists for (module doc)
                            ("fusion", keys.command(), cmd),
                            ("fusion", keys.everything(), cmd),
                            ("fusion", "**", cmd)],
                     kind=TrajectoryCommand)
    for listener in ("vehicle-sim-0", "recorder"):
        assert got[f"{listener}/by-key"] == {keys.command(0): {"coordinator"}}, \
            (listener, got[f"{listener}/by-key"])


@pytest.mark.zenoh
def test_only_vehicle_i_publishes_its_own_state_and_truth(router):
    keys = Keys(MISSION)
    s0 = VehicleState(vehicle=0, t=1.0, x=1.0, y=2.0, z=50.0, heading=0.0, speed=1.0,
                      turn_rate=0.0)
    p0 = TruePose(vehicle=0, t=1.0, x=1.0, y=2.0, z=50.0, heading=0.0, speed=1.0,
                  turn_rate=0.0)
    s1 = VehicleState(vehicle=1, t=1.0, x=9.0, y=9.0, z=60.0, heading=0.0, speed=1.0,
                      turn_rate=0.0)
    got = deliveries(router, listeners={"coordinator": keys.state(),
                                        "recorder": keys.everything()},
                     sends=[("vehicle-sim-0", keys.state(0), s0),  # owners
                            ("vehicle-sim-1", keys.state(1), s1),
                            ("vehicle-sim-1", keys.state(0), s0),
                            ("coordinator", keys.state(0), s0),
                            ("vehicle-sim-1", f"smc/{MISSION}/vehicle/0/*", s0),
                            ("vehicle-sim-1", keys.truth(0), p0)],
                     kind=None)
    owners = {keys.state(0): {"vehicle-sim-0"}, keys.state(1): {"vehicle-sim-1"}}
    assert got["coordinator/by-key"] == owners, got["coordinator/by-key"]
    assert got["recorder/by-key"] == owners, got["recorder/by-key"]


@pytest.mark.zenoh
def test_only_the_station_answers_for_the_start_and_no_one_fakes_a_token(router):
    profile, endpoint = router
    keys = Keys(MISSION)
    alive: set[str] = set()
    with ExitStack() as stack:
        s = {u: stack.enter_context(client(profile, endpoint, u))
             for u in ("station", "fusion", "coordinator", "vehicle-sim-0", "vehicle-sim-1")}
        for user in ("station", "fusion"):  # both answer; only the station may
            q = s[user].declare_queryable(keys.start(), lambda query, user=user: query.reply(
                keys.start(), user.encode()))
            stack.callback(q.undeclare)
        w = s["coordinator"].liveliness().declare_subscriber(
            keys.alive_all(), lambda sample: alive.add(str(sample.key_expr)), history=True)
        stack.callback(w.undeclare)
        for user, role, ident in (("vehicle-sim-1", "vehicle-sim", 1),  # its own
                                  ("fusion", "vehicle-sim", 0), ("fusion", "coordinator", 0)):
            token = s[user].liveliness().declare_token(keys.alive(role, ident))
            stack.callback(token.undeclare)
        deadline = time.monotonic() + 5.0  # the control token, then a little longer
        while keys.alive("vehicle-sim", 1) not in alive and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.3)
        opts = {"target": zenoh.QueryTarget.ALL, "consolidation": zenoh.ConsolidationMode.NONE,
                "timeout": 1.0}
        replies = [r.ok.payload.to_bytes() for r in s["vehicle-sim-0"].get(keys.start(), **opts)
                   if r.ok is not None]
        assert replies == [b"station"]
        assert alive == {keys.alive("vehicle-sim", 1)}


@pytest.mark.zenoh
def test_a_sensor_answers_from_its_looks_cache_and_only_for_its_own_looks(router):
    """A recovering subscriber asks the look publisher's cache (Zenoh's advanced pub/sub),
    which answers with replies on the look key itself: atr-sensor-0's answer on its own
    look key reaches fusion; atr-sensor-1's answer on vehicle 0's look key does not."""
    profile, endpoint = router
    keys = Keys(MISSION)
    with ExitStack() as stack:
        s = {u: stack.enter_context(client(profile, endpoint, u))
             for u in ("fusion", "atr-sensor-0", "atr-sensor-1")}
        for user in ("atr-sensor-0", "atr-sensor-1"):  # both answer; only sensor 0 may
            q = s[user].declare_queryable(keys.look(0), lambda query, user=user: query.reply(
                keys.look(0), user.encode()))
            stack.callback(q.undeclare)
        time.sleep(0.3)
        opts = {"target": zenoh.QueryTarget.ALL, "consolidation": zenoh.ConsolidationMode.NONE,
                "timeout": 1.0}
        replies = [r.ok.payload.to_bytes() for r in s["fusion"].get(keys.look(0), **opts)
                   if r.ok is not None]
        assert replies == [b"atr-sensor-0"]


@pytest.mark.zenoh
def test_the_router_logs_and_counts_what_it_denies(tmp_path):
    """Denied puts (plain and by a declared publisher), a session whose password and
    certificate are two services', a client without a certificate and one with a wrong
    password, at a router of their own (its log complete once it has stopped); what is
    allowed leaves no line, and each denial's lines are capped."""
    profile = security.make_profile(tmp_path / "secure", MISSION, 2)
    keys, log = Keys(MISSION), tmp_path / "router.log"
    with secure_router(profile, log) as endpoint, ExitStack() as stack:
        for how in (dict(user="fusion", cert=None),
                    dict(user=None, cert="fusion", usrpwd={"user": "fusion", "password": "x"})):
            with pytest.raises(zenoh.ZError):
                client(profile, endpoint, **how).close()
        ear = stack.enter_context(client(profile, endpoint, "recorder"))  # so puts are sent
        stack.callback(ear.declare_subscriber("**", lambda sample: None).undeclare)
        fusion = stack.enter_context(client(profile, endpoint, "fusion"))
        impostor = stack.enter_context(client(profile, endpoint, "vehicle-sim-1",
                                              cert="atr-sensor-0"))
        pub = fusion.declare_publisher(keys.command(0))
        stack.callback(pub.undeclare)
        deadline = time.monotonic() + 10.0  # fusion knows of the ear: its puts are sent
        while not pub.matching_status and time.monotonic() < deadline:
            time.sleep(0.05)
        for _ in range(25):
            fusion.put(keys.state(1), b"x")
            pub.put(b"x")
            fusion.put(keys.targets(), b"x")  # its own: allowed
        time.sleep(0.5)
        zid = str(impostor.zid())  # its puts: denied, but Zenoh writes no line for them
    assert denials.denials(log) == {
        "fusion: Put (ingress) on smc/sec/vehicle/1/state": 25,
        "fusion: Put (ingress) on smc/sec/vehicle/0/command": 25,
        f"{zid}: session (a user and certificate of no service)": 1,
        "tls: peer sent no certificates": 1,
        "usrpwd: Invalid password.": 1,
    }
    text = log.read_text()
    assert "authorized" not in text  # no decision of Zenoh's own, allowed or not
    said = [line for line in text.splitlines() if "fusion: Put (ingress) on smc/sec/vehicle/1"
            in line]
    assert [line.rsplit(" (", 1)[1] for line in said] == ["#1)", "#2)", "#3)", "#10)",
                                                          "#25, at exit)"]


@pytest.mark.parametrize("damage", ["garbage", "cut short", "missing"])
def test_a_damaged_certificate_or_key_is_named_when_the_config_loads(tmp_path, damage):
    """Zenoh would say "Unable to connect to any of [tls/...]" (a client) or "no root trust
    anchors" (a router), naming no file; loading the config names it, and why."""
    profile = security.make_profile(tmp_path / "secure", MISSION, 2)
    me = profile.certs.clients["fusion"]
    cfg = security.write_private_config(tmp_path / "fusion.json5", zb.client_config(
        "tls/127.0.0.1:1", **profile.client_extra("fusion")))
    zb.load_config(cfg)  # the control: the profile as made loads
    for f, field in ((profile.certs.ca_cert, "root_ca_certificate"),
                     (me.cert, "connect_certificate"), (me.key, "connect_private_key")):
        good = f.read_bytes()
        _damage(f, damage)
        with pytest.raises(ValueError, match=f"^{f}: .*{field} in {cfg}"):
            zb.load_config(cfg)
        f.write_bytes(good)


@pytest.mark.parametrize("who", ["router", "fusion"])
def test_a_router_or_service_given_a_damaged_certificate_exits_2_in_one_line(tmp_path, who):
    profile = security.make_profile(tmp_path / "secure", MISSION, 2)
    endpoint = f"tls/127.0.0.1:{free_port()}"
    if who == "router":
        cfg = zb.router_config(endpoint, **profile.router_extra())
        argv = ["-m", "smc.launch.router"]
    else:
        cfg = zb.client_config(endpoint, **profile.client_extra(who))
        argv = ["-m", "smc_services.fusion", "--scenario", "bimodal", "--mission", MISSION,
                "--zenoh"]
    path = security.write_private_config(tmp_path / f"{who}.json5", cfg)
    _damage(profile.certs.ca_cert, "cut short")
    done = subprocess.run([sys.executable, *argv, *(["--config"] if who == "router" else []),
                           str(path)], capture_output=True, text=True, timeout=60,
                          stdin=subprocess.DEVNULL)
    said = (done.stdout + done.stderr).strip().splitlines()
    assert done.returncode == 2, said
    assert len(said) == 1 and f"{profile.certs.ca_cert}: a damaged PEM certificate" in said[0]


def test_a_profile_that_cannot_be_made_leaves_nothing_behind(tmp_path):
    """openssl cannot write the router's key (a folder in its place), after the CA was
    made: nothing of this profile is left (no CA key), and the command says so in one
    line naming the file, exit 2."""
    out = tmp_path / "etc"
    (out / "tls" / "router-key.pem").mkdir(parents=True)  # the CA is made, then this fails
    with pytest.raises(RuntimeError, match="router-key.pem"):
        security.make_profile(out, MISSION, 2)
    assert sorted(p.name for p in out.rglob("*")) == ["router-key.pem", "tls"]
    done = subprocess.run([sys.executable, "-m", "smc.launch.security", str(out), "--mission",
                           MISSION, "--vehicles", "2"], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "router-key.pem" in done.stderr, done.stderr
    assert sorted(p.name for p in out.rglob("*")) == ["router-key.pem", "tls"]


def test_the_shipped_profile_is_the_generated_one():
    shipped = zenoh.Config.from_file(str(ROOT / "deploy" / "zenoh" / "router-secure.json5"))
    acl = _without_nulls(json.loads(shipped.get_json("access_control")))
    assert acl == security.access_control("field-test", 2)  # SMC_MISSION in deploy/smc.env


def test_the_deployment_files_load_and_name_their_secrets(tmp_path):
    assert security.main([str(tmp_path / "etc"), "--mission", "field-test", "--vehicles", "2",
                          "--host", "10.0.0.5", "--host", "ground.local"]) == 0
    zdir = tmp_path / "etc" / "zenoh"
    users = sorted(p.stem for p in zdir.glob("*.json5") if p.stem != "router")
    assert users == sorted(security.service_users(2))
    router = zenoh.Config.from_file(str(zdir / "router.json5"))
    assert _without_nulls(json.loads(router.get_json("access_control"))) == \
        security.access_control("field-test", 2)
    assert Path(json.loads(router.get_json("transport/auth/usrpwd/dictionary_file"))).is_file()
    limits = json.loads(router.get_json("downsampling"))[0]["rules"]  # smc.runtime.rate_limits
    assert {"key_expr": "smc/field-test/vehicle/1/state", "freq": 100.0} in limits
    vehicle = zenoh.Config.from_file(str(zdir / "vehicle-sim-1.json5"))
    assert json.loads(vehicle.get_json("connect/endpoints")) == ["tls/10.0.0.5:7447"]
    assert json.loads(vehicle.get_json("transport/auth/usrpwd/user")) == "vehicle-sim-1"
    assert json.loads(vehicle.get_json("transport/link/tls/enable_mtls")) is True
    mine = json.loads(vehicle.get_json("transport/link/tls/connect_certificate"))
    assert Path(json.loads(vehicle.get_json("transport/link/tls/connect_private_key"))).is_file()
    text = subprocess.run(["openssl", "x509", "-noout", "-subject", "-ext", "extendedKeyUsage",
                           "-in", mine], capture_output=True, text=True).stdout
    assert "CN=vehicle-sim-1" in text.replace(" ", "") and "TLS Web Client Authentication" in text
    san = subprocess.run(["openssl", "x509", "-noout", "-ext", "subjectAltName", "-in",
                          str(tmp_path / "etc" / "tls" / "router-cert.pem")],
                         capture_output=True, text=True).stdout
    assert "IP Address:10.0.0.5" in san and "DNS:ground.local" in san
    for f in (tmp_path / "etc").rglob("*"):
        assert (f.stat().st_mode & 0o077) == 0, f


@pytest.mark.zenoh
def test_smc_run_secure_flies_and_keeps_its_secrets(tmp_path):
    out = tmp_path / "run"
    p = subprocess.Popen(
        # x10: TLS and access control at x20 beside two CPU-bound processes kept 79 % of a
        # vehicle's states, which the run rightly calls a failure (below 80 %: smc.app.missions)
        [sys.executable, "-m", "smc.app.cli", "run", "bimodal", "--vehicles", "2", "--speed", "10",
         "--duration", "40", "--out", str(out), "--quiet", "--secure"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    try:
        # an outsider who knows the endpoint and the CA but has no certificate of its own
        deadline = time.monotonic() + 120
        while not (out / "logs" / "coordinator.log").exists() and p.poll() is None \
                and time.monotonic() < deadline:
            time.sleep(0.2)
        endpoint = json.loads((out / "secure" / "zenoh-router.json5").read_text())[
            "listen"]["endpoints"][0]
        outsider = zb.client_config(endpoint, transport={"link": {"tls": {
            "root_ca_certificate": str(out / "secure" / "tls" / "ca-cert.pem")}}})
        with pytest.raises(zenoh.ZError):
            zenoh.open(zenoh.Config.from_json5(json.dumps(outsider))).close()
        stdout, stderr = p.communicate(timeout=180)
    except subprocess.TimeoutExpired:
        p.send_signal(signal.SIGINT)  # the launcher stops its own processes
        stdout, stderr = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 0, stderr[-3000:]
    # the refused connection is in the router's log, and the run's summary says so
    refused = denials.denials(out / "logs" / "router.log")
    assert refused and all(k.startswith("tls: ") for k in refused), refused
    assert f"smc: warning: the router denied {sum(refused.values())} attempt(s): " in stderr
    with open(out / "trajectory.csv") as f:
        rows = list(csv.DictReader(f))
    assert {r["vehicle"] for r in rows} == {"0", "1"}
    assert max(float(r["t"]) for r in rows) > 35.0
    _, messages = read_mcap(out / "mission.mcap")
    cmds = [m for _, _, m in messages if isinstance(m, TrajectoryCommand)]
    assert {c.vehicle for c in cmds} == {0, 1} and len(cmds) > 40
    config = json.loads((out / "secure" / "zenoh-router.json5").read_text())
    assert config["listen"]["endpoints"][0].startswith("tls/127.0.0.1:")
    assert config["access_control"]["enabled"]
    secrets = [line.split(":", 1)[1].strip()
               for line in (out / "secure" / "passwords").read_text().splitlines()]
    assert len(secrets) == 8
    said = stdout + stderr + "".join(f.read_text() for f in (out / "logs").iterdir())
    assert not [s for s in secrets if s in said]
    for f in (out / "secure").rglob("*"):
        assert (f.stat().st_mode & 0o077) == 0, f
    assert not (out / "secure" / "tls" / "ca-key.pem").exists()  # nothing more to sign
    assert (out / "secure" / "tls" / "ca-cert.pem").exists()
    for f in [out / "mission.mcap", out / "logs", *(out / "logs").iterdir()]:
        assert (f.stat().st_mode & 0o077) == 0, f  # the log and the record: ours alone
    router_log = out / "logs" / "router.log"
    # nothing of the mission's own services was denied
    assert all(k.startswith("tls: ") for k in denials.denials(router_log))
    assert router_log.stat().st_size < 20_000  # Zenoh's TRACE decisions did not reach it
    assert not children_of(out)


# -- helpers --------------------------------------------------------------------------------
def deliveries(router, listeners: dict[str, str], sends, kind,
               impostors: dict[str, tuple[str, str]] | None = None) -> dict:
    """Each listener (user -> key expression) subscribes; every sender (user, key, message)
    puts its message, tagged, every 0.1 s for WINDOW seconds (repeats: a put made before
    the routes exist is lost); a sender named in `impostors` is a session with one user's
    password and another's certificate (label -> (user, cert)). Returns listener -> the
    set of senders heard, and 'L/by-key' -> {key: senders}."""
    profile, endpoint = router
    codec = Codec()
    got: dict = {u: set() for u in listeners} | {f"{u}/by-key": {} for u in listeners}
    impostors = impostors or {}
    senders = {user for user, _, _ in sends}
    with ExitStack() as stack:
        # separate sessions to listen and to send: a session's own subscribers get its puts
        # without the router (and its access control) in between
        ears = {u: stack.enter_context(client(profile, endpoint, u)) for u in listeners}
        mouths = {}
        for label in senders:
            user, cert = impostors.get(label, (label, OWN))
            mouths[label] = stack.enter_context(client(profile, endpoint, user, cert=cert))
        for user, keyexpr in listeners.items():
            def on_sample(sample, user=user):
                msg = codec.decode(sample.payload.to_bytes(), kind)
                sender = sample.attachment.to_bytes().decode() if sample.attachment else "?"
                if msg is not None:
                    got[user].add(sender)
                    got[f"{user}/by-key"].setdefault(str(sample.key_expr), set()).add(sender)
            sub = ears[user].declare_subscriber(keyexpr, on_sample)
            stack.callback(sub.undeclare)
        deadline = time.monotonic() + WINDOW
        while time.monotonic() < deadline:
            for user, key, msg in sends:
                mouths[user].put(key, codec.encode(msg), attachment=user.encode(),
                                   encoding=zenoh.Encoding(zb.ENCODING))
            time.sleep(0.1)
        time.sleep(0.2)  # the last puts in flight
    return got


def _damage(f: Path, how: str) -> None:
    """Spoil a PEM file: replace it with garbage, cut it short (its END line kept, as a
    truncated copy would not, so that only its contents are wrong) or remove it."""
    if how == "missing":
        f.unlink()
        return
    text = f.read_text()
    lines = text.splitlines()
    f.write_text("garbage\n" if how == "garbage" else "\n".join(lines[:2] + lines[-1:]) + "\n")


def _without_nulls(x):
    if isinstance(x, dict):
        return {k: _without_nulls(v) for k, v in x.items() if v is not None}
    if isinstance(x, list):
        return [_without_nulls(v) for v in x]
    return x

