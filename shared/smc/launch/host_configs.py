"""Each host's Zenoh configs in a deployment over many hosts (smc.launch.hosts): its
router's, and its processes', clients of that router.

A router listens on its host's address and port (and on 127.0.0.1 at the same port, for
its own services, whatever the datalink does), and keeps a link to every router its host
`connect`s to: Zenoh 1.10's routers open every endpoint of `connect/endpoints`, each in
the background, and try each again until it answers. So the alternates of a host are
not tried in order, one at a time: each is a link kept beside the first, and Zenoh
routes over those up (a client's endpoints are tried in order; a router's, all at once).
A link that says nothing for a lease (not even a keep-alive) is closed and tried again
(RETRY). Measured between two network namespaces (veth, the link of one end set down;
the vehicle side's sockets blackholed when it is the ground's end): each side saw the
link dead 1.5-1.9 s after the cut and linked again 0.8-1.1 s after the link came back
(0.2-0.6 s when the vehicle's own end was down: its connect fails at once), mutual TLS
or not; on loopback tests/test_hosts.py measures the same. Its rate limits
(smc.runtime.rate_limits) are those of the keys it carries: a vehicle host's router,
its own vehicles'; a router of a host with a mission-wide service (which hears every
vehicle), or of no service (a relay), every key. With a HostsProfile
(smc.launch.host_security) every link is mutual TLS, every process logs in with its own
user, and each router enforces its access control.

    host_configs(hosts, profile)       -> {host: HostConfig}: the configs as dicts
    write_host_configs(hosts, out, ...) : out/<host>/ for each host, to copy there
"""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass
from pathlib import Path

from smc import scenario as scenarios
from smc.launch import host_security, security
from smc.launch.host_security import HostsProfile
from smc.launch.hosts import Hosts
from smc.runtime import rate_limits, roles
from smc.runtime import zenoh_bus as zb
from smc.runtime.bus import Keys

# A lease of 2 s, a keep-alive every half second: a link silent for 2 s is dead (as every
# session of ours, zenoh_bus.base_config). A dead link is tried again at once, then after
# 0.25, 0.5, 0.5, ... s; an attempt that hangs (a datalink that swallows packets: its
# SYNs go nowhere) gives up after OPEN_TIMEOUT_MS, time for a TLS handshake over a slow
# radio, so that a fresh one starts.
LEASE_MS = 2000
KEEP_ALIVE = 4
RETRY = {"period_init_ms": 250, "period_max_ms": 500, "period_increase_factor": 2}
OPEN_TIMEOUT_MS = 1500
LOOPBACK = "127.0.0.1"


@dataclass
class HostConfig:
    """What one host runs: its router's config, each of its processes' session configs
    (one shared config without a profile; with one, each process's own user), the
    services it runs, and whether the station (`smc start`) runs there."""

    name: str
    router: dict
    clients: dict[str, dict]  # process name ("vehicle-sim-0", "station") -> its config
    services: list[tuple[str, int]]  # (role, id), in roles.services order
    station: bool
    secure: bool = False

    @property
    def client(self) -> dict:
        """The one config every process of the host opens its session with (no profile:
        none logs in). Secure, each has its own: `clients[name]`."""
        if self.secure:
            raise ValueError(f"{self.name}: a secure host's processes each have their own "
                             "config: clients[name]")
        return next(iter(self.clients.values()))


def host_configs(hosts: Hosts, profile: HostsProfile | None = None) -> dict[str, HostConfig]:
    """Every host's configs, naming the profile's files where they are (to run them on
    this machine; write_host_configs gives each host its own copies)."""
    scheme = "tls" if profile else "tcp"
    if profile and (fleet := [h.name for h in hosts.hosts if h.fleet]):
        raise ValueError(f"fleet host {fleet[0]}: not in the secure profile (a user, its "
                         "certificate and keys per vehicle process)")
    sc = _rates_scenario(hosts)
    configs = {}
    for h in hosts.hosts:
        router = router_config(hosts, h.name, profile, sc)
        local = _endpoint(scheme, h.address if _loopback(h.address) else LOOPBACK, h.port)
        clients = {}
        for role, ident in hosts.processes(h.name):
            user = roles.process_name(role, ident)
            extra = profile.mission.client_extra(user) if profile else {}
            clients[user] = zb.client_config(local, **extra)
        configs[h.name] = HostConfig(h.name, router, clients, hosts.services(h.name),
                                     hosts.where("station") == h.name, profile is not None)
    return configs


