"""`smc run`: the whole mission as separate OS processes over Zenoh on this machine.

A Zenoh router (a Python process in router mode on a free loopback port, multicast
scouting off) and every service as its own client process (or, `per_host` K, each
vehicle-sim and atr-sensor process a fleet host of K vehicles: smc.launch.fleet); the
launcher waits until every liveliness token is up, announces the mission start (the
shared, sped-up clock), shows progress, stops everything cleanly at the end or on Ctrl-C,
and fails naming the service if one dies. Logs go to DIR/logs; the record to
DIR/mission.mcap, then the same files as `smc sim` (plus commands.csv and tracking.png)
are exported from it. In a `ProcessMission` (checkpoints=True, the default) services
checkpoint into DIR/state and `ProcessMission.restart` respawns a killed one, which
rejoins the running mission and restores its checkpoint (a restarted recorder writes
DIR/mission.1.mcap, ...); `run` (smc run) writes none.
"""

from __future__ import annotations

import subprocess
import threading
import time
from pathlib import Path

import msgspec

from smc import scenario as scenarios
from smc.launch.processes import (  # noqa: F401 (tests use them from here)
    STOP_TIMEOUT,
    Launch,
    LaunchError,
    Proc,
    free_port,
    free_udp_port,
    wait_port,
)
from smc.launch.station import ZenohStation
from smc.launch.watch import Watch
from smc.messages import MissionStatus
from smc.runtime import rate_limits, roles
from smc.runtime import zenoh_bus as zb
from smc.runtime.bus import Keys

READY_TIMEOUT = 90.0  # s for every service to come alive
# where a simulated autopilot's mission is placed when its scenario does not say: PX4
# SITL's default home (Zurich), lat, lon (degrees), alt (m)
SITL_HOME = (47.397742, 8.545594, 488.0)


def on_the_earth(sc: scenarios.Scenario) -> scenarios.Scenario:
    """The scenario with [region] origin, PX4 SITL's home if it has none (a simulated
    autopilot flies on the earth; smc.frames)."""
    if sc.region.origin is not None:
        return sc
    lat, lon, alt = SITL_HOME
    rep = msgspec.structs.replace
    return rep(sc, region=rep(sc.region, origin=scenarios.OriginSpec(lat=lat, lon=lon,
                                                                       alt=alt)))


