"""Scoring a search mission against its ground truth (the evaluation's definitions).

Each TargetBeliefs message is scored as the operator reads it. Its confirmed tracks are
assigned one-to-one to the true targets (linear_sum_assignment), a pair allowed only within
the footprint radius R: as many pairs as can be, then as many with the class decided the
right way, then the least total distance (two tracks of two targets closer together than
the ATR's noise, each of its own target's class, are both right however they lie). Every
confirmed track left unassigned is *false*; of those, a *duplicate* lies
within 2R of a target another track was assigned to (two tracks shown for one target), a
*mislocated* one within 2R but beyond R of its nearest target (that target seen badly: the
paper's measurement noise is 25 ft = R); a track can be both. An assigned track is of the
*wrong class* when its class is decided the wrong way, and its target is *found* when it is
decided the right way (p_adversarial >= 0.95 for an adversarial target, <= 0.05 for another).

GOSPA (`gospa`, alpha = 2, p = 2, c = R) puts the confirmed tracks' positions against the
targets' in one length (ft or m): the localisation error of the assigned pairs, and c / sqrt 2
for each missed or false target.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.optimize import linear_sum_assignment

from smc.messages import TargetBelief, TargetBeliefs
from smc.targets import Target

CLASS_DECIDED = 0.95


@dataclass
class Score:
    """A mission's score: at T_f (its last beliefs) unless named otherwise."""

    time_all_confirmed: float | None  # first time every target was found, None if never
    found: int  # targets found
    targets: int
    false_confirmations: int  # confirmed tracks left unassigned (duplicates included)
    tracks: int  # tracks of the last beliefs, whatever their status
    mislocated: int = 0  # false ones within 2R but beyond R of the nearest target
    confirmed: int = 0
    duplicates: int = 0  # false ones within 2R of a target another track was assigned to
    duplicates_ever: int = 0  # distinct tracks that were a duplicate in some message
    wrong_class: int = 0  # assigned tracks with their class decided the wrong way
    gospa_end: float = 0.0  # GOSPA of the confirmed tracks at T_f [ft or m]
    gospa_mean: float = 0.0  # its time average over [0, T_f] [ft or m]

    @property
    def found_all(self) -> bool:
        return self.time_all_confirmed is not None


@dataclass(frozen=True)
class Assessment:
    """One message's confirmed tracks against the truth: track ids, and target indices."""

    assigned: dict[int, int]  # track -> the target it was assigned to
    false: frozenset[int]
    duplicates: frozenset[int]
    mislocated: frozenset[int]
    wrong_class: frozenset[int]
    found: frozenset[int]  # targets

    @property
    def confirmed(self) -> int:
        return len(self.assigned) + len(self.false)


def score(beliefs: list[TargetBeliefs], truth: list[Target], radius: float,
          t_end: float | None = None) -> Score:
    """Score a mission from its sequence of TargetBeliefs, taken in the order of their time t
    (a jittered link may deliver them out of order). Each message holds until the next, the
    last until t_end (default: its own time); before the first, nothing is confirmed. With no
    targets, time_all_confirmed is None: there is nothing to find."""
    beliefs = sorted(beliefs, key=lambda m: m.t)
    seen = [assess(m.tracks, truth, radius) for m in beliefs]
    t_all = next((m.t for m, a in zip(beliefs, seen, strict=True)
                  if truth and len(a.found) == len(truth)), None)
    end = seen[-1] if seen else assess([], truth, radius)
    Y = [(t.x, t.y) for t in truth]
    g0 = gospa([], Y, radius)
    g = [gospa(confirmed_positions(m.tracks), Y, radius) for m in beliefs]
    times = [m.t for m in beliefs]
    return Score(time_all_confirmed=t_all, found=len(end.found), targets=len(truth),
                 false_confirmations=len(end.false),
                 tracks=len(beliefs[-1].tracks) if beliefs else 0,
                 mislocated=len(end.mislocated), confirmed=end.confirmed,
                 duplicates=len(end.duplicates),
                 duplicates_ever=len(frozenset().union(*(a.duplicates for a in seen))),
                 wrong_class=len(end.wrong_class), gospa_end=g[-1] if g else g0,
                 gospa_mean=time_average(times, g, g0, t_end))


