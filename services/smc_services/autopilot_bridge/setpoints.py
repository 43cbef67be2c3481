"""The setpoints the bridge streams: a TrajectoryCommand (eq. 33) sampled at a time, in
the autopilot's local NED frame (SET_POSITION_TARGET_LOCAL_NED, MAV_FRAME_LOCAL_NED).

Position, with velocity and acceleration as feed-forward (PX4's offboard mode takes
position + velocity + acceleration, the latter two added to its position controller's
output), yaw and yaw rate are sent: the acceleration is the trajectory's own, dv/dt along
the track and v omega across it. A hold setpoint is a position and a yaw only: the
autopilot stops there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from smc.frames import Geodetic, MissionFrame

# POSITION_TARGET_TYPEMASK bits (MAVLink common.xml)
IGNORE_VX, IGNORE_VY, IGNORE_VZ = 8, 16, 32
IGNORE_AZ = 256
IGNORE_ACCEL = 64 | 128 | IGNORE_AZ
IGNORE_YAW_RATE = 2048
TRACK_MASK = IGNORE_AZ  # position, velocity, horizontal acceleration, yaw, yaw rate
HOLD_MASK = IGNORE_VX | IGNORE_VY | IGNORE_VZ | IGNORE_ACCEL | IGNORE_YAW_RATE


@dataclass(frozen=True)
class Setpoint:
    """One SET_POSITION_TARGET_LOCAL_NED's fields (metres, m/s, rad, rad/s)."""

    type_mask: int
    north: float
    east: float
    down: float
    vn: float = 0.0
    ve: float = 0.0
    vd: float = 0.0
    an: float = 0.0
    ae: float = 0.0
    yaw: float = 0.0
    yaw_rate: float = 0.0


def sample(cmd, t: float) -> tuple[float, ...] | None:
    """(x, y, heading, speed, turn_rate, dv/dt) of the commanded trajectory at mission time
    t, or None outside [t0, t_end]. Heading is interpolated on the circle."""
    ts = cmd.t
    if not ts[0] <= t <= ts[-1]:
        return None
    h = np.unwrap(np.asarray(cmd.heading, float))
    dv = np.gradient(np.asarray(cmd.speed, float), ts)
    return (float(np.interp(t, ts, cmd.x)), float(np.interp(t, ts, cmd.y)),
            float(np.interp(t, ts, h)), float(np.interp(t, ts, cmd.speed)),
            float(np.interp(t, ts, cmd.turn_rate)), float(np.interp(t, ts, dv)))


def track(frame: MissionFrame, about: Geodetic, x: float, y: float, z: float,
          heading: float, speed: float, turn_rate: float, dv: float = 0.0) -> Setpoint:
    """A tracking setpoint from a mission-frame sample (z: the altitude layer, up)."""
    n, e, d = frame.to_ned(x, y, z, about)
    c, s = np.cos(heading), np.sin(heading)
    ve, vn, _ = frame.velocity_to_enu(speed * c, speed * s)
    # the feed-forward acceleration: dv/dt along the track, v omega across it
    ae, an, _ = frame.velocity_to_enu(dv * c - speed * turn_rate * s,
                                      dv * s + speed * turn_rate * c)
    return Setpoint(TRACK_MASK, float(n), float(e), float(d), float(vn), float(ve), 0.0,
                    float(an), float(ae), float(frame.yaw_of(heading)),
                    -float(turn_rate))  # CCW -> clockwise


def hold(frame: MissionFrame, about: Geodetic, x: float, y: float, z: float,
         heading: float) -> Setpoint:
    """Stop at (x, y, z) facing `heading`."""
    n, e, d = frame.to_ned(x, y, z, about)
    return Setpoint(HOLD_MASK, float(n), float(e), float(d), yaw=float(frame.yaw_of(heading)))