class ProcessMission:
    """One mission's processes over Zenoh, step by step (tests drive it the same way):
    router, station session, services, wait until alive, start, fly, stop. A `with`
    block stops every process it started, also when something fails."""

    def __init__(self, sc: scenarios.Scenario, out: Path, *, vehicles: int | None = None,
                 speed: float = 1.0, duration: float | None = None, seed: int | None = None,
                 mission: str = "default", env: dict | None = None,
                 strategy: str | None = None, secure: bool = False, checkpoints: bool = True,
                 autopilot: str = "sim", live: int | None = None, per_host: int = 1):
        if per_host < 1:
            raise LaunchError(f"per_host {per_host}: expected at least 1 vehicle per process")
        if per_host > 1 and secure:  # a user per process, one writer per key (security.py)
            raise LaunchError("--per-host: not with --secure (the secure profile gives each "
                              "process one vehicle's user and keys)")
        out.mkdir(parents=True, exist_ok=True)
        eff = scenarios.effective(sc, vehicles=vehicles, seed=seed, strategy=strategy)
        if autopilot == "mavlink":
            eff = on_the_earth(eff)
        scenario_path = out / "scenario.toml"
        scenario_path.write_bytes(scenarios.dumps(eff))
        self.scenario = eff
        self.launch = Launch(out, scenario_path, mission, eff.vehicles.count, speed,
                             duration if duration is not None else eff.mission.duration,
                             checkpoints=checkpoints, autopilot=autopilot, live=live,
                             per_host=per_host)
        roles.services(0, autopilot)  # a clear error for an unknown one
        # flown through MAVLink: one simulated PX4 per vehicle on a UDP port of its own,
        # sending to its bridge as PX4 sends to a companion computer
        sims = {i: free_udp_port() for i in range(eff.vehicles.count)} \
            if autopilot == "mavlink" else {}
        self.launch.mavlink = {i: f"udpin://127.0.0.1:{p}" for i, p in sims.items()}
        self._sim_links = {i: f"udpout:127.0.0.1:{p}" for i, p in sims.items()}
        if env:
            self.launch.env.update(env)
        self.keys = Keys(mission)
        self.security = None  # secure: the run's certificates and credentials (security.py)
        # the router drops what a peer sends on a key beyond its rate (rate_limits.py)
        limits = rate_limits.downsampling(eff, self.keys, eff.vehicles.count, speed,
                                          autopilot)
        if secure:
            from smc.launch import security

            # mutual TLS, a user and password per process, access control on the router;
            # all secrets under out/secure (mode 0600), none in a log or on a command line.
            try:
                sec = self.security = security.make_profile(
                    out / "secure", mission, eff.vehicles.count, autopilot=autopilot,
                    optional=self.launch.optional)
            except (OSError, RuntimeError) as e:  # make_profile left nothing behind
                raise LaunchError(f"cannot make the secure profile in {out / 'secure'}: "
                                  f"{e}") from None
            # the CA signed the router's certificate and every process's; nothing else
            # will be signed for this run, so its private key goes now rather than stay
            sec.certs.ca_key.unlink(missing_ok=True)
            self.endpoint = f"tls/127.0.0.1:{free_port()}"
            self.launch.router_config = security.write_private_config(
                sec.dir / "zenoh-router.json5",
                zb.router_config(self.endpoint, **sec.router_extra(), downsampling=limits))
            self.launch.client_configs = {user: security.write_private_config(
                sec.dir / f"zenoh-{user}.json5",
                zb.client_config(self.endpoint, **sec.client_extra(user)))
                for user in sec.credentials}
            self.launch.client_config = self.launch.client_configs["station"]
        else:
            self.endpoint = f"tcp/127.0.0.1:{free_port()}"
            self.launch.router_config = zb.write_config(
                out / "zenoh-router.json5", zb.router_config(self.endpoint,
                                                             downsampling=limits))
            self.launch.client_config = zb.write_config(out / "zenoh-client.json5",
                                                        zb.client_config(self.endpoint))
        self.station: ZenohStation | None = None
        self.watch: Watch | None = None

    def __enter__(self) -> ProcessMission:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def session(self):
        return self.station.session

    @property
    def status(self) -> list[MissionStatus]:
        return self.station.status

    def start_router(self) -> None:
        router = self.launch.spawn("router", ["-m", "smc.launch.router", "--config",
                                              str(self.launch.router_config)])
        wait_port(int(self.endpoint.rsplit(":", 1)[1]), router)

    def open_session(self) -> None:
        self.station = ZenohStation(zb.load_config(self.launch.client_config),
                                   self.launch.mission)

    def watch_run(self) -> Watch:
        """Named warnings from the mission's status, health and liveliness (watch.py),
        checked in fly_until; everything said is kept in launch.warnings."""
        self.watch = Watch(self.station.bus, self.keys, self.launch.n_vehicles,
                           self.scenario.mission.replan_period, self.launch.autopilot)
        self.launch.warnings = self.watch.said
        return self.watch

    def start_services(self) -> None:
        for i, link in self._sim_links.items():  # the autopilots first, as on a field
            self.launch.spawn(f"mavlink-sim-{i}", [
                "-m", "smc_services.mavlink_sim", "--id", str(i), "--scenario",
                str(self.launch.scenario_path), "--mavlink", link, "--speed",
                f"{self.launch.speed:g}"], role="mavlink-sim", ident=i)
        for role, ids in self.launch.hosted():  # a fleet host for several ids
            self.launch.spawn_service(role, ids)

    def wait_alive(self, want: set[str] | None = None, timeout: float = READY_TIMEOUT,
                   stop_event: threading.Event | None = None) -> bool:
        """Until every expected service holds its liveliness token; False if stopped."""
        want = want or {self.keys.alive(r, i) for r, i in self.launch.expected()}
        deadline = time.monotonic() + timeout
        while True:
            missing = self.station.missing(want)
            if not missing:
                return True
            _check(self.launch)
            if stop_event is not None and stop_event.is_set():
                return False
            if time.monotonic() > deadline:
                raise LaunchError(f"services not alive after {timeout:.0f} s: "
                                  f"{sorted(missing)}")
            time.sleep(0.05)

    def bring_up(self, timeout: float = READY_TIMEOUT,
                 stop_event: threading.Event | None = None) -> bool:
        """Router, station session, every service, and wait until all are alive."""
        self.start_router()
        self.open_session()
        self.start_services()
        return self.wait_alive(timeout=timeout, stop_event=stop_event)

    def kill(self, name: str) -> float:
        """SIGKILL one process (a fault, expected from now on); the mission time of it."""
        proc = self.launch.procs[name]
        proc.expected_exit = True
        proc.popen.kill()
        return self.mission_time()

    def restart(self, name: str, timeout: float = READY_TIMEOUT) -> float:
        """Respawn a process that was killed (or died): same role, id, config (in a secure
        mission its own credentials) and state folder. It rejoins as a late joiner: asks
        the station for the mission start, starts at once, restores its checkpoint. Waits
        until its liveliness token is up (the router: its port); returns the mission time
        of the respawn. (Without checkpoints it starts clean.)"""
        old = self.launch.procs.get(name)
        if old is None:
            raise LaunchError(f"no process {name!r} in this mission to restart")
        try:
            old.popen.wait(timeout=STOP_TIMEOUT)  # reap it first
        except subprocess.TimeoutExpired:
            raise LaunchError(f"{name} is still running: kill it before restarting it") \
                from None
        # a fleet host's: the token of every vehicle it runs
        tokens = set() if old.role == "router" else {self.keys.alive(old.role, i)
                                                     for i in old.ids}
        if tokens:  # the dead one's tokens gone first, so they are not mistaken
            deadline = time.monotonic() + 5.0  # for the new one's (a kill: milliseconds)
            while self.station.missing(tokens) != tokens and time.monotonic() < deadline:
                time.sleep(0.01)
        t = self.mission_time()
        proc = self.launch.respawn(name)
        if not tokens:
            wait_port(int(self.endpoint.rsplit(":", 1)[1]), proc)
        else:
            self.wait_alive(tokens, timeout=timeout)
        return t

    def start_mission(self) -> None:
        self.station.start_mission(self.launch.speed, self.launch.duration)

    def mission_time(self) -> float:
        return self.station.mission_time() if self.station else 0.0

    def fly_until(self, t: float, progress=None, stop_event: threading.Event | None = None,
                  check: bool = True, warn=None) -> bool:
        """Wait until mission time t (False if stopped first), watching the services;
        warn(warning) for each warning the watch (if any) finds beginning."""
        stop_event = stop_event or threading.Event()
        end_wall = self.station.wall_start + t / self.launch.speed
        want = {self.keys.alive(r, i) for r, i in self.launch.expected()}
        while not stop_event.is_set():
            if check:
                _check(self.launch)
            if progress is not None:
                progress(self.mission_time(), self.status[-1] if self.status else None)
            if self.watch is not None:
                alive = want - self.station.missing(want)
                for w in self.watch.check(self.mission_time(), list(self.status), alive):
                    if warn is not None:
                        warn(w)
            if time.time() >= end_wall:
                return True
            stop_event.wait(min(0.1, max(0.0, end_wall - time.time())))
        return False

    def close(self) -> None:
        if self.station is not None:
            self.station.close()
            self.station = None
        self.launch.stop_all()


