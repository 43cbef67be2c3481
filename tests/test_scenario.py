"""Scenario files: the shipped cases carry the paper's nominal values, and a wrong file
fails with a message naming the file, the field and what was expected."""

import re

import numpy as np
import pytest

from smc import scenario
from smc.mission import Mission
from smc.scenario import ScenarioError

GOOD = """
name = "t"
[region]
x = [10.0, 110.0]
y = [-50.0, 150.0]
grid = [20, 40]
[vehicles]
count = 2
[[vehicles.start]]
x = 20.0
y = 0.0
"""


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("name", ["uniform", "bimodal", "nonconvex"])
def test_shipped_scenarios_carry_the_nominal_parameters(name):
    sc = scenario.load(name)
    assert sc.region.x == (0.0, 200.0) and sc.region.y == (0.0, 200.0)
    assert sc.region.grid == (50, 50) and sc.coverage.modes == 50
    v = sc.vehicles
    assert v.speed == (5.0, 10.0) and v.turn_rate == (-0.3, 0.3)
    assert v.accel == (-7.0, 7.0) and v.angular_accel == (-0.5, 0.5)
    assert v.c_v == 0.01 and v.c_omega == 0.25
    assert sc.mission.duration == 600.0
    m = Mission.from_scenario(sc)
    assert m.mu[0, 0] == pytest.approx(1.0)


def test_bimodal_is_two_equal_weight_gaussians_of_different_spread():
    g = scenario.load("bimodal").prior.gaussians
    assert len(g) == 2 and g[0].weight == g[1].weight and g[0].sigma != g[1].sigma


def test_shipped_list():
    assert {"uniform", "bimodal", "nonconvex"} <= set(scenario.shipped())


def test_good_file_loads_non_square_region_off_origin(tmp_path):
    m = Mission.from_scenario(scenario.load(str(write(tmp_path, GOOD))))
    assert m.region.width == 100 and m.region.height == 200
    assert m.grid.shape == (20, 40) and m.n_vehicles == 2
    assert m.start.x[0] == 20.0 and m.region.contains(m.start.x[1], m.start.y[1])


def test_vehicle_override_and_seeded_default_starts(tmp_path):
    sc = scenario.load(str(write(tmp_path, GOOD)))
    a = Mission.from_scenario(sc, vehicles=5, seed=3)
    b = Mission.from_scenario(sc, vehicles=5, seed=3)
    c = Mission.from_scenario(sc, vehicles=5, seed=4)
    np.testing.assert_array_equal(a.start.x, b.start.x)
    assert not np.array_equal(a.start.x[1:], c.start.x[1:])
    assert a.start.x[0] == 20.0


@pytest.mark.parametrize("text,field,expected", [
    ("colour = 'red'\n" + GOOD, "top level", "unknown field `colour`"),
    (GOOD.replace("count = 2", "count = 'two'"), "vehicles.count", "expected `int`"),
    (GOOD.replace("x = [10.0, 110.0]", "x = [110.0, 10.0]"), "region.x", "min < max"),
    (GOOD + "[mission]\nduration = -5\n", "mission.duration", "positive"),
    (GOOD.replace("count = 2", "count = 2\nspeed = [10.0, 5.0]"), "vehicles.speed", "min < max"),
    (GOOD.replace("count = 2", "count = 2\nmodel = 'jet'"), "vehicles.model", "invalid enum"),
    (GOOD.replace("x = 20.0", "x = 500.0"), "vehicles.start[0]", "outside the vehicle fence"),
    (GOOD + "[prior]\nkind = 'uniform'\n[[prior.zero_zones]]\n"
            "polygon = [[0, -60], [200, -60], [200, 200], [0, 200]]\n", "prior",
     "zero everywhere"),
    (GOOD + "[prior]\nkind = 'gaussian_mixture'\n", "prior.gaussians", "needs at least one"),
    (GOOD + "[prior]\nkind = 'grid'\nfile = 'missing.npy'\n", "prior.file", "missing.npy"),
    ("name = 't'\n[region\n", "", "not valid TOML"),
    ("[region]\nx = [0.0, 1.0]\n", "top level", "missing required field `name`"),
])
def test_bad_scenarios_name_file_field_and_expectation(tmp_path, text, field, expected):
    path = write(tmp_path, text, "bad.toml")
    with pytest.raises(ScenarioError) as err:
        Mission.from_scenario(scenario.load(str(path)))
    msg = str(err.value)
    assert str(path) in msg
    assert f"`{field}" in msg or not field
    assert expected.lower() in msg.lower(), msg


def test_grid_prior_from_npy(tmp_path):
    d = np.ones((20, 40))
    d[:10] = 3.0
    np.save(tmp_path / "p.npy", d)
    text = GOOD + "[prior]\nkind = 'grid'\nfile = 'p.npy'\n"
    m = Mission.from_scenario(scenario.load(str(write(tmp_path, text))))
    np.testing.assert_allclose(m.density, d / d.mean())


def test_grid_prior_wrong_shape(tmp_path):
    np.save(tmp_path / "p.npy", np.ones((5, 5)))
    text = GOOD + "[prior]\nkind = 'grid'\nfile = 'p.npy'\n"
    with pytest.raises(ScenarioError, match=r"prior\.file.*shape \(5, 5\), expected \(20, 40\)"):
        Mission.from_scenario(scenario.load(str(write(tmp_path, text))))


def test_unknown_scenario_name_lists_shipped():
    with pytest.raises(ScenarioError, match="shipped: .*bimodal"):
        scenario.load("no-such-scenario")


@pytest.mark.parametrize("toml, where", [
    ('[[vehicles.start]]\nx = nan\ny = 1.0\n', "vehicles.start[0].x"),
    ('[[vehicles.start]]\nx = 1.0\ny = 1.0\nz = inf\n', "vehicles.start[0].z"),
    ('[[prior.zero_zones]]\npolygon = [[0.0, 0.0], [nan, 1.0], [1.0, 1.0]]\n',
     "prior.zero_zones[0].polygon"),
    ('[safety]\ngeofence = [[0.0, 0.0], [inf, 0.0], [1.0, 1.0]]\n', "safety.geofence"),
    ('[targets]\npositions = [{x = nan, y = 1.0}]\n', "targets.positions[0].x"),
])
def test_non_finite_values_anywhere_are_errors_naming_the_field(toml, where):
    with pytest.raises(scenario.ScenarioError, match=re.escape(where)):
        scenario.loads('name = "x"\n' + toml, source="bad.toml")
