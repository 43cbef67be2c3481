"""Baseline strategies (lawnmower, random billiard) and the evaluation harness."""

import csv
import subprocess
import sys

import numpy as np
import pytest

from smc import scenario
from smc.app import experiments as ex
from smc.baselines import LawnmowerPlanner, RandomBilliardPlanner, _lawnmower_path
from smc.basis import Basis
from smc.coverage import CoverageState
from smc.domain import Region
from smc.mission import Mission
from smc.vehicles import Limits, TeamState

REGION = Region(0.0, 200.0, 0.0, 200.0)


@pytest.mark.parametrize("n", [1, 2, 4, 8])
def test_lawnmower_lanes_cover_the_region_and_are_flyable(n):
    lim = Limits()
    paths = [_lawnmower_path(REGION, lim, 25.0, j, n, 0.05) for j in range(n)]
    lanes = set()
    for p in paths:
        straight = p[p[:, 4] == 0]
        lanes |= set(np.round(straight[:, 1], 6))
        assert np.all(np.abs(p[:, 4]) <= lim.w_max + 1e-9)  # turns the vehicle can fly
        assert np.all(p[:, 3] <= lim.v_max) and np.all(p[:, 3] >= lim.v_min)
        step = np.hypot(np.diff(p[:, 0]), np.diff(p[:, 1]))
        assert step.max() <= lim.v_max * 0.05 + 1e-9  # continuous at the path's speed
        assert REGION.contains(p[:, 0], p[:, 1]).all()
    ys = np.sort(list(lanes))
    np.testing.assert_allclose(ys, [25.0, 75.0, 125.0, 175.0])  # spaced 2R, shared by all
    # every point of the region is within R of some lane
    assert np.max(np.diff(np.concatenate([[0.0], ys, [200.0]]))) <= 50.0 + 1e-9


def test_lawnmower_commands_follow_the_path_from_where_the_vehicle_is():
    lim = Limits()
    lp = LawnmowerPlanner(REGION, lim, 25.0, 1, horizon=5.0, dt=0.05)
    cov = CoverageState(Basis(2), REGION, np.zeros((3, 3)))
    st = TeamState([100.0], [24.0], [0.0], [10.0], [0.0])
    plan = lp.plan(st, cov, [50.0], t0=3.0)
    assert plan.t[0] == 3.0 and plan.x.shape == (101, 1)
    assert abs(plan.y[0, 0] - 25.0) < 1e-6 and abs(plan.x[0, 0] - 100.0) < 1.0
    later = lp.plan(TeamState([plan.x[20, 0]], [plan.y[20, 0]], [0.0], [10.0], [0.0]),
                    cov, [50.0], t0=4.0)
    np.testing.assert_allclose(later.x[0, 0], plan.x[20, 0], atol=0.5)  # progress kept


def test_random_billiard_stays_near_the_region_within_limits():
    lim = Limits()
    rb = RandomBilliardPlanner(REGION, lim, horizon=5.0, dt=0.05, seed=1)
    cov = CoverageState(Basis(2), REGION, np.zeros((3, 3)))
    st = TeamState([100.0], [100.0], [0.3], [10.0], [0.0])
    xs = []
    for k in range(300):
        plan = rb.plan(st, cov, [50.0], t0=float(k))
        assert np.all(np.abs(plan.turn_rate) <= lim.w_max + 1e-9)
        xs.append(plan.x[:21, 0])
        st = TeamState([plan.x[20, 0]], [plan.y[20, 0]], [plan.heading[20, 0]],
                          [10.0], [plan.turn_rate[20, 0]])
    xs = np.concatenate(xs)
    assert xs.min() > -70 and xs.max() < 270  # returns after every crossing
    assert xs.max() - xs.min() > 150  # and does cross the region


@pytest.mark.parametrize("strategy", ["lawnmower", "random"])
def test_coordinator_flies_the_chosen_strategy(strategy):
    from smc.app.simulated import build
    from smc.messages import TrajectoryCommand

    sc = scenario.effective(scenario.load("search"), strategy=strategy)
    sm = build(Mission.from_scenario(sc, duration=60.0))
    sm.run_until(60.0)
    coord = sm.nodes[("coordinator", 0)].service
    assert type(coord.planner).__name__.lower().startswith(strategy[:4])
    cmds = [m for _, _, m in sm.sink.messages if isinstance(m, TrajectoryCommand)]
    assert len(cmds) >= 55
    if strategy == "lawnmower":
        assert np.allclose(coord.coverage.mu, coord.mu0)  # baselines never adapt the prior


def test_settings_change_only_what_they_say():
    base = scenario.load("search")
    perfect = ex.setting_scenario(base, "perfect", 0, "smc")
    assert perfect.sensor.p_detect == 1.0 and perfect.sensor.false_alarm_rate == 0.0
    radius = [ex.setting_scenario(base, "radius", s, "lawnmower") for s in range(50)]
    fr = [r.sensor.actual_radius_fraction for r in radius]
    assert 0.4 <= min(fr) and max(fr) <= 1.0 and len(set(fr)) == 50
    assert radius[0].coordinator.strategy == "lawnmower"
    foliage = ex.setting_scenario(base, "foliage", 0, "smc")
    assert len(foliage.sensor.p_detect_zones) == 3
    lossy = ex.setting_scenario(base, "loss30", 0, "smc")
    assert lossy.network.loss == 0.3 and lossy.sensor == base.sensor
    assert ex.setting_scenario(base, "jitter1s", 0, "smc").network.jitter == 1.0
    with pytest.raises(ValueError):
        ex.setting_scenario(base, "fog", 0, "smc")


def test_summary_counts_missions_beyond_tf_as_late():
    rows = [{"setting": "nominal", "strategy": "smc", "vehicles": "1", "seed": str(i),
             "time_all_confirmed": t, "found_all": str(int(t != "")),
             "false_confirmations": "0"} for i, t in enumerate(["100", "200", "", "300"])]
    (cell,) = ex.summary(rows)
    assert cell["found_all"] == 0.75 and cell["median"] == 200.0
    assert cell["q3"] == 300.0 and cell["missions"] == 4
    assert "75 %" in ex.summary_markdown([cell])


def test_evaluate_search_cli_writes_csv_table_and_figure(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "smc.app.cli", "evaluate", "search",
                           "--seeds", "2", "--settings", "nominal", "--strategies", "smc,lawnmower",
                           "--out", str(tmp_path), "--quiet", "--workers", "2"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    with open(tmp_path / "search.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ex.HEADER and len(rows) == 4
    assert "| nominal | 1 | smc | 2 |" in (tmp_path / "summary.md").read_text()
    assert (tmp_path / "search_cdf.png").stat().st_size > 5000


def test_decay_slope_of_a_power_law():
    t = np.linspace(1, 600, 6000)
    assert ex.decay_slope(t, 3.0 * t ** -0.8, 600.0) == pytest.approx(-0.8)