def run(sc: scenarios.Scenario, out: Path, *, vehicles: int | None = None, speed: float = 1.0,
        duration: float | None = None, seed: int | None = None, mission: str = "default",
        progress=None, stop_event: threading.Event | None = None,
        strategy: str | None = None, secure: bool = False, warn=None,
        autopilot: str = "sim", live: int | None = None, hosts: bool = False,
        cuts: tuple = (), per_host: int = 1) -> Launch:
    """Run a whole mission over Zenoh; returns when it is over (or stop_event is set).

    progress(t, status) is called as the mission goes, warn(warning) for each named
    warning as it begins (watch.py; all of them end up in launch.warnings). Raises
    LaunchError if a service dies unexpectedly (after stopping the rest). secure: TLS
    links, per-service users and the router's access control, with certificates made for
    this run (security.py). autopilot "mavlink": each vehicle a simulated PX4
    (mavlink-sim) flown by an autopilot-bridge over UDP on loopback, not vehicle-sim.
    live: a viewer process serving the mission to Foxglove on that port (0: a free one).
    hosts: each host (the ground station, every vehicle) in a network namespace of its
    own, with its own router, linked as on a field (hosts_mission.py); `cuts`
    (hosts_mission.Cut) take vehicles' datalinks down for a while. per_host K > 1: each
    process of a fleet role (vehicle-sim, atr-sensor) hosts up to K vehicles, contiguous
    ids (smc.launch.fleet): ceil(N/K) of each instead of N.
    No checkpoints: a dead service ends this run, so they would never be read, and each
    costs a file replace (~0.25 ms here, ten per mission second with 4 vehicles: at x50 the
    services fell behind). ProcessMission (tests) and deployments (deploy/smc.env) keep them.
    """
    stop_event = stop_event or threading.Event()
    kind, more = ProcessMission, {"per_host": per_host}
    if hosts:
        from smc.launch.hosts_mission import HostsMission

        if per_host > 1:  # a host per vehicle, in a namespace of its own
            raise LaunchError("--per-host: not with --hosts (each vehicle is a host there)")
        kind, more = HostsMission, {"cuts": tuple(cuts)}
    with kind(sc, out, vehicles=vehicles, speed=speed, duration=duration, seed=seed,
              mission=mission, strategy=strategy, secure=secure, checkpoints=False,
              autopilot=autopilot, live=live, **more) as m:
        if m.bring_up(stop_event=stop_event):
            m.watch_run()
            m.start_mission()
            m.fly_until(m.launch.duration, progress, stop_event, warn=warn)
    return m.launch


def _check(launch: Launch) -> None:
    dead = launch.dead()
    if dead:
        p = dead[0]
        raise LaunchError(f"service {p.name} exited unexpectedly (code {p.popen.returncode}); "
                          f"see {p.log}")
