"""`smc run`: the whole mission as separate OS processes over Zenoh on this machine.

A Zenoh router (a Python process in router mode on a free loopback port, multicast
scouting off) and every service as its own client process; the launcher waits until every
liveliness token is up, announces the mission start (the shared, sped-up clock), shows
progress, stops everything cleanly at the end or on Ctrl-C, and fails naming the service
if one dies. Logs go to DIR/logs; the record to DIR/mission.mcap, then the same files as
`smc sim` (plus commands.csv and tracking.png) are exported from it.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from smc import scenario as scenarios
from smc.messages import Codec, MissionStart, MissionStatus
from smc.runtime import zenoh_bus as zb
from smc.runtime.bus import Keys

STOP_TIMEOUT = 10.0  # s for a service to exit after SIGTERM before SIGKILL
READY_TIMEOUT = 90.0  # s for every service to come alive
START_LEAD = 0.5  # s between the announcement and mission time 0


class LaunchError(RuntimeError):
    """A mission that could not run; the message says which service and where its log is."""


@dataclass
class Proc:
    name: str  # e.g. "vehicle-sim-1"
    role: str
    ident: int
    popen: subprocess.Popen
    log: Path
    expected_exit: bool = False


@dataclass
class Launch:
    out: Path
    scenario_path: Path
    mission: str
    n_vehicles: int
    speed: float
    duration: float
    python: str = sys.executable
    env: dict = field(default_factory=lambda: dict(os.environ))
    router_config: Path | None = None
    client_config: Path | None = None
    procs: dict[str, Proc] = field(default_factory=dict)

    @property
    def log_dir(self) -> Path:
        return self.out / "logs"

    @property
    def mcap(self) -> Path:
        return self.out / "mission.mcap"

    def expected(self) -> list[tuple[str, int]]:
        ids = range(self.n_vehicles)
        return ([("recorder", 0), ("fusion", 0), ("coordinator", 0)]
                + [("atr-sensor", i) for i in ids] + [("vehicle-sim", i) for i in ids])

    # -- processes ---------------------------------------------------------------------------
    def spawn(self, name: str, argv: list[str], role: str = "", ident: int = 0) -> Proc:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log = self.log_dir / f"{name}.log"
        with open(log, "wb") as f:
            popen = subprocess.Popen([self.python, *argv], stdout=f, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, env=self.env,
                                     start_new_session=True)  # Ctrl-C reaches us only
        proc = self.procs[name] = Proc(name, role or name, ident, popen, log)
        return proc

    def spawn_service(self, role: str, ident: int) -> Proc:
        argv = ["-m", "smc.cli", "service", role, "--scenario", str(self.scenario_path),
                "--zenoh", str(self.client_config), "--id", str(ident),
                "--mission", self.mission]
        if role == "recorder":
            argv += ["--log", str(self.mcap)]
        name = f"{role}-{ident}" if role in ("vehicle-sim", "atr-sensor") else role
        return self.spawn(name, argv, role, ident)

    def dead(self) -> list[Proc]:
        return [p for p in self.procs.values()
                if p.popen.poll() is not None and not p.expected_exit]

    def stop(self, names: list[str]) -> None:
        """SIGTERM, then SIGKILL whoever is still there after STOP_TIMEOUT."""
        procs = [self.procs[n] for n in names if n in self.procs]
        for p in procs:
            p.expected_exit = True
            if p.popen.poll() is None:
                p.popen.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + STOP_TIMEOUT
        for p in procs:
            try:
                p.popen.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.popen.kill()
                p.popen.wait()

    def stop_all(self) -> None:
        order = [n for n in self.procs if self.procs[n].role in ("vehicle-sim", "atr-sensor")]
        order += [n for n in ("coordinator", "fusion") if n in self.procs]
        self.stop(order)
        self.stop(["recorder"])  # last, so it records everything the others said
        self.stop(["router"])


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port: int, proc: Proc, timeout: float = 15.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.popen.poll() is not None:
            raise LaunchError(f"the Zenoh router exited at start; see {proc.log}")
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise LaunchError(f"the Zenoh router did not listen on port {port} within {timeout} s")


def run(sc: scenarios.Scenario, out: Path, *, vehicles: int | None = None, speed: float = 1.0,
        duration: float | None = None, seed: int | None = None, mission: str = "default",
        progress=None, stop_event: threading.Event | None = None) -> Launch:
    """Run a mission over Zenoh; returns when it is over (or stop_event is set).

    progress(t, status) is called as mission status arrives. Raises LaunchError if a
    service dies unexpectedly (after stopping the rest).
    """
    out.mkdir(parents=True, exist_ok=True)
    eff = effective(sc, vehicles=vehicles, seed=seed)
    scenario_path = out / "scenario.toml"
    scenario_path.write_bytes(scenarios.dumps(eff))
    launch = Launch(out, scenario_path, mission, eff.vehicles.count, speed,
                    duration if duration is not None else eff.mission.duration)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    launch.router_config = zb.write_config(out / "zenoh-router.json5",
                                           zb.router_config(endpoint))
    launch.client_config = zb.write_config(out / "zenoh-client.json5",
                                           zb.client_config(endpoint))
    stop_event = stop_event or threading.Event()
    try:
        router = launch.spawn("router", ["-m", "smc.runtime.router", "--config",
                                         str(launch.router_config)])
        wait_port(int(endpoint.rsplit(":", 1)[1]), router)
        _fly(launch, progress, stop_event)
    finally:
        launch.stop_all()
    return launch


def _fly(launch: Launch, progress, stop_event: threading.Event) -> None:
    keys = Keys(launch.mission)
    codec = Codec()
    alive: set[str] = set()
    lock = threading.Lock()
    status: list[MissionStatus] = []

    def on_alive(sample) -> None:
        key = str(sample.key_expr)
        with lock:
            if sample.kind == zb.zenoh.SampleKind.PUT:
                alive.add(key)
            else:
                alive.discard(key)

    def on_status(sample) -> None:
        msg = codec.decode(sample.payload.to_bytes(), MissionStatus)
        if msg is not None:
            status.append(msg)

    with zb.open_session(zb.load_config(launch.client_config)) as session:
        subs = [session.liveliness().declare_subscriber(keys.alive_all(), on_alive,
                                                        history=True),
                session.declare_subscriber(keys.status(), on_status)]
        start_msg: list[bytes] = []

        def on_query(query) -> None:
            if start_msg:
                query.reply(keys.start(), start_msg[0], encoding=zb.zenoh.Encoding(zb.ENCODING))

        subs.append(session.declare_queryable(keys.start(), on_query))
        try:
            for role, ident in launch.expected():
                launch.spawn_service(role, ident)
            want = {keys.alive(r, i) for r, i in launch.expected()}
            deadline = time.monotonic() + READY_TIMEOUT
            while True:
                with lock:
                    missing = want - alive
                if not missing:
                    break
                _check(launch)
                if stop_event.is_set():
                    return
                if time.monotonic() > deadline:
                    raise LaunchError("services not alive after "
                                      f"{READY_TIMEOUT:.0f} s: {sorted(missing)}")
                time.sleep(0.05)
            wall_start = time.time() + START_LEAD
            msg = MissionStart(mission=launch.mission, wall_start=wall_start,
                               speed=launch.speed, duration=launch.duration)
            start_msg.append(codec.encode(msg))
            session.put(keys.start(), start_msg[0], encoding=zb.zenoh.Encoding(zb.ENCODING))
            end_wall = wall_start + launch.duration / launch.speed
            while not stop_event.is_set():
                now = time.time()
                _check(launch)
                if progress is not None:
                    progress(max(0.0, (now - wall_start) * launch.speed),
                             status[-1] if status else None)
                if now >= end_wall:
                    break
                stop_event.wait(0.1)
        finally:
            for s in subs:
                s.undeclare()


def _check(launch: Launch) -> None:
    dead = launch.dead()
    if dead:
        p = dead[0]
        raise LaunchError(f"service {p.name} exited unexpectedly (code {p.popen.returncode}); "
                          f"see {p.log}")


def effective(sc: scenarios.Scenario, *, vehicles: int | None = None,
              seed: int | None = None) -> scenarios.Scenario:
    """The scenario with command-line overrides applied: what every process reads."""
    import msgspec

    rep = msgspec.structs.replace
    v, m = sc.vehicles, sc.mission
    if vehicles is not None:
        v = rep(v, count=vehicles, start=v.start[:vehicles])
    if seed is not None:
        m = rep(m, seed=seed)
    return rep(sc, vehicles=v, mission=m)
