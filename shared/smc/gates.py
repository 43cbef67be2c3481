"""Plausibility gates (DESIGN.md, "Trust"): one per message kind, applied where it enters a
service. Decoding already proved a message well formed (types, ranges, finite); a gate asks
whether it can be true now, for this mission:

- mission time within a window of the receiver's clock: not later than now plus
  [trust] future_tolerance (a peer with a bad clock, or a forged stamp that would latch);
- positions within the vehicle fence plus [trust] plausible_margin, altitudes from the
  ground to the top of the altitude band plus the same margin;
- speeds and yaw rates within the airframe's limits times [trust] speed_factor, rate_factor
  (a yaw rate within the turn-rate limit, or what the acceleration limit gives at the speed);
- a command: issued neither in the future nor older than the vehicle's command timeout,
  samples starting at most a replan period before it was issued, every commanded position
  inside the vehicle fence (the vehicle refuses a command that would leave it).

Each gate returns None when the message passes, or the reason it does not: a short phrase
that the receiver counts per key and logs once (smc.runtime.service.Rejections).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from smc.geofence import ConvexFence
from smc.messages import Look, TargetBeliefs, TrajectoryCommand, TruePose, VehicleState

FUTURE = "stamped in the future"
OUTSIDE = "outside the fence"
TOO_HIGH = "outside the altitude band"
TOO_FAST = "faster than the airframe"
TOO_SHARP = "turning faster than the airframe"
STALE = "too old"
LEAVES_FENCE = "would leave the fence"
SUPERSEDED = "older than the command in effect"  # a reordering network (the vehicle's check)


@dataclass(frozen=True)
class Gates:
    fence: ConvexFence  # the vehicle fence: no vehicle is commanded beyond it
    plausible: ConvexFence  # the fence grown by the plausible margin
    z_range: tuple[float, float]
    speed_max: float  # ground speed
    rate_max: float  # yaw rate of a command
    accel_max: float  # lateral acceleration: a vehicle at speed v turns at most a / v
    future: float  # s
    command_age: float  # s: a command issued longer ago than this is stale
    lead: float  # s: how long before `issued` a command's first sample may start
    detect_margin: float  # how far from its footprint's centre a detection may be reported
    footprint: float  # R: the camera's footprint radius, which no look exceeds
    hover: float  # ground speed below which a track has no direction ([vehicle_sim])

    @classmethod
    def of(cls, mission) -> Gates:
        """The gates of a mission (smc.mission.Mission)."""
        sc = mission.scenario
        trust, vs, sim = sc.trust, sc.vehicles, sc.vehicle_sim
        lim = mission.limits
        radius = lim.turning_radius
        fence = mission.vehicle_fence
        margin = radius if trust.plausible_margin is None else trust.plausible_margin
        band = vs.altitude
        airspeed = max(lim.v_max, sim.speed_max)
        return cls(
            fence=fence, plausible=fence.grown(margin),
            z_range=(-margin, max(band[1], *mission.start_z) + margin),  # the ground too
            speed_max=trust.speed_factor * (airspeed + sim.wind_speed + 4 * sim.gust_sigma),
            rate_max=trust.rate_factor * max(sim.turn_rate_max, lim.w_max, -lim.w_min),
            accel_max=trust.rate_factor * max(sim.accel_max, lim.v_max * lim.w_max),
            future=trust.future_tolerance, command_age=sim.command_timeout,
            lead=mission.replan_period,
            detect_margin=sc.sensor.radius + 4 * sc.sensor.position_noise,
            footprint=sc.sensor.radius,
            hover=sim.hover_speed)

    # -- one gate per message kind -------------------------------------------------------
    def state(self, st: VehicleState | TruePose, now: float) -> str | None:
        """A vehicle's state estimate or true pose."""
        if st.t > now + self.future:
            return FUTURE
        if not self.plausible.contains_point(st.x, st.y):
            return OUTSIDE
        if not self.z_range[0] <= st.z <= self.z_range[1]:
            return TOO_HIGH
        if st.speed > self.speed_max:
            return TOO_FAST
        if abs(st.turn_rate) > max(self.rate_max, self.accel_max / max(st.speed, self.hover)):
            return TOO_SHARP
        return None

    def command(self, cmd: TrajectoryCommand, now: float) -> str | None:
        """A trajectory command, as the vehicle receives it."""
        if cmd.issued > now + self.future or cmd.t[0] > now + self.future + self.lead:
            return FUTURE
        if cmd.issued < now - self.command_age or cmd.t[-1] < now:
            return STALE
        if cmd.t[0] < cmd.issued - self.lead:
            return STALE
        if not self.z_range[0] <= cmd.z <= self.z_range[1]:
            return TOO_HIGH
        if max(cmd.speed) > self.speed_max:
            return TOO_FAST
        if max(map(abs, cmd.turn_rate)) > self.rate_max:
            return TOO_SHARP
        if not np.all(self.fence.contains(cmd.x, cmd.y)):
            return LEAVES_FENCE
        return None

    def report(self, r, now: float) -> str | None:
        """An autopilot's report (messages.AutopilotReport): when it was made."""
        return FUTURE if r.t > now + self.future else None

    def look(self, look: Look, now: float) -> str | None:
        """A camera look: where and when it was taken, and its detections."""
        if look.t > now + self.future:
            return FUTURE
        if not self.plausible.contains_point(look.x, look.y):
            return OUTSIDE
        if look.radius > self.footprint * (1 + 1e-9):
            return "footprint larger than the camera's"
        if look.detections:
            x = [d.x for d in look.detections]
            y = [d.y for d in look.detections]
            if np.any(np.hypot(np.subtract(x, look.x), np.subtract(y, look.y))
                      > look.radius + self.detect_margin):
                return "detection outside the view"
        return None

    def beliefs(self, b: TargetBeliefs, now: float) -> str | None:
        """Fusion's target beliefs: stamped no later than now, estimates where a vehicle
        could have seen them (a covariance that is not one costs the coordinator that track
        alone: it checks each when it adapts the prior)."""
        if b.t > now + self.future:
            return FUTURE
        if b.tracks and not np.all(self.plausible.grown(self.detect_margin).contains(
                [tr.x for tr in b.tracks], [tr.y for tr in b.tracks])):
            return OUTSIDE
        return None
