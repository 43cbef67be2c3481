"""`smc run --hosts`: a mission's hosts as network namespaces on this machine (netns.py),
one Zenoh router per host, linked over the datalink as on a field: the ground station's
(recorder, fusion, coordinator, the viewer) and one per vehicle host (its simulator or
autopilot bridge, its sensor), each vehicle's router connecting to the ground's over its
veth; every service a client of its own host's router on the host's loopback. The
launcher (the station) stays outside the namespaces and reaches the ground router by a
Unix socket, the one endpoint a filesystem shares across network namespaces.

Each vehicle host keeps its own log too: a recorder of that vehicle's keys alone
(`recorder_of`: recorder-uavI, id I + 1, `--vehicle I`) writes OUT/hosts/uavI/mission.mcap,
so what the vehicle did while its link was down is on record; `smc export OUT` merges it
with the ground's OUT/mission.mcap. The launcher waits for it as for the mission's services
(`smc start` in a deployment does not: it is no role of the table) and stops it with the
recorders, last.

`--cut VEHICLE:T:SECONDS` takes that vehicle's link down at mission time T for SECONDS.
The configs are a deployment's (smc.launch.host_configs): Zenoh's transport lease
(LEASE_MS) decides how soon each side sees a cut link (the vehicle's liveliness vanishes
at the ground, the coordinator replans without it), and a vehicle router tries its link
again every half second at most, so it relinks within about that once the link is back.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from smc.launch.host_configs import host_configs
from smc.launch.hosts import Hosts
from smc.launch.launcher import READY_TIMEOUT, ProcessMission
from smc.launch.netns import Netns
from smc.launch.processes import LaunchError
from smc.runtime import roles
from smc.runtime import zenoh_bus as zb

PORT = 7447  # every host's router, inside its own namespace


@dataclass(frozen=True)
class Cut:
    """Vehicle `vehicle`'s datalink down at mission time t for `seconds`."""

    vehicle: int
    t: float
    seconds: float

    @classmethod
    def parse(cls, text: str) -> Cut:
        try:
            v, t, s = text.split(":")
            cut = cls(int(v), float(t), float(s))
        except ValueError:
            raise ValueError(f"--cut {text}: expected VEHICLE:T:SECONDS, e.g. 1:60:10") \
                from None
        if cut.vehicle < 0 or not cut.t >= 0 or not 0 < cut.seconds < 1e6:
            raise ValueError(f"--cut {text}: expected a vehicle id >= 0, a time >= 0 and "
                             "a positive length")
        return cut


def host_of(name: str) -> str:
    """The host a process runs on: a vehicle's on its own, the rest at the ground."""
    for r in roles.ROLES:
        if r.per_vehicle and name.startswith(r.name + "-"):
            return f"uav{name.rsplit('-', 1)[1]}"
    if name.startswith("mavlink-sim-"):  # the autopilot flies with its vehicle
        return f"uav{name.rsplit('-', 1)[1]}"
    if name.startswith("recorder-uav"):  # a vehicle host's own log
        return name.removeprefix("recorder-")
    return "ground"


def recorder_of(vehicle: int) -> tuple[str, int]:
    """The process name and id of the recorder on board `vehicle`'s host: recorder-uavI,
    id I + 1, so that its liveliness token and Health are apart from the ground recorder's
    (id 0; smc_services.recorder.recorded checks the id against its --vehicle)."""
    return f"recorder-uav{vehicle}", vehicle + 1


