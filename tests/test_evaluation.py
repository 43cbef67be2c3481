"""Honest scoring of a search mission (smc.evaluation) on hand-made cases, every expected value
worked out by hand: one-to-one assignment within R, duplicates, wrong classes, GOSPA; and the
evaluation's tables and team sizes (smc.app.experiments, `smc evaluate|bench search`)."""

from __future__ import annotations

import csv
import math
import subprocess
import sys

import pytest

from smc.app import cli
from smc.app import experiments as ex
from smc.evaluation import assess, gospa, gospa_terms, score, time_average
from smc.messages import TargetBelief, TargetBeliefs
from smc.targets import Target

R = 25.0  # the footprint radius, the assignment's gate and GOSPA's cutoff c
EMPTY = math.sqrt(R**2 / 2)  # GOSPA (p = 2) of one target missed, or one track false


def belief(k, x, y, p=0.5, status="confirmed"):
    return TargetBelief(track=k, x=x, y=y, cov=(1.0, 0.0, 1.0), p_detect=0.99,
                        p_adversarial=p, status=status, weight=0.0)


def beliefs(t, *tracks):
    return TargetBeliefs(seq=int(t), t=float(t), tracks=list(tracks))


# -- the scorer ------------------------------------------------------------------------------
def test_a_second_track_on_a_target_is_false_a_duplicate_and_counted_ever_after():
    truth = [Target(0.0, 0.0, False)]
    both = beliefs(10, belief(1, 2.0, 0.0, p=0.02), belief(2, 14.0, 0.0, p=0.99))  # 12 ft apart
    a = assess(both.tracks, truth, R)
    assert a.assigned == {1: 0}  # the nearer (2 ft against 14 ft)
    assert a.false == {2} and a.duplicates == {2} and not a.mislocated
    assert not a.wrong_class  # the wrong class is on the false track, not an assigned one
    s = score([both], truth, R)
    assert (s.confirmed, s.false_confirmations, s.duplicates, s.duplicates_ever) == (2, 1, 1, 1)
    assert s.found == 1 and s.time_all_confirmed == 10.0
    merged = score([both, beliefs(20, belief(1, 2.0, 0.0, p=0.02))], truth, R)
    assert (merged.false_confirmations, merged.duplicates, merged.duplicates_ever) == (0, 0, 1)
    assert merged.confirmed == 1 and merged.tracks == 1


def test_a_class_decided_the_wrong_way_is_no_find():
    truth = [Target(0.0, 0.0, True)]
    wrong = score([beliefs(5, belief(0, 3.0, 4.0, p=0.02))], truth, R)
    assert (wrong.wrong_class, wrong.found, wrong.false_confirmations) == (1, 0, 0)
    assert wrong.time_all_confirmed is None and not wrong.found_all
    undecided = score([beliefs(5, belief(0, 3.0, 4.0, p=0.5))], truth, R)
    assert (undecided.wrong_class, undecided.found) == (0, 0)
    right = score([beliefs(5, belief(0, 3.0, 4.0, p=0.95))], truth, R)  # p >= 0.95: decided
    assert (right.wrong_class, right.found, right.time_all_confirmed) == (0, 1, 5.0)


def test_two_targets_closer_than_the_noise_are_both_found_by_tracks_of_their_classes():
    """Targets 6 ft apart, an adversarial one and another; each track decided its own
    target's class but lies nearer the other target (the ATR's noise is 25 ft): the
    assignment takes the right classes before the least distance, so both are found."""
    truth = [Target(0.0, 0.0, True), Target(6.0, 0.0, False)]
    adv, other = belief(1, 5.0, 0.0, p=0.99), belief(2, 1.0, 0.0, p=0.01)
    a = assess([adv, other], truth, R)
    assert a.assigned == {1: 0, 2: 1} and a.found == {0, 1}
    assert not a.wrong_class and not a.false
    # by distance alone (no class decided), the nearer pairs: 1 -> 1, 2 -> 0
    undecided = assess([belief(1, 5.0, 0.0), belief(2, 1.0, 0.0)], truth, R)
    assert undecided.assigned == {1: 1, 2: 0}
    # a pair within R is still taken before a right class: one track, the wrong class
    lone = assess([belief(1, 1.0, 0.0, p=0.01)], truth, R)
    assert lone.assigned == {1: 1} and lone.found == {1}