def router_config(hosts: Hosts, name: str, profile: HostsProfile | None = None,
                  sc: scenarios.Scenario | None = None) -> dict:
    """Host `name`'s router: listeners, links, lease, rate limits; with a profile, its
    TLS, passwords and access control (host_security.router_extra)."""
    h = hosts.host(name)
    scheme = "tls" if profile else "tcp"
    listen = [_endpoint(scheme, h.address, h.port)]
    if not _loopback(h.address):
        listen.append(_endpoint(scheme, LOOPBACK, h.port))
    transport: dict = {"link": {"tx": {"lease": LEASE_MS, "keep_alive": KEEP_ALIVE}},
                       "unicast": {"open_timeout": OPEN_TIMEOUT_MS}}
    extra: dict = {"listen": {"endpoints": listen}, "transport": transport}
    if profile:
        secure = host_security.router_extra(hosts, profile, name)
        transport["link"]["tls"] = secure["transport"]["link"]["tls"]
        transport["auth"] = secure["transport"]["auth"]
        extra["access_control"] = secure["access_control"]
    if h.connect:
        peers = [hosts.host(n) for n in h.connect]
        extra["connect"] = {"endpoints": [_endpoint(scheme, p.address, p.port) for p in peers],
                            "retry": dict(RETRY)}
    limits = _limits(hosts, name, sc or _rates_scenario(hosts))
    if limits:
        extra["downsampling"] = limits
    return zb.router_config(listen[0], **extra)


def write_host_configs(hosts: Hosts, out: Path, profile: HostsProfile | None = None,
                       root: Path | None = None) -> dict[str, Path]:
    """out/<host>/ for every host: router.json5; client.json5 (secure: <user>.json5 for
    each of its processes, and tls/ with the CA's certificate, its router's certificate
    and key and its services', and passwords, its router's dictionary; folder 0700, files
    0600); services.txt, what to enable there. Copy the folder to the host as `root`
    (e.g. /etc/smc): the configs name their files there (default: where they are)."""
    out = Path(out).resolve()
    folders = {}
    for name, hc in host_configs(hosts, profile).items():
        d = folders[name] = out / name
        here = Path(root) if root else d
        if profile:
            moved = _copy_secrets(hosts, profile, name, _private_dir(d), here)
            files = {f"{user}.json5": cfg for user, cfg in hc.clients.items()}
            for file, cfg in {**files, "router.json5": hc.router}.items():
                security.write_private_config(d / file, _renamed(cfg, moved))
        else:
            d.mkdir(parents=True, exist_ok=True)
            zb.write_config(d / "router.json5", hc.router)
            zb.write_config(d / "client.json5", hc.client)
        (d / "services.txt").write_text(services_text(hosts, hc, here))
    return folders


def services_text(hosts: Hosts, hc: HostConfig, root: Path) -> str:
    """What host hc.name runs: the systemd units to enable, or the commands by hand."""
    def config(user: str) -> Path:
        return root / (f"{user}.json5" if hc.secure else "client.json5")

    hosted = hosts.hosted(hc.name)  # a fleet host's runs of ids: smc-vehicle-sim@0-3
    units = ["smc-router"] + [f"smc-{r}@{roles.ids_text(ids)}" if roles.role(r).per_vehicle
                              else f"smc-{r}" for r, ids in hosted]
    lines = [f"# host {hc.name} of mission {hosts.mission}: its router and its services.",
             f"# This folder goes to {root} on the host; /etc/smc/smc.env and the "
             "scenario as README says.",
             "# With systemd (deploy/systemd, `smc deploy units`):",
             f"systemctl enable --now {' '.join(units)}"]
    if hc.secure:
        lines.append(f"# each unit with its own --zenoh {config('USER')} (README, secure "
                     "profile: a drop-in)")
    lines += ["# or by hand, each in a shell of its own (after `. /etc/smc/smc.env`):",
              f"smc-router --config {root / 'router.json5'}"]
    for role, ids in hosted:
        lines.append(f"smc service {role} --scenario $SMC_SCENARIO --zenoh "
                     f"{config(roles.host_name(role, ids))} --mission {hosts.mission} "
                     f"--id {roles.ids_text(ids)} --state $SMC_STATE" + _role_args(role))
    if hc.station:
        lines.append(f"# the station, from here: smc start --scenario $SMC_SCENARIO --zenoh "
                     f"{config('station')} --mission {hosts.mission}")
    return "\n".join(lines) + "\n"


