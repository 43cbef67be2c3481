"""The hosts of a deployment over many machines: one Zenoh router per host (the ground
station's, each vehicle's computer), vehicle hosts linking their router to the ground's
(alternates beside it), every service a client of its own host's router.

A TOML file says where each router listens, which of the mission's roles each host runs,
whose vehicles' roles, and which routers it links to:

    mission = "field-test"
    vehicles = 2                 # fleet size (ids 0..N-1)
    autopilot = "sim"            # or "mavlink" (roles.AUTOPILOTS)
    [[hosts]]
    name = "ground"
    address = "10.77.0.1"        # where its router listens, and others reach it
    port = 7447
    roles = ["recorder", "fusion", "coordinator", "viewer"]
    [[hosts]]
    name = "uav0"
    address = "10.77.0.10"
    vehicles = [0]               # the per-vehicle roles of these ids
    connect = ["ground"]         # the routers it links to
    fleet = false                # true: its vehicles' simulators in one process, their
                                 # sensors in another (smc.launch.fleet)

`load_hosts` reads and checks it (a HostsError naming the file and the field, one line),
`Hosts.of_mission` builds the usual shape in code (a ground host, one host per vehicle),
and smc.launch.host_configs makes each host's Zenoh configs from it.
"""

from __future__ import annotations

import ipaddress
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Literal

import msgspec

from smc.runtime import roles
from smc.runtime.bus import Keys

PORT = 7447  # Zenoh's own default
GROUND = "ground"  # of_mission's names: the ground station, and uav<i> for vehicle i
NAME = re.compile(r"[a-z0-9](?:[a-z0-9-]{0,61}[a-z0-9])?\Z")  # a DNS label, lower case
LABEL = re.compile(r"(?!-)[A-Za-z0-9-]{1,63}(?<!-)\Z")

Port = Annotated[int, msgspec.Meta(ge=1, le=65535)]
VehicleId = Annotated[int, msgspec.Meta(ge=0)]


class HostsError(ValueError):
    """A hosts file that cannot be used; the message names the file and the field."""


