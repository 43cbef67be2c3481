"""Every role of a mission in one table: which processes a mission of N vehicles has, their
names, the module each runs, and the keys each may publish on.

The launcher (what to start and stop), the secure profile (a user and an access-control
rule per process), the in-process simulation (what to build, in this order) and the
command line (`smc service NAME`) all read this table; nothing else lists roles.

A fleet role's process may host several vehicles (`smc service vehicle-sim --id 0-15`, a
fleet host: smc.launch.fleet), as a SIL rig runs many vehicles per machine; each vehicle
keeps its own keys, liveliness token and Health, so on the bus it is as its own process.
`parse_ids` reads such an `--id`, `hosted` lists a mission's processes when each fleet
process hosts up to K vehicles (`smc run --per-host K`), `host_name` names one.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from smc.runtime.bus import Keys


@dataclass(frozen=True)
class Role:
    name: str  # in keys, logs, process and user names ("vehicle-sim")
    per_vehicle: bool  # one process per vehicle id, named "<role>-<id>"
    module: str | None  # `python -m` entry point of its service; None: not a service
    publishes: Callable[[Keys, int], list[str]]  # the keys it (alone) may put on
    # a role that flies the vehicle, in missions flown that way only: "sim" (the vehicle
    # simulator) or "mavlink" (a bridge to an autopilot); None: in every mission
    autopilot: str | None = None
    optional: bool = False  # in a mission only when asked for (the live view: --live)
    # how much lower its CPU priority than the flight's (os.nice): the live view draws for
    # people, and on a loaded machine the services that fly come first
    nice: int = 0
    # of those, the keys it publishes with history (Bus.declare_publisher: Zenoh's advanced
    # publisher, whose cache a subscriber recovers from after a partition)
    kept: Callable[[Keys, int], list[str]] | None = None
    # one process may host several vehicles of this role (a fleet host, `--id 0-15`)
    fleet: bool = False


AUTOPILOTS = ("sim", "mavlink")  # how a mission's vehicles are flown


ROLES: tuple[Role, ...] = (
    # the ground station: the launcher, `smc start` and `smc stop` (announces the start and
    # the stop, watches status)
    Role("station", False, None, lambda k, i: [k.start(), k.stop()]),
    Role("recorder", False, "smc_services.recorder", lambda k, i: [k.health("recorder", i)]),
    Role("fusion", False, "smc_services.fusion",
         lambda k, i: [k.targets(), k.health("fusion", i)]),
    Role("coordinator", False, "smc_services.coordinator",
         lambda k, i: [k.command(), k.status(), k.health("coordinator", i)]),
    Role("vehicle-sim", True, "smc_services.vehicle_sim",
         lambda k, i: [k.state(i), k.truth(i), k.health("vehicle-sim", i)], "sim",
         kept=lambda k, i: [k.state(i), k.truth(i)], fleet=True),
    Role("autopilot-bridge", True, "smc_services.autopilot_bridge",
         lambda k, i: [k.state(i), k.autopilot(i), k.health("autopilot-bridge", i)],
         "mavlink"),
    Role("atr-sensor", True, "smc_services.atr_sensor",
         lambda k, i: [k.look(i), k.health("atr-sensor", i)], kept=lambda k, i: [k.look(i)],
         fleet=True),
    Role("viewer", False, "smc_services.viewer", lambda k, i: [k.health("viewer", i)],
         optional=True, nice=10),
)
BY_NAME: dict[str, Role] = {r.name: r for r in ROLES}
SERVICES: tuple[str, ...] = tuple(r.name for r in ROLES if r.module is not None)
OPTIONAL: tuple[str, ...] = tuple(r.name for r in ROLES if r.optional)
FLEET: tuple[str, ...] = tuple(r.name for r in ROLES if r.fleet)
MAX_HOSTED = 1024  # vehicles one process may host


def role(name: str) -> Role:
    """The role of that name (ValueError naming the known ones otherwise)."""
    try:
        return BY_NAME[name]
    except KeyError:
        raise ValueError(f"role {name!r}: expected one of {', '.join(BY_NAME)}") from None


def process_name(name: str, ident: int = 0) -> str:
    """A process's name (and Zenoh user): "coordinator", "vehicle-sim-1"; a mission-wide
    role's other instances by their id too ("recorder-2": a vehicle host's own log)."""
    return f"{name}-{ident}" if role(name).per_vehicle or ident else name


def services(n_vehicles: int, autopilot: str = "sim",
             optional: tuple[str, ...] = ()) -> list[tuple[str, int]]:
    """(role, id) of every service process of a mission whose vehicles are flown by
    `autopilot` (AUTOPILOTS), with the optional roles named in `optional`, in the order
    they are built: the ground services, then each vehicle's services in turn."""
    if autopilot not in AUTOPILOTS:
        raise ValueError(f"autopilot {autopilot!r}: expected one of {', '.join(AUTOPILOTS)}")
    for name in optional:
        if not role(name).optional:
            raise ValueError(f"role {name!r} is not optional")
    mine = [r for r in ROLES if r.module is not None and r.autopilot in (None, autopilot)
            and (not r.optional or r.name in optional)]
    ground = [(r.name, 0) for r in mine if not r.per_vehicle]
    return ground + [(r.name, i) for i in range(n_vehicles) for r in mine if r.per_vehicle]


