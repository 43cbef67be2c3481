"""Offboard setpoints: the gate and reading of SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED,
metres about the EKF origin) by its type_mask, and the stream's proof of life PX4 asks for
(offboard is entered only once setpoints have come at more than 2 Hz for more than 1 s).

type_mask bits set mean *ignore*: 0-2 position x, y, z; 3-5 velocity; 6-8 acceleration; 9
acceleration as force (unsupported, as in PX4); 10 yaw; 11 yaw rate. North and east go
together: a mask ignoring one but not the other is refused. A setpoint must say something
of the horizontal (position, velocity or acceleration); one silent on the vertical holds
the altitude. Ignored fields may be anything (NaN included); used ones must be finite and
plausible (positions within 100 km, speeds within 100 m/s)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from smc_services.mavlink_sim.link import mavlink

STREAM_RATE = 2.0  # Hz: setpoints further apart than 1/STREAM_RATE break the stream
STREAM_FOR = 1.0  # s of unbroken stream before OFFBOARD may be entered
REACH, SPEED, ACCEL, DEPTH = 1e5, 100.0, 100.0, 1e4  # plausibility bounds (m, m/s, m/s^2)
FORCE = 1 << 9
YAW, YAW_RATE = 1 << 10, 1 << 11


@dataclass(frozen=True)
class Setpoint:
    """What one setpoint asks, NED metres (and m/s, m/s^2, rad, rad/s) about the EKF origin;
    None where the mask ignores it."""

    position: tuple[float, float] | None = None  # north, east
    down: float | None = None
    velocity: tuple[float, float] | None = None
    vd: float | None = None
    accel: tuple[float, float] | None = None
    yaw: float | None = None
    yaw_rate: float | None = None


def parse(msg, sysid: int) -> Setpoint | str:
    """The setpoint a SET_POSITION_TARGET_LOCAL_NED asks for, or why it is refused."""
    if msg.target_system != sysid or msg.target_component not in (0, 1):
        return f"for system {msg.target_system} component {msg.target_component}"
    if msg.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
        return f"coordinate_frame {msg.coordinate_frame}: only MAV_FRAME_LOCAL_NED (1)"
    mask = msg.type_mask
    if mask & FORCE:
        return "type_mask asks for a force setpoint (bit 9): unsupported"
    try:
        position = _pair(mask, 0, msg.x, msg.y, REACH, "position")
        velocity = _pair(mask, 3, msg.vx, msg.vy, SPEED, "velocity")
        accel = _pair(mask, 6, msg.afx, msg.afy, ACCEL, "acceleration")
        down = _one(mask, 2, msg.z, DEPTH, "z")
        vd = _one(mask, 5, msg.vz, SPEED, "vz")
        yaw = _one(mask, 10, msg.yaw, 4 * math.pi, "yaw")
        yaw_rate = _one(mask, 11, msg.yaw_rate, 10.0, "yaw_rate")
    except ValueError as e:
        return str(e)
    if position is None and velocity is None:
        return (f"type_mask {mask:#06x}: neither a position nor a velocity north and east "
                f"(acceleration alone is unsupported)")
    return Setpoint(position, down, velocity, vd, accel, yaw, yaw_rate)


def _one(mask: int, bit: int, value: float, bound: float, name: str) -> float | None:
    if mask & (1 << bit):
        return None
    if not (math.isfinite(value) and abs(value) <= bound):
        raise ValueError(f"{name} = {value}: expected a finite value within {bound:g}")
    return float(value)


def _pair(mask: int, bit: int, a: float, b: float, bound: float, name: str):
    ignored = (bool(mask & (1 << bit)), bool(mask & (2 << bit)))
    if ignored[0] != ignored[1]:
        raise ValueError(f"type_mask {mask:#06x}: {name} north and east ignored apart")
    if ignored[0]:
        return None
    return (_one(0, 0, a, bound, f"{name} north"), _one(0, 0, b, bound, f"{name} east"))


class Stream:
    """When the setpoint stream began and was last heard (the simulator's seconds)."""

    def __init__(self):
        self.since: float | None = None
        self.last: float | None = None

    def heard(self, t: float) -> None:
        if self.last is None or t - self.last > 1.0 / STREAM_RATE:
            self.since = t  # a new stream: the old one broke
        self.last = t

    def alive_for(self, t: float) -> float:
        """How long the stream has come at more than STREAM_RATE, up to t (0: broken)."""
        if self.last is None or t - self.last > 1.0 / STREAM_RATE:
            return 0.0
        return t - self.since

    def silent_for(self, t: float) -> float:
        return math.inf if self.last is None else t - self.last
