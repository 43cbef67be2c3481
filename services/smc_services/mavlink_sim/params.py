"""The few PX4 parameters the simulator honours, under PX4's names and in its units, answered
by the MAVLink parameter protocol (PARAM_REQUEST_LIST / _READ, PARAM_SET -> PARAM_VALUE).
INT32 values travel byte-wise in the float field, as PX4 sends them
(MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE); a set out of range or of another type is
refused by answering the value unchanged."""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from smc_services.mavlink_sim.link import mavlink

REAL32, INT32 = mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_INT32


@dataclass(frozen=True)
class Param:
    name: str
    default: float
    lo: float
    hi: float
    integer: bool
    doc: str


def table(cruise: float, speed_max: float, return_alt: float) -> tuple[Param, ...]:
    """The parameters, PX4's defaults but for the vehicle's own speeds and return altitude
    (m/s, m): its cruise speed (the scenario's v_max), its airspeed limit, its layer."""
    return (
        Param("COM_OF_LOSS_T", 1.0, 0.0, 60.0, False,
              "s without offboard setpoints before the failsafe (COM_OBL_RC_ACT)"),
        Param("COM_OBL_RC_ACT", 0, 0, 5, True,
              "offboard-loss failsafe: 0 Position, 1 Altitude, 2 Manual (no RC here: "
              "Hold), 3 Return, 4 Land, 5 Hold"),
        Param("COM_DISARM_LAND", 2.0, -1.0, 20.0, False,
              "s on the ground after landing before disarming (<= 0: never)"),
        Param("COM_DISARM_PRFLT", 10.0, -1.0, 20.0, False,
              "s armed on the ground without taking off before disarming (<= 0: never)"),
        Param("MIS_TAKEOFF_ALT", 2.5, 0.0, 1000.0, False,
              "m above home that MAV_CMD_NAV_TAKEOFF climbs to (without an altitude)"),
        Param("RTL_RETURN_ALT", round(return_alt, 3), 0.0, 1000.0, False,
              "m above home at which Return flies back (climbing to it first)"),
        Param("MPC_XY_CRUISE", round(cruise, 3), 0.1, 50.0, False,
              "m/s in Hold, Return and Land"),
        Param("MPC_XY_VEL_MAX", round(speed_max, 3), 0.1, 50.0, False,
              "m/s at most towards an offboard position setpoint"),
        Param("MPC_LAND_SPEED", 0.7, 0.1, 5.0, False, "m/s of descent when landing"),
    )


class Params:
    """The current values, by name."""

    def __init__(self, params: tuple[Param, ...]):
        self.params = params
        self.index = {p.name: i for i, p in enumerate(params)}
        self.values = {p.name: float(p.default) for p in params}

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def find(self, name: str, index: int) -> Param | None:
        """The parameter by name, or by index when the index is not -1."""
        if index >= 0:
            return self.params[index] if index < len(self.params) else None
        i = self.index.get(name)
        return None if i is None else self.params[i]

    def set(self, p: Param, value: float, kind: int) -> str | None:
        """Sets p from a PARAM_SET's value and type; None, or why it is refused."""
        if kind == INT32 and p.integer:
            v = float(struct.unpack("<i", struct.pack("<f", value))[0])
        elif kind == REAL32:
            v = float(value)
        else:
            return f"type {kind}: expected {'INT32' if p.integer else 'REAL32'}"
        if not math.isfinite(v) or not p.lo <= v <= p.hi or (p.integer and v != int(v)):
            return f"{v:g}: expected {'a whole number ' if p.integer else ''}in " \
                   f"[{p.lo:g}, {p.hi:g}]"
        self.values[p.name] = v
        return None

    def value_fields(self, p: Param) -> tuple:
        """PARAM_VALUE's (param_id, param_value, param_type, param_count, param_index)."""
        v = self.values[p.name]
        if p.integer:
            wire, kind = struct.unpack("<f", struct.pack("<i", int(v)))[0], INT32
        else:
            wire, kind = v, REAL32
        return (p.name.encode(), wire, kind, len(self.params), self.index[p.name])
