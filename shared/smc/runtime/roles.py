"""Every role of a mission in one table: which processes a mission of N vehicles has, their
names, the module each runs, and the keys each may publish on.

The launcher (what to start and stop), the secure profile (a user and an access-control
rule per process), the in-process simulation (what to build, in this order) and the
command line (`smc service NAME`) all read this table; nothing else lists roles.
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
         lambda k, i: [k.state(i), k.truth(i), k.health("vehicle-sim", i)], "sim"),
    Role("autopilot-bridge", True, "smc_services.autopilot_bridge",
         lambda k, i: [k.state(i), k.autopilot(i), k.health("autopilot-bridge", i)],
         "mavlink"),
    Role("atr-sensor", True, "smc_services.atr_sensor",
         lambda k, i: [k.look(i), k.health("atr-sensor", i)], kept=lambda k, i: [k.look(i)]),
    Role("viewer", False, "smc_services.viewer", lambda k, i: [k.health("viewer", i)],
         optional=True, nice=10),
)
BY_NAME: dict[str, Role] = {r.name: r for r in ROLES}
SERVICES: tuple[str, ...] = tuple(r.name for r in ROLES if r.module is not None)
OPTIONAL: tuple[str, ...] = tuple(r.name for r in ROLES if r.optional)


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
