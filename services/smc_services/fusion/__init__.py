"""fusion: turns every vehicle's looks into target beliefs (sec. II.C).

    subscribes  smc/<m>/sensor/*/look     Look (empty looks too: absence is evidence)
    publishes   smc/<m>/fusion/targets    TargetBeliefs, at start and whenever they change
                                          (the last again, same seq, after 2 s unchanged)
    parameters  [fusion] P_dreq (split over max_tracks), alpha, gate, thresholds of eq. 30;
                [sensor] p_detect (and zones), position_noise, p_class_correct,
                false_alarm_rate: the sensor model fusion assumes

Per look: its detections assigned to the tracks at once (GNN); per track: location by RLS
(filterpy) and the footprints that saw it, detection by SPRT over every covering look,
class by Bayes, the weight of eq. 30; two tracks of one target merged (smc.belief). The
status published is the one shown (Tracker.shown): a confirmed track beside a surer one,
until the looks say they are two targets, is published tentative.

Late looks: over Zenoh fusion subscribes with recovery, so the looks a vehicle made while
its datalink was down come once it is back, replayed from its host (the sensor keeps
LOOK_HISTORY of them), older than looks fused since. Each look is fused once (FusedSeqs,
per sensor), in whatever order it comes: nothing here depends on a look's time (the
targets stand still), RLS with no process noise is least squares over every detection
(the order changes only rounding), and an SPRT statistic is a sum. What order does change
is what a look is compared with: it is associated and weighed against the tracks as they
are when it comes, not as they were when it was taken (better estimates, if anything).

Restarts: with a state folder the tracks (estimates, covariances, SPRT statistics, class
posteriors, ids) are checkpointed with every TargetBeliefs published, just before it, so
a restarted fusion publishes the tracks the dead one last told, with a higher seq. Looks
that arrive while it is down are lost (their evidence is missing from the SPRT).
"""

from __future__ import annotations

import math

import numpy as np

from smc import sprt
from smc.belief import Tracker, TrackerConfig, WeightThresholds
from smc.messages import Look, TargetBelief, TargetBeliefs
from smc.runtime.service import Context, Service
from smc.targets import detection_probability
from smc_services.atr_sensor import LOOK_HISTORY
from smc_services.fusion.fused_seqs import FusedSeqs


def tracker_for(scenario) -> Tracker:
    """The tracker a scenario's sensor model and requirements call for."""
    s, f = scenario.sensor, scenario.fusion
    beta = sprt.per_track_beta(f.p_missed_detection, f.max_tracks)
    ln_a, ln_b = sprt.thresholds(f.p_false_alarm, beta)
    return Tracker(TrackerConfig(
        R=np.eye(2) * s.position_noise**2, p_d=detection_probability(s),
        p_fa=sprt.false_alarm_probability(s.false_alarm_rate), radius=s.radius, ln_a=ln_a,
        ln_b=ln_b, gate=f.gate, p_class_correct=s.p_class_correct, max_tracks=f.max_tracks,
        thresholds=WeightThresholds(f.trace_threshold, f.class_entropy_threshold),
        merge_gate=f.gate))


REPEAT_PERIOD = 2.0  # s without a change after which the last beliefs are sent again


class Fusion(Service):
    role = "fusion"

    def __init__(self, ctx: Context):
        super().__init__(ctx)
        self.tracker = tracker_for(ctx.mission.scenario)
        self.looks = 0
        self.seq = 0
        self._started = False
        self._last: TargetBeliefs | None = None
        # the seqs of each sensor's looks fused: a look comes more than once (repeats),
        # and late (replayed after a partition), as far back as the sensor keeps them
        self.seen: dict[int, FusedSeqs] = {}
        sensor = ctx.mission.scenario.sensor
        self._span = math.ceil(LOOK_HISTORY * sensor.look_rate) + sensor.repeats + 8
        self.duplicates = 0
        self.late = 0  # looks fused after a newer one of their sensor (replayed, reordered)
        ctx.bus.subscribe(ctx.keys.look(), Look, self.gated(ctx.gates.look, self.on_look),
                          recover=True)

    def start(self) -> None:
        self._restore()
        self._started = True
        self.publish()
        # the last beliefs again, unchanged (same seq), if nothing newer went out: a lost
        # message would otherwise leave the coordinator on old beliefs until the next change
        self.ctx.clock.every(REPEAT_PERIOD, self._repeat)

    def _repeat(self) -> None:
        self.report_health()
        if self._last is not None and self.ctx.clock.now() - self._last.t >= REPEAT_PERIOD:
            self.ctx.bus.publish(self.ctx.keys.targets(), self._last)

    def _restore(self) -> None:
        r = self.ctx.restore()
        if r is None:
            return
        try:
            self.tracker.load_state_dict(r.data["tracker"])
            seq, looks = int(r.data["seq"]), int(r.data["looks"])
            seen = {int(i): FusedSeqs.from_state(self._span, d)
                    for i, d in r.data.get("seen", {}).items()}
        except (KeyError, TypeError, ValueError) as e:
            self.ctx.log.warning("checkpoint unusable (%s): clean start", e)
            return
        self.seq, self.looks = seq + 1, looks  # above whatever the dead one published
        self.seen = seen  # the looks it had fused are not fused again
        self.ctx.log.info("restored %d track(s) from the checkpoint of t=%.3f (restart %d); "
                          "beliefs go on from seq %d", len(self.tracker.tracks), r.t,
                          r.restarts + 1, self.seq)

    def on_look(self, key: str, look: Look) -> None:
        if not self._started:  # a restarted fusion hears looks before its clock runs
            return
        seen = self.seen.get(look.vehicle)
        if seen is None:
            seen = self.seen[look.vehicle] = FusedSeqs(self._span)
        late = look.seq < seen.newest
        if not seen.add(look.seq):
            self.duplicates += 1  # a copy of a look already fused (or one given up)
            return
        self.late += late
        self.looks += 1
        dets = [(d.x, d.y, d.adversarial) for d in look.detections]
        if self.tracker.process_look(look.x, look.y, look.radius, dets,
                                     (look.vehicle, look.seq)):
            self.publish()

    def stop(self) -> None:
        self.ctx.log.info("fused %d looks (%d late: after a newer one of their sensor); "
                          "%d copies not fused again", self.looks, self.late, self.duplicates)

    def publish(self) -> None:
        shown = self.tracker.shown()
        tracks = [TargetBelief(
            track=t.ident, x=float(t.x[0]), y=float(t.x[1]),
            cov=(float(t.P[0, 0]), float(t.P[0, 1]), float(t.P[1, 1])),
            p_detect=float(t.p_detect), p_adversarial=float(t.p_adversarial),
            status=shown[t.ident], weight=float(t.weight)) for t in self.tracker.tracks]
        if self.ctx.state is not None:
            self.ctx.checkpoint({"seq": self.seq, "looks": self.looks,
                                 "tracker": self.tracker.state_dict(),
                                 "seen": {i: q.state() for i, q in self.seen.items()}})
        self._last = TargetBeliefs(seq=self.seq, t=self.ctx.clock.now(), tracks=tracks)
        self.ctx.bus.publish(self.ctx.keys.targets(), self._last)
        self.seq += 1
