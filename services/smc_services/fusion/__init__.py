"""fusion: turns every vehicle's looks into target beliefs (sec. II.C).

    subscribes  smc/<m>/sensor/*/look     Look
    publishes   smc/<m>/fusion/targets    TargetBeliefs, at start and whenever they change

Detection (SPRT), location (RLS) and class (Bayes) come with adaptive search; this is the
process, its subscriptions and its output, counting the looks it receives.
"""

from __future__ import annotations

from smc.messages import Look, TargetBeliefs
from smc.runtime.service import Context, Service


class Fusion(Service):
    role = "fusion"

    def __init__(self, ctx: Context):
        super().__init__(ctx)
        self.looks = 0
        self.seq = 0
        self.tracks: list = []
        ctx.bus.subscribe(ctx.keys.look(), Look, self.on_look)

    def start(self) -> None:
        self.publish()

    def on_look(self, key: str, look: Look) -> None:
        self.looks += 1

    def publish(self) -> None:
        self.ctx.bus.publish(self.ctx.keys.targets(), TargetBeliefs(
            seq=self.seq, t=self.ctx.clock.now(), tracks=list(self.tracks)))
        self.seq += 1
