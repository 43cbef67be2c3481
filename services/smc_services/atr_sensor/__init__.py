"""atr-sensor: the downward camera of one vehicle, looking at a fixed rate.

    subscribes  smc/<m>/sim/vehicle/<id>/truth   TruePose (where the camera really is; the
                                                 newest of each, when it looks: Bus.newest)
                smc/<m>/vehicle/<id>/state       VehicleState: where it is believed to be,
                                                 when there is no simulator's truth (a
                                                 real autopilot flies the vehicle)
    publishes   smc/<m>/sensor/<id>/look         Look: footprint (circle of radius R) and its
                                                 detections, also when there are none;
                                                 each again with the next `repeats` looks;
                                                 the last LOOK_HISTORY s of them kept for
                                                 fusion to recover after a partition
    parameters  [sensor] radius, look_rate, p_detect (and zones), position_noise,
                p_class_correct, false_alarm_rate, repeats; [targets] the ground truth

The ground truth lives only here (and in the scenario): a target in the footprint is
detected with p_d of its terrain, measured with noise Q_s, classified right with
p_class_correct; false alarms come at a Poisson rate per look (sec. IV, ATR abstraction).

Restarts: nothing to restore but the look counter (seq) and the random draws: with a state
folder a restarted sensor goes on from the last seq and seeds its generator with its
restart count, so it does not repeat the looks it already made.
"""

from __future__ import annotations

import math
from collections import deque

from smc.messages import Detection, Look, TruePose, VehicleState
from smc.runtime import roles
from smc.runtime.service import Context, Service
from smc.targets import detection_probability, ground_truth, look_detections

LOOK_HISTORY = 120.0  # s of mission time: the looks (copies too) kept for a recovering
# fusion, replayed once a vehicle's datalink returns (smc.runtime.bus: declare_publisher)


class AtrSensor(Service):
    role = "atr-sensor"

    def __init__(self, ctx: Context):
        super().__init__(ctx)
        m = ctx.mission
        self.spec = m.scenario.sensor
        self.radius = self.spec.radius
        self.targets = ground_truth(m.scenario, m.region, m.seed)
        self.p_d = detection_probability(self.spec)
        self.rng = ctx.rng(self.role)
        self.pose: TruePose | None = None
        self.estimate: VehicleState | None = None
        self.stale = max(0.5, 3.0 / m.scenario.vehicle_sim.state_rate)  # s without a pose
        self.seq = 0
        self.recent: deque[Look] = deque(maxlen=self.spec.repeats)  # sent again next look
        for key in roles.role(self.role).kept(ctx.keys, ctx.ident):  # its look key
            ctx.bus.declare_publisher(key, history=math.ceil(
                LOOK_HISTORY * self.spec.look_rate) * (self.spec.repeats + 1))
        # the newest pose, fetched when it looks: of the states sent between two looks
        # (500 at x50) only the last matters
        self._fetch = [ctx.bus.newest(key, kind, self.gated(ctx.gates.state, handler))
                       for key, kind, handler in (
                           (ctx.keys.truth(ctx.ident), TruePose, self.on_pose),
                           (ctx.keys.state(ctx.ident), VehicleState, self.on_estimate))]

    def start(self) -> None:
        r = self.ctx.restore()
        if r is not None and isinstance(r.data.get("seq"), int):
            self.seq = r.data["seq"] + 1  # one skipped: a look after the checkpoint is not
            self.rng = self.ctx.rng(self.role)  # reused; draws seeded with the restart count
            self.ctx.log.info("sensor %d: restart %d, looks go on from seq %d",
                              self.ctx.ident, r.restarts + 1, self.seq)
        self.ctx.clock.every(1.0 / self.spec.look_rate, self.look)

    def on_pose(self, key: str, pose: TruePose) -> None:
        if pose.vehicle == self.ctx.ident and (self.pose is None or pose.t >= self.pose.t):
            self.pose = pose

    def on_estimate(self, key: str, s: VehicleState) -> None:
        if s.vehicle == self.ctx.ident and (self.estimate is None or s.t >= self.estimate.t):
            self.estimate = s

    def look(self) -> None:
        self.report_health()
        for fetch in self._fetch:
            fetch()
        now = self.ctx.clock.now()
        fresh = [p for p in (self.pose, self.estimate)  # the truth first, if there is one
                 if p is not None and now - p.t <= self.stale]
        if not fresh:  # no pose yet, or the vehicle is gone: nothing to see
            return
        p = fresh[0]
        if p.z <= 0.0:  # on the ground
            return
        found = look_detections(self.rng, p.x, p.y, self.radius * self.spec.actual_radius_fraction,
                                self.targets, self.p_d, self.spec)
        look = Look(
            vehicle=self.ctx.ident, seq=self.seq, t=self.ctx.clock.now(), x=p.x, y=p.y,
            radius=self.radius,  # what the system believes; the truth may be smaller
            detections=[Detection(x=x, y=y, adversarial=a) for x, y, a in found])
        key = self.ctx.keys.look(self.ctx.ident)
        for old in self.recent:  # the last looks again, oldest first, then the new one
            self.ctx.bus.publish(key, old)
        self.ctx.bus.publish(key, look)
        if self.recent.maxlen:
            self.recent.append(look)
        self.seq += 1
        self.ctx.checkpoint({"seq": self.seq})