def test_a_track_beyond_r_is_false_mislocated_within_2r():
    truth = [Target(0.0, 0.0, False)]
    s = score([beliefs(1, belief(0, 30.0, 0.0, p=0.02), belief(1, 0.0, 60.0, p=0.02))],
              truth, R)
    assert s.false_confirmations == 2 and s.found == 0
    assert s.mislocated == 1  # 30 ft: R < d <= 2R; 60 ft is beyond 2R
    assert s.duplicates == 0  # no track holds the target
    edge = assess([belief(0, 25.0, 0.0, p=0.02)], truth, R)  # within R includes R
    assert edge.assigned == {0: 0} and edge.found == {0}


def test_the_assignment_is_optimal_where_greedy_nearest_is_wrong():
    # A is nearest target 0 (16 ft, against 24 ft to target 1), B reaches only target 0
    # (20 ft): nearest first would give A target 0 and leave B and target 1 unpaired.
    truth = [Target(0.0, 0.0, True), Target(40.0, 0.0, False)]
    A, B = belief(7, 16.0, 0.0, p=0.02), belief(8, -20.0, 0.0, p=0.99)
    a = assess([A, B], truth, R)
    assert a.assigned == {7: 1, 8: 0}
    assert a.found == {0, 1} and not a.false and not a.wrong_class
    s = score([beliefs(30, A, B)], truth, R)
    assert s.time_all_confirmed == 30.0 and s.found == 2 and s.false_confirmations == 0


def test_tentative_and_rejected_tracks_are_not_scored():
    truth = [Target(0.0, 0.0, False)]
    s = score([beliefs(1, belief(0, 1.0, 0.0, p=0.02, status="tentative"),
                       belief(1, 90.0, 0.0, status="rejected"))], truth, R)
    assert (s.confirmed, s.false_confirmations, s.found, s.tracks) == (0, 0, 0, 2)
    assert s.gospa_end == pytest.approx(EMPTY)


def test_an_empty_truth():
    s = score([beliefs(3, belief(0, 10.0, 10.0))], [], R)
    assert (s.targets, s.found, s.false_confirmations, s.duplicates, s.mislocated) == \
        (0, 0, 1, 0, 0)
    assert s.time_all_confirmed is None  # nothing to find
    assert s.gospa_end == pytest.approx(EMPTY)
    assert score([beliefs(3)], [], R).gospa_end == 0.0


def test_no_messages():
    truth = [Target(0.0, 0.0, False), Target(100.0, 0.0, True)]
    s = score([], truth, R, t_end=600.0)
    assert s.time_all_confirmed is None and (s.found, s.targets, s.tracks) == (0, 2, 0)
    assert (s.confirmed, s.false_confirmations, s.duplicates_ever) == (0, 0, 0)
    # nothing shown: both targets missed, c^2/2 each
    assert s.gospa_end == pytest.approx(R) and s.gospa_mean == pytest.approx(R)


def test_gospa_over_the_mission_holds_each_message_until_the_next():
    truth = [Target(0.0, 0.0, False)]
    seq = [beliefs(10, belief(0, 3.0, 4.0, status="tentative")), beliefs(20, belief(0, 3.0, 4.0))]
    s = score(seq, truth, R, t_end=40.0)
    assert s.gospa_end == pytest.approx(5.0)
    # [0, 20): missed (nothing confirmed before the first message, nor in it), [20, 40): 5 ft
    assert s.gospa_mean == pytest.approx((20 * EMPTY + 20 * 5.0) / 40)
    assert score(seq, truth, R).gospa_mean == pytest.approx(EMPTY)  # to the last message only
    assert score(seq[::-1], truth, R, t_end=40.0) == s  # taken in the order of t
    assert time_average([0.0], [3.0], 9.0) == 3.0  # an empty interval: the last value


