"""What a recorder records, in one place: every key of the mission (the ground station's
recorder), or one vehicle's (option `vehicle`, `--vehicle I`: the recorder on board vehicle
I's host, whose log keeps what that host said and heard while its datalink was down).

A vehicle's keys: its state, true pose, command, autopilot telemetry and looks, the Health
and liveliness of its services (the per-vehicle roles) and of the recorder itself, and the
mission's start and stop. The recorder subscribes to these alone, so its host's router is
sent nothing else over the datalink.

The recorder on board vehicle I runs as id I + 1 (ON_BOARD_OFFSET): its liveliness token and
Health (smc/<m>/alive/recorder/<id>, smc/<m>/health/recorder/<id>) are apart from the
ground recorder's (id 0) and from each other's.
"""

from __future__ import annotations

from dataclasses import dataclass

from smc.runtime import roles
from smc.runtime.bus import Keys

ON_BOARD_OFFSET = 1  # the recorder on board vehicle I has id I + 1 (0: the ground's)


@dataclass(frozen=True)
class Recorded:
    """The key expressions a recorder subscribes to (`messages`) and whose liveliness it
    watches (`alive`), and the vehicle it records (None: every one)."""

    messages: tuple[str, ...]
    alive: tuple[str, ...]
    vehicle: int | None = None

    def vehicles(self, n_vehicles: int) -> set[int]:
        """The vehicles whose landings end its recording of the mission."""
        return set(range(n_vehicles)) if self.vehicle is None else {self.vehicle}


def recorded(keys: Keys, vehicle: int | None = None, ident: int = 0) -> Recorded:
    """What the recorder of id `ident` records: the whole mission, or with `vehicle` that
    vehicle's keys alone (then `ident` must be vehicle + ON_BOARD_OFFSET; ValueError
    otherwise, naming both)."""
    if vehicle is None:
        return Recorded((keys.everything(),), (keys.alive_all(),))
    if vehicle < 0:
        raise ValueError(f"--vehicle {vehicle}: expected a vehicle id >= 0")
    if ident != vehicle + ON_BOARD_OFFSET:
        raise ValueError(f"the recorder of vehicle {vehicle} runs as --id "
                         f"{vehicle + ON_BOARD_OFFSET} (0 is the ground's), got --id {ident}")
    on_board = [r.name for r in roles.ROLES if r.per_vehicle]
    messages = (keys.state(vehicle), keys.truth(vehicle), keys.command(vehicle),
                keys.autopilot(vehicle), keys.look(vehicle),
                *(keys.health(r, vehicle) for r in on_board), keys.health("recorder", ident),
                keys.start(), keys.stop())
    alive = (*(keys.alive(r, vehicle) for r in on_board), keys.alive("recorder", ident))
    return Recorded(messages, alive, vehicle)
