"""All target tracks, look by look (sec. II.C): which detection and which track is which
target, and the target weights of eq. 30 (one track: smc.track).

A look's detections are assigned to the tracks at once (GNN, smc.association: the
Mahalanobis distance under S = P + Q_s, gated, among tracks plausibly inside the
footprint, with each ATR class report against the track's class belief); one left over
starts a track. Its SPRT starts after that detection: the look that made the track is why
it is tested, not evidence for it (counted, one more false alarm would confirm a false
track, and Wald's alpha would not hold). Two tracks that are statistically one target, and
that the looks covering both do not say are two, are merged into one, their evidence
combined; while the looks have not decided, both keep a weight, so that the vehicles come
back. A track between two targets that took detections of each is retracted once the
tracks of those targets explain its detections (smc.phantoms), and a confirmed track once
all its looks, counted together, say no target by the confirmation's odds (refuted). A
target is shown as one track: of two confirmed tracks statistically near (a wider gate
than the merge's), the less sure is shown tentative until the looks covering both say two
targets by the confirmation's odds (with the ATR's noise as large as the gap, a target
split in two and two targets give the same detections: docs/results.md).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from smc import association, phantoms, sprt
from smc.track import (
    CONFIRMED,
    REJECTED,
    TENTATIVE,
    Track,
    bayes_class,
    coverage_probability,
    entropy,
    sigmoid,
)

log = logging.getLogger(__name__)
ONE_TARGET = 0.0  # LLR of two targets against one at or below which two tracks are one
MIN_COVERAGE = 0.01  # a track this unlikely to be in the footprint is not a detection's source


@dataclass(frozen=True)
class WeightThresholds:
    """Below all three, a track's uncertainty is resolved and its weight is zero (eq. 30)."""

    trace: float  # tr(P) [length^2]
    class_entropy: float  # H(p) [nats]
    detect_entropy: float = 0.2  # H(pi) [nats]


def weights(tracks: list[Track], th: WeightThresholds, doubt: dict[int, float] | None = None,
            decided: float = math.inf) -> np.ndarray:
    """w_i = tr(P_i) (1 + H(p_i)) (1 + H(pi_i)) (eq. 30), zero for rejected or resolved
    tracks, normalised to sum to one (all zero if every track is resolved). A track in
    doubt (`doubt`: ident -> log-odds that it is no target of its own, Tracker._doubts) is
    resolved only once that is decided (beyond +-`decided`), and weighs (1 + H(doubt))
    more: the vehicles come back until the looks say whether it is a target."""
    doubt = doubt or {}
    w = np.zeros(len(tracks))
    for i, t in enumerate(tracks):
        if t.status == REJECTED:
            continue
        tr, hp, hpi = float(np.trace(t.P)), entropy(t.p_adversarial), entropy(t.p_detect)
        d = doubt.get(t.ident)
        open_ = d is not None and abs(d) < decided
        if tr <= th.trace and hp <= th.class_entropy and hpi <= th.detect_entropy and \
                not open_:
            continue
        w[i] = tr * (1 + hp) * (1 + hpi) * (1 + (entropy(sigmoid(d)) if open_ else 0.0))
    total = w.sum()
    return w / total if total > 0 else w


@dataclass
class TrackerConfig:
    R: np.ndarray  # Q_s, measurement noise covariance
    p_d: object  # callable (x, y) -> detection probability at a place
    p_fa: float  # per-look false-alarm probability (sprt.false_alarm_probability)
    radius: float  # footprint radius R
    ln_a: float
    ln_b: float
    gate: float  # Mahalanobis^2 gate for association
    p_class_correct: float
    max_tracks: int
    thresholds: WeightThresholds
    merge_gate: float = 9.21  # Mahalanobis^2 under P_i + P_j below which two tracks are one
    doubt_gate: float = 18.42  # ... and below which two confirmed ones are shown as one