# -- GOSPA -----------------------------------------------------------------------------------
def test_gospa_by_hand():
    X = [(0.0, 0.0), (100.0, 0.0), (200.0, 200.0)]
    Y = [(3.0, 4.0), (110.0, 0.0), (500.0, 500.0)]
    # 5^2 + 10^2 assigned; the third pair is beyond c: one missed and one false, c^2/2 each
    assert gospa_terms(X, Y, R) == pytest.approx((125.0, 312.5, 312.5))
    assert gospa(X, Y, R) == pytest.approx(math.sqrt(750.0))
    assert gospa(Y, X, R) == pytest.approx(math.sqrt(750.0))
    # the cutoff: a pair 30 ft apart counts c, not 30
    assert gospa([(0.0, 0.0)], [(30.0, 0.0)], R) == pytest.approx(R)
    # the cardinality term, c^p/2 per element left over
    assert gospa([], [(0.0, 0.0), (1.0, 1.0)], R) == pytest.approx(R)
    assert gospa([(0.0, 0.0)], [], R) == pytest.approx(EMPTY)
    assert gospa([], [], R) == 0.0
    assert gospa([(0.0, 0.0)], [(3.0, 4.0), (50.0, 50.0)], R, p=1) == pytest.approx(5 + R / 2)


def test_gospa_takes_the_least_cost_not_the_most_pairs():
    # the scorer's case: pairing both costs 24^2 + 20^2 = 976, one pair and two left over
    # 16^2 + 2 c^2/2 = 881: GOSPA is the smaller
    X, Y = [(16.0, 0.0), (-20.0, 0.0)], [(0.0, 0.0), (40.0, 0.0)]
    assert gospa(X, Y, R) == pytest.approx(math.sqrt(881.0))


# -- the tables ------------------------------------------------------------------------------
def row(strategy, n, seed, t, **kw):
    r = {"setting": "nominal", "strategy": strategy, "vehicles": n, "seed": seed,
         "time_all_confirmed": t, "found_all": int(t != ""), "found": 4, "targets": 4,
         "confirmed": 4, "false_confirmations": 0, "duplicates": 0, "duplicates_ever": 0,
         "wrong_class": 0, "mislocated": 0, "gospa_end": "5", "gospa_mean": "12",
         "phi_end": "0.05"}
    return r | kw


def test_summary_counts_by_hand_and_reads_its_own_csv(tmp_path):
    rows = [row("smc", 1, 0, "100.0", confirmed=4, false_confirmations=1, duplicates=1,
                duplicates_ever=2, wrong_class=1, gospa_end="10"),
            row("smc", 1, 1, "", confirmed=5, duplicates_ever=1, gospa_end="20")]
    (c,) = ex.summary(rows)
    assert (c["false_confirmations"], c["confirmed"], c["duplicates"], c["duplicates_ever"],
            c["wrong_class"]) == (1, 9, 1, 3, 1)
    assert c["false_pct"] == pytest.approx(100 / 9)
    assert c["wrong_class_pct"] == pytest.approx(100 / 8)  # of the 9 - 1 assigned
    assert c["gospa_end"] == 15.0 and c["median"] == 100.0
    md = ex.summary_markdown([c])
    assert "| 1 (11.1 %) | 1 / 3 | 1 (12.5 %) | 15.0 |" in md
    ex.write_csv(tmp_path / "s.csv", rows)
    with open(tmp_path / "s.csv") as f:
        back = list(csv.DictReader(f))
    assert ex.summary_markdown(ex.summary(back)) == md


def test_ratio_table_says_where_a_median_is_beyond_tf():
    rows = [row("smc", 1, 0, "100"), row("smc", 1, 1, "300"),  # medians: the lower one
            row("lawnmower", 1, 0, "200"), row("lawnmower", 1, 1, "400"),
            row("smc", 2, 0, ""), row("lawnmower", 2, 0, "150"),
            row("smc", 4, 0, "300"), row("lawnmower", 4, 0, ""),
            row("smc", 8, 0, ""), row("lawnmower", 8, 0, ""), row("random", 8, 0, "99")]
    md = ex.ratio_markdown(ex.summary(rows), t_f=600.0)
    assert "| nominal | 1 | 100 | 200 | 0.50 |" in md
    assert "| nominal | 2 | > T_f | 150 | > 4.00 (smc > T_f) |" in md
    assert "| nominal | 4 | 300 | > T_f | < 0.50 (lawnmower > T_f) |" in md
    assert "| nominal | 8 | > T_f | > T_f | - (both > T_f) |" in md
    assert ex.ratio_markdown(ex.summary([row("random", 1, 0, "10")])) == ""


