"""The processes of a mission on this machine: each started with its output in
DIR/logs/NAME.log (the folder 0700, the log 0600), watched, respawned after a kill, and
stopped in order (vehicles, then coordinator and fusion, the recorders last, the routers
after them); free ports and waiting for the router's. With `per_host` K > 1 each process of
a fleet role hosts up to K vehicles (vehicle-sim-0-3: smc.launch.fleet)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from smc.runtime import roles

STOP_TIMEOUT = 10.0  # s for a service to exit after SIGTERM before SIGKILL


class LaunchError(RuntimeError):
    """A mission that could not run; the message says which service and where its log is."""


@dataclass
class Proc:
    name: str  # e.g. "vehicle-sim-1"; a fleet host "vehicle-sim-0-3"
    role: str
    ident: int  # its (first) vehicle id
    popen: subprocess.Popen
    log: Path
    expected_exit: bool = False
    argv: list[str] = field(default_factory=list)  # what it was started with (a restart too)
    restarts: int = 0
    hosted: tuple[int, ...] = ()  # a fleet host's vehicle ids (smc.launch.fleet)

    @property
    def ids(self) -> tuple[int, ...]:
        """The vehicle ids it runs: a fleet host's several, or its one."""
        return self.hosted or (self.ident,)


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
    client_config: Path | None = None  # the station's; every service's unless secure
    client_configs: dict[str, Path] = field(default_factory=dict)  # secure: one per process
    procs: dict[str, Proc] = field(default_factory=dict)
    checkpoints: bool = True  # services checkpoint into state_dir (for restarts)
    warnings: list = field(default_factory=list)  # what the watch said during the run
    autopilot: str = "sim"  # what flies the vehicles (roles.AUTOPILOTS)
    mavlink: dict[int, str] = field(default_factory=dict)  # vehicle -> its bridge's link
    live: int | None = None  # the viewer's Foxglove port (0: a free one); None: no viewer
    # process name -> the argv prefix it runs under (its host's namespace: netns.py)
    prefix: dict[str, list[str]] = field(default_factory=dict)
    per_host: int = 1  # vehicles per process of a fleet role (smc run --per-host)

    @property
    def optional(self) -> tuple[str, ...]:
        """The optional roles this mission runs (roles.Role.optional)."""
        return ("viewer",) if self.live is not None else ()

    @property
    def log_dir(self) -> Path:
        return self.out / "logs"

    @property
    def mcap(self) -> Path:
        return self.out / "mission.mcap"

    @property
    def state_dir(self) -> Path:
        """Where the services keep their checkpoints (smc/checkpoint.py)."""
        return self.out / "state"

    def expected(self) -> list[tuple[str, int]]:
        """(role, id) of every service instance: each holds a liveliness token."""
        return roles.services(self.n_vehicles, self.autopilot, self.optional)

    def hosted(self) -> list[tuple[str, tuple[int, ...]]]:
        """(role, ids) of every service process: a fleet host runs several ids."""
        return roles.hosted(self.n_vehicles, self.autopilot, self.optional, self.per_host)

    # -- processes ---------------------------------------------------------------------------
    def spawn(self, name: str, argv: list[str], role: str = "", ident: int = 0,
              restarts: int = 0, hosted: tuple[int, ...] = ()) -> Proc:
        """Start a process, its output into logs/NAME.log (the folder 0700, the log 0600:
        a log names keys, hosts and the mission)."""
        self.log_dir.mkdir(mode=0o700, parents=True, exist_ok=True)
        os.chmod(self.log_dir, 0o700)
        log = self.log_dir / f"{name}.log"
        flags = os.O_WRONLY | os.O_CREAT | (os.O_APPEND if restarts else os.O_TRUNC)
        with os.fdopen(os.open(log, flags, 0o600), "ab" if restarts else "wb") as f:
            os.fchmod(f.fileno(), 0o600)  # a restart appends to its log
            if restarts:
                f.write(f"--- restart {restarts} of {name} ---\n".encode())
                f.flush()
            popen = subprocess.Popen([*self.prefix.get(name, []), self.python, *argv],
                                     stdout=f, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, env=self.env,
                                     start_new_session=True)  # Ctrl-C reaches us only
        proc = self.procs[name] = Proc(name, role or name, ident, popen, log, argv=list(argv),
                                       restarts=restarts, hosted=hosted)
        return proc

    def spawn_service(self, role: str, ident: int | tuple[int, ...], *,
                      name: str | None = None, log: Path | None = None,
                      more: tuple[str, ...] = ()) -> Proc:
        """Start a service of the mission (several ids: a fleet host of them); `name` (its
        process name, by default the role's), `log` (a recorder's, by default
        DIR/mission.mcap) and `more` options for a process beyond the roles' table (a
        vehicle host's own recorder: hosts_mission.py)."""
        ids = ident if isinstance(ident, tuple) else (ident,)
        name = name or roles.host_name(role, ids)
        argv = ["-m", roles.role(role).module, "--scenario", str(self.scenario_path),
                "--zenoh", str(self.client_config_for(name)), "--id", roles.ids_text(ids),
                "--mission", self.mission]
        if self.checkpoints:
            argv += ["--state", str(self.state_dir)]
        if role == "autopilot-bridge":
            argv += ["--mavlink", self.mavlink[ids[0]]]
        if role == "recorder":  # a restart (respawn) adds a segment to this log
            argv += ["--log", str(log or self.mcap)]
        if role == "viewer":
            argv += ["--port", str(self.live)]
        return self.spawn(name, [*argv, *more], role, ids[0],
                          hosted=ids if len(ids) > 1 else ())

    def respawn(self, name: str) -> Proc:
        """Start a process that has exited (killed, crashed) again, with the same role, id,
        config and options; its log goes on in the same file."""
        old = self.procs.get(name)
        if old is None:
            raise LaunchError(f"no process {name!r} in this mission to restart")
        if old.popen.poll() is None:
            raise LaunchError(f"{name} is still running (pid {old.popen.pid}): kill or stop "
                              "it before restarting it")
        return self.spawn(name, old.argv, old.role, old.ident, restarts=old.restarts + 1,
                          hosted=old.hosted)

    def client_config_for(self, name: str) -> Path:
        """The Zenoh config a process opens its session with: in a secure mission its own
        (its own user and password), else the shared one."""
        if not self.client_configs:
            return self.client_config
        if name not in self.client_configs:
            raise LaunchError(f"no Zenoh credentials for {name!r} in this secure mission")
        return self.client_configs[name]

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
                p.popen.send_signal(signal.SIGUSR1)  # its stacks into its log, then
                time.sleep(0.2)
                p.popen.kill()
                p.popen.wait()

    def stop_all(self) -> None:
        # the ground's planners first, then the vehicles' services, together: a vehicle
        # that went first could leave before the coordinator's last status, which then
        # said the team had lost it
        order = [n for n in ("coordinator", "fusion") if n in self.procs]
        order += [n for n, p in self.procs.items()
                  if p.role in roles.BY_NAME and roles.role(p.role).per_vehicle]
        self.stop(order)
        # then every other service (the viewer), and what stands in for an autopilot
        # (mavlink-sim): after its bridge, as a real aircraft outlives its companion computer
        self.stop([n for n, p in self.procs.items() if p.role not in ("recorder", "router")])
        # last, so they record everything the others said (the ground's, and any host's)
        self.stop([n for n, p in self.procs.items() if p.role == "recorder"])
        self.stop([n for n, p in self.procs.items() if p.role == "router"])  # hosts' too


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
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