@dataclass
class Tracker:
    """All tracks, updated look by look: association, RLS, SPRT, Bayes, weights."""

    cfg: TrackerConfig
    tracks: list[Track] = field(default_factory=list)
    _next: int = 0
    _looks: int = 0  # looks without an identity of their own, numbered here
    merges: int = 0
    phantoms: int = 0  # tracks retracted as no target of their own (smc.phantoms)
    refuted: int = 0  # confirmed tracks retracted on all their looks (_retract_refuted)

    def state_dict(self) -> dict:
        """Everything the tracks are, as plain values and arrays (a checkpoint)."""
        return {"next": self._next, "tracks": [
            {"ident": t.ident, "x": t.kf.x, "P": t.kf.P, "R": t.kf.R, "llr": t.llr,
             "p_adversarial": t.p_adversarial, "status": t.status,
             "detections": t.detections, "looks": t.looks, "weight": t.weight,
             "evidence": [[*k, d, llr] for k, (d, llr) in t.evidence.items()],
             "seen": [list(r) for r in t.seen],
             "located": None if t.located is None else [t.located[0], t.located[1]]}
            for t in self.tracks], "looks": self._looks, "merges": self.merges,
            "phantoms": self.phantoms, "refuted": self.refuted}

    def load_state_dict(self, d: dict) -> None:
        """The tracks of a state_dict back (ValueError, KeyError or TypeError if it is
        not one; then the tracker is left as it was)."""
        tracks = []
        for e in d["tracks"]:
            x, P, R = (np.array(e[k], float) for k in ("x", "P", "R"))
            if x.shape != (2,) or P.shape != (2, 2) or R.shape != (2, 2):
                raise ValueError(f"track {e['ident']}: expected x (2,), P and R (2, 2)")
            if e["status"] not in (TENTATIVE, CONFIRMED, REJECTED):
                raise ValueError(f"track {e['ident']}: unknown status {e['status']!r}")
            t = Track.start(int(e["ident"]), x, R)
            t.kf.P = P
            t.llr, t.p_adversarial = float(e["llr"]), float(e["p_adversarial"])
            t.status, t.weight = e["status"], float(e["weight"])
            t.detections, t.looks = int(e["detections"]), int(e["looks"])
            t.evidence = {tuple(int(v) for v in r[:-2]): (bool(r[-2]), float(r[-1]))
                          for r in e.get("evidence", [])}
            t.seen = [tuple(float(v) for v in r) for r in e.get("seen", [])]
            if any(len(r) != 5 for r in t.seen):
                raise ValueError(f"track {e['ident']}: a detection is (z_x, z_y, c_x, c_y, R)")
            if e.get("located") is not None:
                mean, cov = (np.array(v, float) for v in e["located"])
                if mean.shape != (2,) or cov.shape != (2, 2):
                    raise ValueError(f"track {e['ident']}: expected located (2,), (2, 2)")
                t.located = (mean, cov)
            tracks.append(t)
        nxt = int(d["next"])
        if any(t.ident >= nxt for t in tracks):
            raise ValueError(f"next track id {nxt} not above every track's")
        self.tracks, self._next = tracks, nxt
        self._looks, self.merges = int(d.get("looks", 0)), int(d.get("merges", 0))
        self.phantoms = int(d.get("phantoms", 0))
        self.refuted = int(d.get("refuted", 0))

    def process_look(self, cx: float, cy: float, radius: float, detections,
                     look: tuple[int, ...] | None = None) -> bool:
        """Fold one look (footprint centre, radius, [(x, y, adversarial)]) into the tracks;
        `look` names it (sensor, seq) for merges to count it once. Returns whether any
        belief changed."""
        cfg = self.cfg
        if look is None:
            self._looks += 1
            look = (-1, self._looks)
        zs = [np.array([x, y], float) for x, y, _ in detections]
        assigned = self._associate(detections, cx, cy, radius)
        changed = False
        took = []
        for k, (z, (_, _, adv)) in enumerate(zip(zs, detections, strict=True)):
            i = assigned.get(k)
            if i is None:
                if len(self.tracks) == cfg.max_tracks:
                    log.warning("more than max_tracks = %d tracks: the overall missed-"
                                "detection bound P_dreq no longer holds", cfg.max_tracks)
                t = Track.start(self._next, z, cfg.R)
                self._next += 1
                t.p_adversarial = bayes_class(0.5, adv, cfg.p_class_correct)
                t.update_detection(0.0, cfg.ln_a, cfg.ln_b, look, True)  # its SPRT starts
                self.tracks.append(t)
            else:
                t = self.tracks[i]
                t.update_position(z)
                t.p_adversarial = bayes_class(t.p_adversarial, adv, cfg.p_class_correct)
                t.update_detection(self._llr(t, cx, cy, radius, True), cfg.ln_a, cfg.ln_b,
                                   look, True)
            t.seen.append((*detections[k][:2], cx, cy, radius))
            t.locate(cfg.R, self._q(t))
            took.append(t)
            changed = True
        hit = {id(t) for t in took}
        for t in self.tracks:
            if id(t) in hit or t.status == REJECTED:
                continue
            if math.hypot(t.x[0] - cx, t.x[1] - cy) <= radius:  # covered, not seen
                t.update_detection(self._llr(t, cx, cy, radius, False), cfg.ln_a, cfg.ln_b,
                                   look)
                changed = True
        if changed:
            self._merge_duplicates()
            self._retract_phantoms()
            self._retract_refuted()
            doubt = self._doubts()
            for t, w in zip(self.tracks, weights(self.tracks, cfg.thresholds, doubt,
                                                 cfg.ln_a), strict=True):
                t.weight = float(w)
        return changed

    def _associate(self, zs, cx: float, cy: float, radius: float) -> dict[int, int]:
        """GNN (smc.association) of the look's detections [(x, y, adversarial)] to the
        tracks plausibly inside the footprint, S = P + Q_s, their class reports against
        the tracks' class beliefs; rejected tracks take none."""
        candidates = [i for i, t in enumerate(self.tracks) if t.status != REJECTED and
                      coverage_probability(t.x, t.P, cx, cy, radius) >= MIN_COVERAGE]
        if not zs or not candidates:
            return {}
        xs = np.array([self.tracks[i].x for i in candidates])
        Ps = np.array([self.tracks[i].P for i in candidates])
        cls = association.class_cost(np.array([adv for _, _, adv in zs]),
                                     np.array([self.tracks[i].p_adversarial
                                               for i in candidates]),
                                     self.cfg.p_class_correct)
        got = association.assign(np.array([z[:2] for z in zs]), xs, Ps, self.cfg.R,
                                 self.cfg.gate, cls)
        return {k: candidates[j] for k, j in got.items()}

    def _merge_duplicates(self) -> None:
        """Merge every pair of live tracks that are one target, until none is left: a
        target is shown as one track."""
        while True:
            live = [t for t in self.tracks if t.status != REJECTED]
            pair = next(((a, b) for i, a in enumerate(live) for b in live[i + 1:]
                         if self._one_target(a, b)), None)
            if pair is None:
                return
            a, b = pair
            keep, drop = (a, b) if (a.status == CONFIRMED) >= (b.status == CONFIRMED) \
                else (b, a)
            keep.absorb(drop, self.cfg.ln_a, self.cfg.ln_b)
            keep.locate(self.cfg.R, self._q(keep))
            self.tracks.remove(drop)
            self.merges += 1
            log.info("tracks %d and %d are one target: merged into %d", a.ident, b.ident,
                     keep.ident)

    def _retract_phantoms(self) -> None:
        """Retract (reject) every live track that the tracks surely targets explain better
        than it explains itself, by ln A (_phantoms): the one exception to Wald's decision
        being final, for a track that no merge removes and that shows a target twice."""
        for t, llr in self._phantoms():
            if llr >= self.cfg.ln_a:
                log.info("track %d is no target of its own: the tracks surely targets "
                         "explain its %d detections (LLR %.1f); retracted", t.ident,
                         len(t.seen), llr)
                t.status, t.weight = REJECTED, 0.0
                self.phantoms += 1

    def _retract_refuted(self) -> None:
        """Retract (reject) every confirmed track whose looks, all counted, now say no
        target by ln A: sum of their LLRs <= -ln A. Wald's test stopped at the confirmation,
        but a track goes on recording its looks; one confirmed on a false alarm or two (or
        on a target's outliers, beside that target's own track) is then looked at again and
        again and seen nothing: shown to the operator, it would be a false target."""
        for t in self.tracks:
            if t.status != CONFIRMED:
                continue
            llr = sum(v for _, v in t.evidence.values())
            if llr <= -self.cfg.ln_a:
                log.info("track %d is refuted: its %d looks, %d of them detections, give "
                         "LLR %.1f; retracted", t.ident, len(t.evidence),
                         sum(d for d, _ in t.evidence.values()), llr)
                t.status, t.weight = REJECTED, 0.0
                self.refuted += 1

    def _doubts(self) -> dict[int, float]:
        """ident -> minus _two_targets, the log-odds that a live track is another's target,
        for the tracks that are statistically one point with another (`weights`)."""
        out: dict[int, float] = {}
        live = [t for t in self.tracks if t.status != REJECTED]
        for i, a in enumerate(live):
            for b in live[i + 1:]:
                llr = self._two_targets(a, b)
                if llr is not None:
                    for t in (a, b):
                        out[t.ident] = max(out.get(t.ident, -math.inf), -llr)
        return out

    def _phantoms(self) -> list[tuple[Track, float]]:
        """Lambda (smc.phantoms) of each live track but those surely targets, against
        those: a track between two targets that took detections of each, which no merge
        removes (it is one point with neither). Surely targets, one at a time, the surest
        first: the confirmed tracks that those already sure explain worse than they do by
        ln A (the confirmation's odds), so that a phantom cannot explain real tracks away
        nor two phantoms each other."""
        live = [t for t in self.tracks if t.status != REJECTED and t.seen]
        rest = [i for i, t in enumerate(live) if t.status == CONFIRMED]
        if len(rest) < 2:
            return []
        p_d = self.cfg.p_d
        ex = phantoms.Explanations([np.array(t.seen) for t in live],
                                   np.array([t.x for t in live]),
                                   np.array([t.P for t in live]),
                                   np.array([p_d(t.x[0], t.x[1]) for t in live]),
                                   self.cfg.R, self.cfg.p_fa)
        sure = np.zeros(len(live), dtype=bool)
        while rest:
            llr, k = min((ex.llr(i, sure), k) for k, i in enumerate(rest))
            if llr > -self.cfg.ln_a:
                break
            sure[rest.pop(k)] = True
        if not sure.any():
            return []
        return [(t, ex.llr(i, sure)) for i, t in enumerate(live) if not sure[i]]

    def _one_target(self, a: Track, b: Track) -> bool:
        """Two tracks are one target when their estimates are statistically the same point
        and the looks that covered both do not say two (_two_targets)."""
        llr = self._two_targets(a, b)
        return llr is not None and llr <= ONE_TARGET

    def shown(self) -> dict[int, str]:
        """ident -> the status shown to the operator: a confirmed track is shown confirmed
        unless a surer confirmed one (by its looks' summed LLR) is statistically near it
        (doubt_gate) and the looks that covered both have not said two targets by ln A;
        until they do, it is shown tentative, for the two may be one target split."""
        conf = sorted((t for t in self.tracks if t.status == CONFIRMED),
                      key=lambda t: -sum(v for _, v in t.evidence.values()))
        out = {t.ident: t.status for t in self.tracks}
        shown: list[Track] = []
        for t in conf:
            if any(self._undecided(s, t) for s in shown):
                out[t.ident] = TENTATIVE
            else:
                shown.append(t)
        return out

    def _undecided(self, a: Track, b: Track) -> bool:
        """Whether a and b are near (doubt_gate) and their looks have not said two by ln A."""
        llr = self._two_targets(a, b, self.cfg.doubt_gate)
        return llr is not None and llr < self.cfg.ln_a

    def _two_targets(self, a: Track, b: Track, gate: float | None = None) -> float | None:
        """The shared looks' log-likelihood ratio of two targets against one, for two
        tracks whose estimates are statistically one point (within `gate`, by default the
        merge gate; None for others): a target gives at most one detection a look, so two
        tracks both detected in one look are two targets unless a false alarm came with
        it. A look that detected both adds
        ln(p_d^2 / p_fa); one that did not, ln((1 - p_d^2) / (1 - p_fa)). The tracks'
        classes are not evidence here: class-aided association sorted the reports."""
        gate = self.cfg.merge_gate if gate is None else gate
        if not association.same_target(a.x, a.P, b.x, b.P, gate):
            return None
        shared = a.evidence.keys() & b.evidence.keys()
        both = sum(1 for k in shared if a.evidence[k][0] and b.evidence[k][0])
        mid = (a.x + b.x) / 2
        p_d2 = min(self.cfg.p_d(mid[0], mid[1]) ** 2, 1 - 1e-9)
        p_fa = self.cfg.p_fa
        llr = both * math.log(p_d2 / p_fa) + \
            (len(shared) - both) * math.log((1 - p_d2) / (1 - p_fa))
        return llr

    def _q(self, t: Track) -> float:
        """P(a detection the track took was a false alarm) at the track's place."""
        p_d = self.cfg.p_d(t.x[0], t.x[1])
        return self.cfg.p_fa / (p_d + self.cfg.p_fa)

    def _llr(self, t: Track, cx: float, cy: float, radius: float, detected: bool) -> float:
        """The look's LLR with the effective detection probability p_d(place) times the
        probability that the footprint really covers the target given the track."""
        p_d = self.cfg.p_d(t.x[0], t.x[1]) * coverage_probability(t.x, t.P, cx, cy, radius)
        return sprt.llr_look(detected, p_d, self.cfg.p_fa)