def test_evaluate_search_runs_every_cell_for_each_team_size(tmp_path, monkeypatch):
    seen = []

    def run_all(jobs, workers=None, progress=True, scheduler="local"):
        seen.extend(jobs)
        return [row(j.strategy, j.vehicles, j.seed, "" if j.seed else f"{100 * j.vehicles}")
                for j in jobs]

    monkeypatch.setattr(ex, "run_all", run_all)
    out = tmp_path / "o"
    assert cli.main(["bench", "search", "--vehicles", "4,1,2", "--seeds", "2", "--settings",
                     "nominal", "--strategies", "smc,lawnmower", "--out", str(out),
                     "--quiet"]) == 0
    assert {(j.vehicles, j.strategy, j.seed) for j in seen} == \
        {(n, st, s) for n in (1, 2, 4) for st in ("smc", "lawnmower") for s in (0, 1)}
    assert len(seen) == 12
    md = (out / "summary.md").read_text()
    for n in (1, 2, 4):
        assert f"| nominal | {n} | smc | 2 |" in md
        assert f"| nominal | {n} | {100 * n} | {100 * n} | 1.00 |" in md  # the ratio table
    assert (out / "search_cdf.png").stat().st_size > 5000


def test_a_sweep_flies_the_duration_it_is_given(tmp_path):
    """`--duration` is every mission's T_f: the same seed flown 60 s and 300 s is scored
    over those times (its last beliefs and its GOSPA's time average), and the summary and
    the ratio table say which T_f they are of."""
    short, long = (ex.run_job(ex.Job("perfect", "smc", 1, 3, duration=d)) for d in (60, 300))
    assert short["time_all_confirmed"] == "" and short["found"] < 4  # 60 s finds no 4
    assert long != short and long["found"] > short["found"]
    out = tmp_path / "o"
    assert cli.main(["bench", "search", "--seeds", "1", "--settings", "perfect",
                     "--strategies", "smc,lawnmower", "--duration", "60", "--scheduler",
                     "pool", "--workers", "1", "--out", str(out), "--quiet"]) == 0
    md = (out / "summary.md").read_text()
    assert md.startswith("Every mission flies T_f = 60 s.")
    rows = {r["strategy"]: r for r in csv.DictReader(open(out / "search.csv"))}
    assert rows["smc"]["time_all_confirmed"] == ""
    t = rows["lawnmower"]["time_all_confirmed"]
    if t:  # a bound of T_f = 60 s over lawnmower's time, not of 600 s
        assert f"| perfect | 1 | > T_f | {float(t):.0f} | > {60 / float(t):.2f} (smc > T_f) |" \
            in md
    else:
        assert "| perfect | 1 | > T_f | > T_f | - (both > T_f) |" in md


def smc(*args):
    return subprocess.run([sys.executable, "-m", "smc.app.cli", *args], capture_output=True,
                          text=True, timeout=120, stdin=subprocess.DEVNULL)


@pytest.mark.parametrize("command, flag, value", [
    ("evaluate", "--vehicles", "0"), ("bench", "--vehicles", "1,x"),
    ("evaluate", "--vehicles", ""), ("bench", "--strategies", "smc,zigzag"),
    ("bench", "--duration", "0"), ("evaluate", "--duration", "nan"),
])
def test_bad_evaluate_flags_are_one_line(tmp_path, command, flag, value):
    p = smc(command, "search", flag, value, "--out", str(tmp_path / "o"))
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and flag in lines[0] and "Traceback" not in p.stderr, p.stderr
    assert not (tmp_path / "o").exists()