# -- helpers --------------------------------------------------------------------------------
def _role_args(role: str) -> str:
    return {"recorder": " --log $SMC_LOG", "viewer": " --port $SMC_VIEWER_PORT",
            "autopilot-bridge": " --mavlink $SMC_MAVLINK"}.get(role, "")


def _limits(hosts: Hosts, name: str, sc: scenarios.Scenario) -> list[dict]:
    """The rate limits of the keys host `name`'s router carries (module doc)."""
    keys = Keys(hosts.mission)
    every = rate_limits.downsampling(sc, keys, hosts.vehicles, hosts.speed, hosts.autopilot)
    mine = hosts.services(name)
    if not mine or any(not roles.role(r).per_vehicle for r, _ in mine):
        return every  # it passes on what others say, or it hears every vehicle
    carried = {k for r, i in mine for k in roles.role(r).publishes(keys, i)}
    carried |= {keys.command(i) for i in hosts.host(name).vehicles}
    rules = [r for r in every[0]["rules"] if r["key_expr"] in carried]
    return [{**every[0], "rules": rules}] if rules else []


def _rates_scenario(hosts: Hosts) -> scenarios.Scenario:
    """The scenario whose rates the limits follow: the file's `scenario` (a path beside
    the hosts file, or a shipped name), or the nominal one."""
    if hosts.scenario is None:
        return scenarios.Scenario(name=hosts.mission)
    beside = Path(hosts.source).parent / hosts.scenario if hosts.source else None
    return scenarios.load(str(beside) if beside and beside.is_file() else hosts.scenario)


def _copy_secrets(hosts: Hosts, profile: HostsProfile, name: str, d: Path,
                  here: Path) -> dict[str, str]:
    """Copy what host `name` needs of the profile into d/ (tls/, passwords); returns
    each source path -> the path its config names on the host."""
    tls = _private_dir(d / "tls")
    me = profile.routers[name]
    files = {profile.ca_cert: "ca-cert.pem", me.cert: "router-cert.pem",
             me.key: "router-key.pem"}
    for role, ident in hosts.processes(name):
        mine = profile.mission.certs.clients[roles.process_name(role, ident)]
        files.update({mine.cert: mine.cert.name, mine.key: mine.key.name})
    moved = {}
    for src, dst in files.items():
        _copy_private(src, tls / dst)
        moved[str(src)] = str(here / "tls" / dst)
    _copy_private(profile.dictionaries[name], d / "passwords")
    moved[str(profile.dictionaries[name])] = str(here / "passwords")
    return moved


def _copy_private(src: Path, dst: Path) -> None:
    security.write_private(dst, Path(src).read_text())


def _private_dir(d: Path) -> Path:
    d.mkdir(mode=0o700, parents=True, exist_ok=True)
    d.chmod(0o700)
    return d


def _renamed(cfg, moved: dict[str, str]):
    """The config with every file it names at its path on the host."""
    if isinstance(cfg, dict):
        return {k: _renamed(v, moved) for k, v in cfg.items()}
    if isinstance(cfg, list):
        return [_renamed(v, moved) for v in cfg]
    return moved.get(cfg, cfg) if isinstance(cfg, str) else cfg


def _endpoint(scheme: str, address: str, port: int) -> str:
    return f"{scheme}/[{address}]:{port}" if ":" in address else f"{scheme}/{address}:{port}"


def _loopback(address: str) -> bool:
    try:
        return ipaddress.ip_address(address).is_loopback
    except ValueError:
        return address == "localhost"