def processes(n_vehicles: int, autopilot: str = "sim",
              optional: tuple[str, ...] = ()) -> list[tuple[str, int]]:
    """(role, id) of every process that connects to the mission's router: the station and
    every service."""
    return [(r.name, 0) for r in ROLES if r.module is None] + services(n_vehicles, autopilot,
                                                                       optional)


def flies(name: str) -> bool:
    """Does the role fly the vehicle (its loss is the vehicle's)?"""
    return role(name).autopilot is not None


def flier(autopilot: str = "sim") -> str:
    """The role that flies each vehicle of a mission flown by `autopilot`."""
    return next(r.name for r in ROLES if r.autopilot == autopilot)


def hosted(n_vehicles: int, autopilot: str = "sim", optional: tuple[str, ...] = (),
           per_host: int = 1) -> list[tuple[str, tuple[int, ...]]]:
    """(role, vehicle ids) of every service process of a mission when each process of a
    fleet role hosts up to `per_host` vehicles, contiguous ids (0-3, 4-7, ...); the other
    roles as `services` gives them, one id each. per_host 1: `services` itself."""
    if per_host < 1:
        raise ValueError(f"per_host {per_host}: expected at least 1")
    out: list[tuple[str, tuple[int, ...]]] = []
    for name, ident in services(n_vehicles, autopilot, optional):
        if not (role(name).fleet and per_host > 1):
            out.append((name, (ident,)))
        elif ident % per_host == 0:  # the first of its group
            out.append((name, tuple(range(ident, min(ident + per_host, n_vehicles)))))
    return out


def host_name(name: str, ids: tuple[int, ...]) -> str:
    """A process's name when it hosts `ids`: process_name for one, "vehicle-sim-0-15" (its
    ids as --id takes them, `ids_text`) for several."""
    return process_name(name, ids[0]) if len(ids) == 1 else f"{name}-{ids_text(ids)}"


def ids_text(ids: tuple[int, ...]) -> str:
    """Vehicle ids as --id takes them, runs of consecutive ones as ranges: "0-3,7"."""
    runs: list[list[int]] = []
    for i in sorted(ids):
        if runs and i == runs[-1][1] + 1:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    return ",".join(str(a) if a == b else f"{a}-{b}" for a, b in runs)


def parse_ids(text: str) -> tuple[int, ...]:
    """The vehicle ids of an --id: N, A-B (A to B, both in) or A,B,C (each N or A-B),
    ascending; a ValueError saying what is wrong otherwise."""
    ids: list[int] = []
    for part in text.split(","):
        a, dash, b = part.strip().partition("-")
        if not (a.isdigit() and (b.isdigit() or not dash)):
            raise ValueError(f"expected vehicle ids as N, A-B or A,B,C (whole numbers from "
                             f"0), got {text!r}" + (f" ({part!r})" if part != text else ""))
        first, last = int(a), int(b) if dash else int(a)
        if last < first:
            raise ValueError(f"{text!r}: the range {part.strip()} ends before it begins")
        if last - first + len(ids) >= MAX_HOSTED:
            raise ValueError(f"{text!r}: more than {MAX_HOSTED} vehicles for one process")
        ids += range(first, last + 1)
    twice = sorted({i for i in ids if ids.count(i) > 1})
    if twice:
        raise ValueError(f"{text!r}: vehicle {', '.join(map(str, twice))} given twice")
    return tuple(sorted(ids))