class HostSpec(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """One machine: where its router listens, the mission-wide roles it runs (`roles`),
    the vehicles whose per-vehicle roles it runs, the routers its router links to."""

    name: str  # its folder, its router's Zenoh user and certificate CN
    address: str  # IP or host name its router listens on and others reach it at
    port: Port = PORT
    roles: list[str] = []
    vehicles: list[VehicleId] = []
    connect: list[str] = []  # host names; its router keeps a link to each it can reach
    fleet: bool = False  # its vehicles of a fleet role in one process each run of ids

    def __post_init__(self) -> None:
        if not NAME.match(self.name):
            raise ValueError(f"name: expected a plain name (lower-case letters, digits and "
                             f"'-', at most 63), got {self.name!r}")
        _check_address(self.address)


class Hosts(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """Every host of one mission, checked as a whole: each of the mission's roles on
    exactly one host, each vehicle on exactly one, links only to hosts of the file, and
    every host linked (directly or through others) to every other."""

    mission: str
    vehicles: Annotated[int, msgspec.Meta(ge=1)]  # fleet size: ids 0..vehicles-1
    autopilot: Literal[roles.AUTOPILOTS] = "sim"
    speed: Annotated[float, msgspec.Meta(gt=0)] = 1.0  # the routers' rate limits allow it
    scenario: str | None = None  # whose rates the limits follow; None: the nominal ones
    hosts: list[HostSpec]
    source: str = ""  # the file it came from (set by the loader, not by the file)

    def __post_init__(self) -> None:
        _check(self)

    @classmethod
    def of_mission(cls, mission: str, n_vehicles: int, addresses: str | Sequence[str],
                   ports: int | Sequence[int] = PORT, *, autopilot: str = "sim",
                   optional: tuple[str, ...] = (), speed: float = 1.0,
                   scenario: str | None = None) -> Hosts:
        """A ground host running every mission-wide role (and the `optional` ones), and
        one host `uav<i>` per vehicle, its router linked to the ground's. `addresses`
        and `ports`: the ground's first, then vehicle i's; or one for all."""
        count = n_vehicles + 1
        addresses = [addresses] * count if isinstance(addresses, str) else list(addresses)
        ports = [ports] * count if isinstance(ports, int) else list(ports)
        if len(addresses) != count or len(ports) != count:
            raise ValueError(f"addresses, ports: expected one or {count} (the ground's, "
                             f"then each vehicle's), got {len(addresses)} and {len(ports)}")
        ground = [r.name for r in roles.ROLES if not r.per_vehicle and r.module
                  and (not r.optional or r.name in optional)]  # the station: with them
        hosts = [HostSpec(name=GROUND, address=addresses[0], port=ports[0], roles=ground)]
        hosts += [HostSpec(name=f"uav{i}", address=addresses[1 + i], port=ports[1 + i],
                           vehicles=[i], connect=[GROUND]) for i in range(n_vehicles)]
        return cls(mission=mission, vehicles=n_vehicles, autopilot=autopilot, speed=speed,
                   scenario=scenario, hosts=hosts)

    # -- what runs where -----------------------------------------------------------------
    @property
    def optional(self) -> tuple[str, ...]:
        """The optional roles of the mission: those a host runs (the viewer)."""
        return tuple(r for r in roles.OPTIONAL if any(r in h.roles for h in self.hosts))

    @property
    def names(self) -> list[str]:
        return [h.name for h in self.hosts]

    def host(self, name: str) -> HostSpec:
        for h in self.hosts:
            if h.name == name:
                return h
        raise KeyError(f"no host {name!r} (hosts: {', '.join(self.names)})")

    def where(self, role: str, ident: int = 0) -> str:
        """The host that runs a process (the station, unless a host names it: the
        coordinator's host, where `smc start` runs)."""
        if roles.role(role).per_vehicle:
            named = [h.name for h in self.hosts if ident in h.vehicles]
        else:
            named = [h.name for h in self.hosts if role in h.roles]
            if not named and role == "station":
                return self.where("coordinator")
        if not named:
            raise KeyError(f"{roles.process_name(role, ident)}: on no host of the mission")
        return named[0]

    def processes(self, name: str) -> list[tuple[str, int]]:
        """(role, id) of every process on host `name` that opens a session with its
        router (the station too), in the order roles.processes gives them."""
        every = roles.processes(self.vehicles, self.autopilot, self.optional)
        return [(r, i) for r, i in every if self.where(r, i) == name]

    def services(self, name: str) -> list[tuple[str, int]]:
        """(role, id) of the services (not the station) host `name` runs."""
        return [(r, i) for r, i in self.processes(name) if roles.role(r).module]

    def hosted(self, name: str) -> list[tuple[str, tuple[int, ...]]]:
        """(role, ids) of the service processes of host `name`: on a fleet host one
        process of a fleet role per run of consecutive vehicle ids (a unit
        smc-vehicle-sim@0-3), else one per id."""
        out: list[tuple[str, tuple[int, ...]]] = []
        group = self.host(name).fleet
        for r, i in self.services(name):
            if group and roles.role(r).fleet:
                run = next((k for k, (q, ids) in enumerate(out)
                            if q == r and ids[-1] == i - 1), None)
                if run is not None:
                    out[run] = (r, out[run][1] + (i,))
                    continue
            out.append((r, (i,)))
        return out

    def neighbours(self, name: str) -> list[str]:
        """The hosts whose routers share a link with host `name`'s, either way."""
        me = self.host(name)
        return [h.name for h in self.hosts if h.name in me.connect or name in h.connect]

    def behind(self, name: str, via: str) -> list[str]:
        """The hosts whose messages can reach host `name`'s router over its link with
        `via`'s: those linked to `via` (itself included) without passing `name`."""
        seen, todo = {via}, [via]
        while todo:
            for n in self.neighbours(todo.pop()):
                if n != name and n not in seen:
                    seen.add(n)
                    todo.append(n)
        return [h for h in self.names if h in seen]


def load_hosts(path: str | Path) -> Hosts:
    """Read and check a hosts file; a HostsError naming the file and the field."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise HostsError(f"{path}: cannot read: {e.strerror}") from None
    return loads_hosts(data, source=str(path))


def loads_hosts(data: bytes | str, source: str = "<string>") -> Hosts:
    if isinstance(data, str):
        data = data.encode()
    try:
        raw = msgspec.toml.decode(data)
    except (msgspec.DecodeError, UnicodeDecodeError) as e:
        raise HostsError(f"{source}: not valid TOML: {e}") from None
    if isinstance(raw, dict) and "source" in raw:
        raise HostsError(f"{source}: at `source`: a field set by the loader, not the file")
    try:
        hosts = msgspec.convert(raw, type=Hosts)
    except msgspec.ValidationError as e:
        raise HostsError(f"{source}: {_one_line(str(e))}") from None
    return msgspec.structs.replace(hosts, source=source)


# -- checks -----------------------------------------------------------------------------------
def _check(hs: Hosts) -> None:
    """The checks across hosts, each a ValueError starting with its field's path."""
    try:
        Keys(hs.mission)
    except ValueError as e:
        raise ValueError(f"mission: {e}") from None
    if not hs.hosts:
        raise ValueError("hosts: expected at least one host")
    mine = {r.name for r in roles.ROLES if not r.per_vehicle}
    needed = [r.name for r in roles.ROLES if not r.per_vehicle and r.module and not r.optional]
    users = {roles.process_name(r, i) for r, i in roles.processes(hs.vehicles, hs.autopilot,
                                                                  roles.OPTIONAL)}
    first: dict = {}  # what was seen -> the field that said it first
    for i, h in enumerate(hs.hosts):
        at = f"hosts[{i}]"
        _once(first, ("name", h.name), f"{at}.name", f"{h.name!r}")
        if h.name in users:
            raise ValueError(f"{at}.name: {h.name!r} names a process of the mission (a "
                             "host's name is its router's user): pick another")
        _once(first, ("at", h.address, h.port), f"{at}.port",
              f"{h.address}:{h.port}")
        for k, r in enumerate(h.roles):
            if r not in mine:
                why = (f"{r!r} runs per vehicle: list its vehicles in `vehicles`"
                       if r in roles.BY_NAME else
                       f"unknown role {r!r}: expected one of {', '.join(sorted(mine))}")
                raise ValueError(f"{at}.roles[{k}]: {why}")
            _once(first, ("role", r), f"{at}.roles[{k}]", f"role {r!r}")
        for k, v in enumerate(h.vehicles):
            if v >= hs.vehicles:
                raise ValueError(f"{at}.vehicles[{k}]: vehicle {v} is not of this fleet of "
                                 f"{hs.vehicles} (ids 0..{hs.vehicles - 1})")
            _once(first, ("vehicle", v), f"{at}.vehicles[{k}]", f"vehicle {v}")
    for r in needed:
        if ("role", r) not in first:
            raise ValueError(f"hosts: role {r!r} runs on no host (each of the mission's "
                             "roles on exactly one)")
    for v in range(hs.vehicles):
        if ("vehicle", v) not in first:
            raise ValueError(f"hosts: vehicle {v} is on no host (each on exactly one)")
    _check_links(hs)


def _check_links(hs: Hosts) -> None:
    names = hs.names
    for i, h in enumerate(hs.hosts):
        for k, other in enumerate(h.connect):
            at = f"hosts[{i}].connect[{k}]"
            if other not in names:
                raise ValueError(f"{at}: no host {other!r} (hosts: {', '.join(names)})")
            if other == h.name or other in h.connect[:k]:
                raise ValueError(f"{at}: {other!r} " + ("is this host" if other == h.name
                                                         else "listed twice"))
            if h.name in hs.host(other).connect:
                raise ValueError(f"{at}: {other!r} connects to {h.name!r} already: list "
                                 "a link on one side only")
    linked = set(hs.behind("", names[0]))  # every host linked to the first
    for i, h in enumerate(hs.hosts):
        if h.name not in linked:
            raise ValueError(f"hosts[{i}].connect: {h.name!r} is linked to no router of "
                             f"{names[0]!r}'s (directly or through others)")


def _once(first: dict, what: tuple, at: str, said: str) -> None:
    if what in first:
        raise ValueError(f"{at}: {said} already at `{first[what]}` (each once)")
    first[what] = at


def _check_address(address: str) -> None:
    try:
        ip = ipaddress.ip_address(address)
    except ValueError:
        labels = address.rstrip(".").split(".")
        if (len(address) > 253 or not all(LABEL.match(x) for x in labels)
                or labels[-1].isdigit()):
            raise ValueError(f"address: expected an IP address or a host name, got "
                             f"{address!r}") from None
        return
    if ip.is_unspecified or ip.is_multicast:
        raise ValueError(f"address: expected the address other hosts reach the router at, "
                         f"got {address!r}")


def _one_line(msg: str) -> str:
    """msgspec's 'Expected `int` >= 1 - at `$.hosts[0].port`', and our checks'
    'hosts[0].connect[1]: no host ...' (behind ' - at `$.hosts[0]`' for a host's own
    fields), as 'at `hosts[0].port`: expected ...'."""
    text, sep, where = msg.rpartition(" - at ")
    if not sep:
        text, where = msg, ""
    where = where.strip("`").removeprefix("$").lstrip(".")
    field, colon, rest = text.partition(": ")
    if colon and re.fullmatch(r"[a-z_]+(\[\d+\])?(\.[a-z_]+(\[\d+\])?)*", field):
        where, text = ".".join(p for p in (where, field) if p), rest
    return f"at `{where or 'top level'}`: {text[0].lower() + text[1:]}"
