"""The airframe's own limits ([vehicle_sim] airframe), which the vehicle simulator and the
MAVLink simulator fly alike (smc.autopilot): whatever the commands, the
flown turn rate stays within turn_rate_max (and a fixed wing's bank limit), and a fixed wing's
airspeed at or above its stall speed. Before the limit held on the achieved acceleration too,
bimodal's vehicles reported turn rates of 0.76 rad/s against the limit of 0.6."""

import math

import msgspec
import numpy as np
import pytest
from test_services import one_vehicle  # bimodal, one vehicle-sim, its truth recorded

from smc import scenario
from smc.app.simulated import build
from smc.messages import TrajectoryCommand, TruePose
from smc.mission import Mission

CALM = {"wind_speed": 0.0, "gust_sigma": 0.0}


def bimodal(duration=120.0, vehicles=2, **sim_spec):
    sc = scenario.load("bimodal")
    sc = msgspec.structs.replace(
        sc, vehicle_sim=msgspec.structs.replace(sc.vehicle_sim, **sim_spec))
    return Mission.from_scenario(sc, vehicles=vehicles, duration=duration)


def flown(mission, until):
    """Every vehicle's true poses over a whole in-process mission (the real services)."""
    sm = build(mission)
    sm.run_until(until)
    return [m for _, _, m in sm.sink.messages if isinstance(m, TruePose)]


def test_a_helicopter_turns_no_faster_than_its_limit_in_a_mission():
    """Wind and gusts as the scenario has them: the reported turn rate (the lateral part of
    the achieved acceleration over the ground speed) within turn_rate_max at every sample."""
    m = bimodal()
    poses = flown(m, 120.0)
    w = np.array([p.turn_rate for p in poses])
    assert len(w) > 2000
    assert np.abs(w).max() <= m.scenario.vehicle_sim.turn_rate_max + 1e-9


def test_a_fixed_wing_keeps_its_stall_speed_and_bank_limit_in_a_mission():
    spec = {"airframe": "fixed-wing", "bank_max": 10.0, **CALM}
    m = bimodal(**spec)
    poses = [p for p in flown(m, 120.0) if p.z > 1.0]
    sim = m.scenario.vehicle_sim
    speed = np.array([p.speed for p in poses])  # calm air: ground speed is airspeed
    w = np.abs([p.turn_rate for p in poses])
    assert speed.min() >= sim.stall_speed - 1e-9
    assert w.max() <= sim.turn_rate_max + 1e-9
    lateral = w * speed
    assert lateral.max() <= sim.gravity * math.tan(math.radians(sim.bank_max)) * (1 + 1e-9)


def slow_tight_circle(t0, x0, y0, speed, turn_rate, seq):
    """A command beyond the airframe: a circle flown slower and tighter than it can."""
    t = t0 + 0.1 * np.arange(51)
    h = turn_rate * (t - t0)
    r = speed / turn_rate
    return TrajectoryCommand(
        vehicle=0, seq=seq, issued=t0, t=t.tolist(), x=(x0 + r * np.sin(h)).tolist(),
        y=(y0 + r * (1 - np.cos(h))).tolist(), heading=h.tolist(), speed=[speed] * 51,
        turn_rate=[turn_rate] * 51, z=75.0)


@pytest.mark.parametrize("airframe", ["helicopter", "fixed-wing"])
def test_commands_beyond_the_airframe_are_flown_within_it(airframe):
    sim, vs, ground, _, keys, truth, _ = one_vehicle(airframe=airframe, **CALM)

    def command():
        s = vs.state
        ground.publish(keys.command(0), slow_tight_circle(sim.t, s[0], s[1], 2.0, 1.2,
                                                          int(sim.t)))

    for k in range(30):
        sim.schedule(float(k), command)
    sim.run_until(30.0)
    late = [p for p in truth if p.t > 5.0]
    spec = vs.spec
    w = np.abs([p.turn_rate for p in late])
    assert w.max() <= spec.turn_rate_max + 1e-9
    speed = np.array([p.speed for p in late])
    if airframe == "fixed-wing":
        assert speed.min() >= spec.stall_speed - 1e-9
    else:  # a helicopter slows to what it is asked (2 ft/s): it hovers
        assert np.median(speed) < 3.0
