"""Scoring a search mission against its ground truth (the evaluation's definitions).

A true target is *found* once a confirmed track lies within the footprint radius R of it
and its class is decided the right way (p_adversarial >= 0.95 for an adversarial target,
<= 0.05 for another). A *false confirmation* is a track ever confirmed that ends farther
than 2R from every true target: with the paper's measurement noise (25 ft = R), a track
between R and 2R of a target is that target seen badly (a *mislocated* track, counted
apart), not a target that is not there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from smc.messages import TargetBeliefs
from smc.targets import Target

CLASS_DECIDED = 0.95


@dataclass
class Score:
    time_all_confirmed: float | None  # first time every target was found, None if never
    found: int  # targets found by the end
    targets: int
    false_confirmations: int
    tracks: int
    mislocated: int = 0  # confirmed tracks between R and 2R of the nearest target

    @property
    def found_all(self) -> bool:
        return self.time_all_confirmed is not None


def _found(b, t: Target, radius: float) -> bool:
    if b.status != "confirmed" or math.hypot(b.x - t.x, b.y - t.y) > radius:
        return False
    return b.p_adversarial >= CLASS_DECIDED if t.adversarial else \
        b.p_adversarial <= 1 - CLASS_DECIDED


def score(beliefs: list[TargetBeliefs], truth: list[Target], radius: float) -> Score:
    """Score a mission from its sequence of TargetBeliefs."""
    t_all = None
    for msg in beliefs:
        if all(any(_found(b, t, radius) for b in msg.tracks) for t in truth):
            t_all = msg.t
            break
    final = beliefs[-1].tracks if beliefs else []
    found = sum(any(_found(b, t, radius) for b in final) for t in truth)
    ever = set()
    for msg in beliefs:
        ever |= {b.track for b in msg.tracks if b.status == "confirmed"}
    last = {b.track: b for b in final}
    nearest = {k: min((math.hypot(last[k].x - t.x, last[k].y - t.y) for t in truth),
                      default=math.inf) for k in ever}
    false = sum(1 for d in nearest.values() if d > 2 * radius)
    mislocated = sum(1 for d in nearest.values() if radius < d <= 2 * radius)
    if not truth:
        t_all = None
    return Score(t_all, found, len(truth), false, len(final), mislocated)