def assess(tracks: list[TargetBelief], truth: list[Target], radius: float) -> Assessment:
    """One message's confirmed tracks assigned to the targets within R (module docstring)."""
    conf = [b for b in tracks if b.status == "confirmed"]
    d = _distances(confirmed_positions(conf), [(t.x, t.y) for t in truth])
    right_way = np.array([[decided(b.p_adversarial, t.adversarial) for t in truth]
                          for b in conf], dtype=bool).reshape(d.shape)
    pairs = {conf[i].track: j for i, j in assign_within(d, radius, ~right_way)}
    taken = np.zeros(len(truth), dtype=bool)
    taken[list(pairs.values())] = True
    false, dup, misl = set(), set(), set()
    for i, b in enumerate(conf):
        if b.track in pairs:
            continue
        false.add(b.track)
        if np.any(taken & (d[i] <= 2 * radius)):
            dup.add(b.track)
        if len(truth) and radius < d[i].min() <= 2 * radius:
            misl.add(b.track)
    by_id = {b.track: b for b in conf}
    right = {k for k, j in pairs.items() if decided(by_id[k].p_adversarial, truth[j].adversarial)}
    wrong = {k for k, j in pairs.items()
             if decided(by_id[k].p_adversarial, not truth[j].adversarial)}
    return Assessment(pairs, frozenset(false), frozenset(dup), frozenset(misl),
                      frozenset(wrong), frozenset(pairs[k] for k in right))


def decided(p_adversarial: float, adversarial: bool) -> bool:
    """Whether a track's class is decided as `adversarial` says (CLASS_DECIDED)."""
    return p_adversarial >= CLASS_DECIDED if adversarial else p_adversarial <= 1 - CLASS_DECIDED


def assign_within(d: np.ndarray, gate: float,
                  worse: np.ndarray | None = None) -> list[tuple[int, int]]:
    """The pairs (row, column) of d, each at most `gate` apart, one-to-one: as many as can be,
    then as few of those marked `worse` as can be, then the least total distance (costs in
    three tiers: a worse pair costs more than any distances can sum to, a forbidden pair
    more than any allowed ones can)."""
    if d.size == 0:
        return []
    n = min(d.shape) + 1
    tier = n * gate + 1.0
    cost = d if worse is None else d + np.where(worse, tier, 0.0)
    big = n * (tier + gate) + 1.0
    rows, cols = linear_sum_assignment(np.where(d <= gate, cost, big))
    return [(int(i), int(j)) for i, j in zip(rows, cols, strict=True) if d[i, j] <= gate]


class GospaTerms(NamedTuple):
    """GOSPA^p in the paper's three parts: localisation + missed + false."""

    localisation: float  # sum of d(x, y)^p over the assigned pairs
    missed: float  # c^p / 2 per element of Y left unassigned
    false: float  # c^p / 2 per element of X left unassigned


def gospa(X, Y, c: float, p: float = 2) -> float:
    """GOSPA of Rahmathullah, Garcia-Fernandez and Svensson (2017), alpha = 2, in the form
    of their Proposition 1: d = (min_gamma sum_{(i,j) in gamma} d(x_i, y_j)^p
    + c^p/2 (|X| + |Y| - 2|gamma|))^(1/p), gamma over the one-to-one assignments of pairs
    closer than the cutoff c. X the estimates, Y the truth: (n, 2) positions [ft or m]."""
    return sum(gospa_terms(X, Y, c, p)) ** (1 / p)


def gospa_terms(X, Y, c: float, p: float = 2) -> GospaTerms:
    """The three terms of GOSPA^p (`gospa`). Assigning every pair with min(d, c)^p as cost
    is the same minimum: a pair at c or beyond costs c^p, as leaving both out does."""
    d = _distances(X, Y)
    pairs = []
    if d.size:
        rows, cols = linear_sum_assignment(np.minimum(d, c) ** p)
        pairs = [(i, j) for i, j in zip(rows, cols, strict=True) if d[i, j] < c]
    half = c**p / 2
    return GospaTerms(float(sum(d[i, j] ** p for i, j in pairs)),
                      half * (d.shape[1] - len(pairs)), half * (d.shape[0] - len(pairs)))


def time_average(times: list[float], values: list[float], before: float,
                 t_end: float | None = None) -> float:
    """Time average over [0, t_end] of a value that is `before` until times[0] and then
    values[k] from times[k] until the next (the last until t_end, default times[-1]).
    Over an empty interval: the last value."""
    end = times[-1] if times else 0.0
    if t_end is not None:
        end = max(end, t_end)
    if end <= 0:
        return float(values[-1] if values else before)
    t = np.array([0.0, *times, end])
    return float(np.sum(np.array([before, *values]) * np.diff(t)) / end)


def confirmed_positions(tracks: list[TargetBelief]) -> np.ndarray:
    """The (x, y) of the confirmed tracks, shape (n, 2)."""
    return np.array([(b.x, b.y) for b in tracks if b.status == "confirmed"],
                    dtype=float).reshape(-1, 2)


def _distances(X, Y) -> np.ndarray:
    X = np.asarray(X, dtype=float).reshape(-1, 2)
    Y = np.asarray(Y, dtype=float).reshape(-1, 2)
    return np.hypot(X[:, None, 0] - Y[None, :, 0], X[:, None, 1] - Y[None, :, 1])

