"""Units: a scenario in metres flies what the same scenario in feet flies, up to scale,
through the real services and the vehicle simulator (wind, gusts, noise) in process.
Only what the file says is converted here; every default length the loader converts."""

from __future__ import annotations

import numpy as np

from smc import scenario
from smc.app.simulated import build
from smc.messages import TruePose
from smc.mission import Mission

FT = 0.3048
END = 60.0


# bimodal.toml's explicit lengths in metres (the rest is left to the defaults)
BIMODAL_M = f"""
name = "bimodal-m"
[region]
x = [0.0, {200 * FT}]
y = [0.0, {200 * FT}]
grid = [50, 50]
units = "m"
[prior]
kind = "gaussian_mixture"
[[prior.gaussians]]
mean = [{65 * FT}, {135 * FT}]
sigma = [{18 * FT}, {18 * FT}]
weight = 0.5
[[prior.gaussians]]
mean = [{140 * FT}, {60 * FT}]
sigma = [{28 * FT}, {28 * FT}]
weight = 0.5
[vehicles]
count = 2
speed = [{5 * FT}, {10 * FT}]
accel = [{-7 * FT}, {7 * FT}]
altitude = [{50 * FT}, {100 * FT}]
min_vertical_separation = {10 * FT}
[[vehicles.start]]
x = {20 * FT}
y = {20 * FT}
heading = 0.785
[[vehicles.start]]
x = {180 * FT}
y = {20 * FT}
heading = 2.356
""".encode()


def flown(sc) -> dict[int, np.ndarray]:
    sm = build(Mission.from_scenario(sc, duration=END))
    sm.run_until(END)
    return {v: np.array([(m.t, m.x, m.y, m.z) for _, _, m in sm.sink.messages
                         if isinstance(m, TruePose) and m.vehicle == v]) for v in (0, 1)}


def test_every_default_length_follows_the_units():
    ft, m = scenario.load("bimodal"), scenario.loads(BIMODAL_M)
    for section, spec in (("vehicle_sim", m.vehicle_sim), ("sensor", m.sensor),
                          ("safety", m.safety), ("fusion", m.fusion)):
        for name, power in type(spec).lengths.items():
            want = getattr(getattr(ft, section), name)
            if want is not None:
                assert np.allclose(getattr(spec, name), np.multiply(want, FT**power)), name


def test_a_metres_scenario_flies_the_feet_one_scaled():
    ft, m = flown(scenario.load("bimodal")), flown(scenario.loads(BIMODAL_M))
    for v in (0, 1):
        assert len(ft[v]) == len(m[v]) > 0.9 * END * 10
        np.testing.assert_allclose(m[v][:, 0], ft[v][:, 0])
        np.testing.assert_allclose(m[v][:, 1:] / FT, ft[v][:, 1:], atol=1e-3)
