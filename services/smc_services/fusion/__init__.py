"""fusion: turns every vehicle's looks into target beliefs (sec. II.C).

    subscribes  smc/<m>/sensor/*/look     Look (empty looks too: absence is evidence)
    publishes   smc/<m>/fusion/targets    TargetBeliefs, at start and whenever they change
    parameters  [fusion] P_dreq (split over max_tracks), alpha, gate, thresholds of eq. 30;
                [sensor] p_detect (and zones), position_noise, p_class_correct,
                false_alarm_rate: the sensor model fusion assumes

Per track: association by Mahalanobis gating, location by RLS (filterpy), detection by
SPRT over every covering look, class by Bayes, and the weight of eq. 30.
"""

from __future__ import annotations

import numpy as np

from smc import sprt
from smc.belief import Tracker, TrackerConfig, WeightThresholds
from smc.messages import Look, TargetBelief, TargetBeliefs
from smc.runtime.service import Context, Service
from smc.targets import detection_probability


def tracker_for(scenario) -> Tracker:
    """The tracker a scenario's sensor model and requirements call for."""
    s, f = scenario.sensor, scenario.fusion
    beta = sprt.per_track_beta(f.p_missed_detection, f.max_tracks)
    ln_a, ln_b = sprt.thresholds(f.p_false_alarm, beta)
    return Tracker(TrackerConfig(
        R=np.eye(2) * s.position_noise**2, p_d=detection_probability(s),
        p_fa=sprt.false_alarm_probability(s.false_alarm_rate), radius=s.radius, ln_a=ln_a,
        ln_b=ln_b, gate=f.gate, p_class_correct=s.p_class_correct, max_tracks=f.max_tracks,
        thresholds=WeightThresholds(f.trace_threshold, f.class_entropy_threshold)))


class Fusion(Service):
    role = "fusion"

    def __init__(self, ctx: Context):
        super().__init__(ctx)
        self.tracker = tracker_for(ctx.mission.scenario)
        self.looks = 0
        self.seq = 0
        ctx.bus.subscribe(ctx.keys.look(), Look, self.on_look)

    def start(self) -> None:
        self.publish()

    def on_look(self, key: str, look: Look) -> None:
        self.looks += 1
        dets = [(d.x, d.y, d.adversarial) for d in look.detections]
        if self.tracker.process_look(look.x, look.y, look.radius, dets):
            self.publish()

    def publish(self) -> None:
        tracks = [TargetBelief(
            track=t.ident, x=float(t.x[0]), y=float(t.x[1]),
            cov=(float(t.P[0, 0]), float(t.P[0, 1]), float(t.P[1, 1])),
            p_detect=float(t.p_detect), p_adversarial=float(t.p_adversarial),
            status=t.status, weight=float(t.weight)) for t in self.tracker.tracks]
        self.ctx.bus.publish(self.ctx.keys.targets(), TargetBeliefs(
            seq=self.seq, t=self.ctx.clock.now(), tracks=tracks))
        self.seq += 1
