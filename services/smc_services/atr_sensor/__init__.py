"""atr-sensor: the downward camera of one vehicle, looking at a fixed rate.

    subscribes  smc/<m>/sim/vehicle/<id>/truth   TruePose (where the camera really is)
    publishes   smc/<m>/sensor/<id>/look         Look: footprint (circle of radius R) and its
                                                 detections, also when there are none
    parameters  [sensor] radius, look_rate

The ATR error model and the ground-truth targets come with adaptive search (sec. II.C).
"""

from __future__ import annotations

from smc.messages import Look, TruePose
from smc.runtime.service import Context, Service


class AtrSensor(Service):
    role = "atr-sensor"

    def __init__(self, ctx: Context):
        super().__init__(ctx)
        self.spec = ctx.mission.scenario.sensor
        self.pose: TruePose | None = None
        self.seq = 0
        ctx.bus.subscribe(ctx.keys.truth(ctx.ident), TruePose, self.on_pose)

    def start(self) -> None:
        self.ctx.clock.every(1.0 / self.spec.look_rate, self.look)

    def on_pose(self, key: str, pose: TruePose) -> None:
        if pose.vehicle == self.ctx.ident:
            self.pose = pose

    def look(self) -> None:
        p = self.pose
        if p is None or p.z <= 0.0:  # no pose yet, or on the ground
            return
        self.ctx.bus.publish(self.ctx.keys.look(self.ctx.ident), Look(
            vehicle=self.ctx.ident, seq=self.seq, t=self.ctx.clock.now(), x=p.x, y=p.y,
            radius=self.spec.radius, detections=[]))
        self.seq += 1