class HostsMission(ProcessMission):
    """A ProcessMission whose hosts are network namespaces (module docstring)."""

    def __init__(self, sc, out: Path, *, cuts: tuple[Cut, ...] = (), **kw):
        if kw.get("secure"):
            raise LaunchError("--hosts with --secure: not yet (each host's router needs its "
                              "own certificate and access control)")
        super().__init__(sc, out, **kw)
        n = self.launch.n_vehicles
        for c in cuts:
            if c.vehicle >= n:
                raise LaunchError(f"--cut {c.vehicle}:{c.t:g}:{c.seconds:g}: no vehicle "
                                  f"{c.vehicle} in a mission of {n}")
        self.cuts = sorted(cuts, key=lambda c: c.t)
        self.net = Netns(["ground", *[f"uav{i}" for i in range(n)]])
        hosts = out / "hosts"
        hosts.mkdir(mode=0o700, exist_ok=True)
        self.socket = hosts / "ground.sock"
        # each host's configs as a deployment's (smc deploy config): the same routers,
        # links, lease and rate limits, at the namespaces' addresses
        self.hosts = Hosts.of_mission(
            self.keys.mission, n, [self.net.address(h) for h in self.net.hosts], PORT,
            autopilot=self.launch.autopilot, optional=self.launch.optional,
            speed=self.launch.speed, scenario=str(self.launch.scenario_path))
        configs = host_configs(self.hosts)
        # ...and the ground's router on a Unix socket too, for the station out here
        configs["ground"].router["listen"]["endpoints"].append(f"unixsock-stream/{self.socket}")
        self.router_configs = {h: zb.write_config(hosts / f"router-{h}.json5", hc.router)
                               for h, hc in configs.items()}
        clients = {h: zb.write_config(hosts / f"client-{h}.json5", hc.client)
                   for h, hc in configs.items()}
        names = [roles.process_name(r, i) for r, i in self.launch.expected()]
        names += [recorder_of(i)[0] for i in range(n)]  # the on-board recorders
        self.launch.client_configs = {name: clients[host_of(name)] for name in names}
        self.logs = {i: hosts / f"uav{i}" / "mission.mcap" for i in range(n)}  # on board
        # the station's, and any outside client's (smc topic): the ground's Unix socket
        self.launch.client_config = zb.write_config(
            out / "zenoh-client.json5", zb.client_config(f"unixsock-stream/{self.socket}"))
        self.endpoint = f"unixsock-stream/{self.socket}"

    def start_router(self) -> None:
        self.net.up()
        for h, cfg in self.router_configs.items():
            name = f"router-{h}"
            self.launch.prefix[name] = self.net.prefix(h)
            proc = self.launch.spawn(name, ["-m", "smc.launch.router", "--config", str(cfg)],
                                     role="router")
            self._wait_router(h, proc)

    def start_services(self) -> None:
        for role, ident in self.launch.expected():
            name = roles.process_name(role, ident)
            self.launch.prefix[name] = self.net.prefix(host_of(name))
        for i in self._sim_links:
            self.launch.prefix[f"mavlink-sim-{i}"] = self.net.prefix(f"uav{i}")
        super().start_services()
        for i, log in self.logs.items():
            name, ident = recorder_of(i)
            self.launch.prefix[name] = self.net.prefix(host_of(name))
            self.launch.spawn_service("recorder", ident, name=name, log=log,
                                      more=("--vehicle", str(i)))

    def wait_alive(self, want: set[str] | None = None, timeout: float = READY_TIMEOUT,
                   stop_event: threading.Event | None = None) -> bool:
        """As ProcessMission's, the hosts' own recorders awaited too (by default)."""
        want = want or {self.keys.alive(r, i) for r, i in self.launch.expected()} | {
            self.keys.alive("recorder", recorder_of(i)[1]) for i in self.logs}
        return super().wait_alive(want, timeout, stop_event)

    def _wait_router(self, host: str, proc, timeout: float = 15.0) -> None:
        """Until the host's router takes connections on its loopback (inside its namespace)."""
        probe = [*self.net.prefix(host), sys.executable, "-c",
                 f"import socket; socket.create_connection(('127.0.0.1', {PORT}), 1).close()"]
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if proc.popen.poll() is not None:
                raise LaunchError(f"the Zenoh router of {host} exited at start; see {proc.log}")
            if subprocess.run(probe, capture_output=True).returncode == 0:
                return
            time.sleep(0.1)
        raise LaunchError(f"the Zenoh router of {host} took no connection in {timeout:g} s; "
                          f"see {proc.log}")

    def fly_until(self, t: float, progress=None, stop_event: threading.Event | None = None,
                  check: bool = True, warn=None) -> bool:
        def cutting(now: float, status) -> None:
            self.apply_cuts(now)
            if progress is not None:
                progress(now, status)

        return super().fly_until(t, cutting, stop_event, check, warn)

    def apply_cuts(self, now: float) -> None:
        """Take down or bring back the links whose time has come."""
        for c in self.cuts:
            h = f"uav{c.vehicle}"
            down = c.t <= now < c.t + c.seconds
            if down and h not in self.net.cuts:
                self.net.cut(h)
            elif not down and h in self.net.cuts and not any(
                    d.vehicle == c.vehicle and d.t <= now < d.t + d.seconds for d in self.cuts):
                self.net.restore(h)

    def close(self) -> None:
        try:
            super().close()
        finally:
            self.net.down()
