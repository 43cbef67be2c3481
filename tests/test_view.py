"""What the live view and the log's Foxglove channels draw (smc.view), without a server:
the coverage deficit against the law it shows (eq. 8-9), the adapted prior without beliefs
against the prior, and the gates in front of the drawing."""

from __future__ import annotations

import numpy as np
import pytest
from foxglove_client import decode

from smc import scenario as scenarios
from smc.gates import Gates
from smc.messages import TargetBelief, TargetBeliefs, VehicleState
from smc.mission import Mission
from smc.runtime.bus import Keys
from smc.view.model import MissionView, refused
from smc.view.scene import Scene

KEYS = Keys("t")


@pytest.fixture(scope="module")
def mission():
    return Mission.from_scenario(scenarios.load("bimodal"), vehicles=2, duration=60)


def _state(i: int, t: float, x: float, y: float, **kw) -> VehicleState:
    return VehicleState(vehicle=i, t=t, x=x, y=y, z=30.0 + 10 * i, heading=0.0, speed=0.0,
                        turn_rate=0.0, **kw)


def test_the_deficit_is_owed_coverage_with_zero_mass_and_lowest_where_flown(mission):
    view = MissionView(mission)
    for k in range(600):  # a vehicle holding still at (150, 50) for 60 s
        view.update(KEYS.state(0), _state(0, 0.1 * k, 150.0, 50.0))
    d = view.deficit_coefficients()
    assert d[0, 0] == pytest.approx(0.0, abs=1e-12)  # mu and c both have unit mass
    # eq. 8: S_k = (c_k - mu_k) N t; the deficit is -S_k / (N t), from an independent sum
    u, v = mission.region.to_unit(150.0, 50.0)
    k = mission.basis.k
    c = np.outer(np.cos(np.pi * k * u), np.cos(np.pi * k * v)) / mission.basis.h
    assert np.allclose(d, mission.mu - c, atol=1e-9)
    nx, ny = mission.grid.shape
    field = mission.basis.reconstruct(d, nx, ny)
    ix, iy = np.unravel_index(np.argmin(field), field.shape)
    assert abs(mission.grid.x_centres[ix] - 150.0) <= 2 * mission.region.width / nx
    assert abs(mission.grid.y_centres[iy] - 50.0) <= 2 * mission.region.height / ny


def test_without_beliefs_the_adapted_prior_is_the_prior(mission):
    view = MissionView(mission)
    assert np.array_equal(view.adapted_mu(), mission.mu)
    # a belief with weight pulls the prior towards its place (eq. 28)
    view.update(KEYS.targets(), TargetBeliefs(seq=1, t=1.0, tracks=[TargetBelief(
        track=0, x=20.0, y=20.0, cov=(25.0, 0.0, 25.0), p_detect=0.5, p_adversarial=0.5,
        status="tentative", weight=0.9)]))
    nx, ny = mission.grid.shape
    before = mission.basis.reconstruct(mission.mu, nx, ny)
    after = mission.basis.reconstruct(view.adapted_mu(), nx, ny)
    i, j = np.searchsorted(mission.grid.x_edges, 20.0) - 1, np.searchsorted(
        mission.grid.y_edges, 20.0) - 1
    assert after[i, j] > 3 * before[i, j]


def test_a_forged_or_future_state_is_not_drawn(mission):
    g = Gates.of(mission)
    assert refused(g, KEYS.state(1), _state(0, 1.0, 10.0, 10.0), 1.0) == "another vehicle's key"
    assert refused(g, KEYS.state(0), _state(0, 99.0, 10.0, 10.0), 1.0) is not None
    assert refused(g, KEYS.state(0), _state(0, 1.0, 1e6, 10.0), 1.0) is not None
    assert refused(g, KEYS.state(0), _state(0, 1.0, 10.0, 10.0), 1.0) is None


def test_a_late_state_changes_nothing(mission):
    view = MissionView(mission)
    view.update(KEYS.state(0), _state(0, 2.0, 10.0, 10.0))
    view.update(KEYS.state(0), _state(0, 1.0, 90.0, 90.0))
    assert view.vehicles[0].state.x == 10.0


def test_scene_lengths_are_metres(mission):
    view = MissionView(mission)
    view.update(KEYS.state(0), _state(0, 1.0, 100.0, 50.0))
    (_, tf), (_, poses) = Scene(view).poses(0)
    p = decode(poses).poses[0].position
    assert (p.x, p.y, p.z) == pytest.approx((30.48, 15.24, 9.144))  # ft -> m


def test_a_scene_drawn_again_and_again_is_what_a_fresh_scene_draws(mission):
    """The vehicles' scene keeps the points it drew (trails, commands): after
    every update it must still be, byte for byte, what a scene drawing the view for the
    first time draws; the trail is the view's, in metres, oldest first."""
    from smc.messages import Look, TrajectoryCommand

    view = MissionView(mission)
    drawn = Scene(view)
    for k in range(400):  # 40 s: the trail (90 s) grows, looks (6 kept) roll over
        t = 0.1 * k
        for i in range(2):
            view.update(KEYS.state(i), _state(i, t, 100.0 + t + 5 * i, 50.0 + 0.5 * t))
        if k % 13 == 0:
            view.update(KEYS.look(1), Look(vehicle=1, seq=k, t=t, x=60.0 + t, y=40.0,
                                           radius=20.0))
        if k % 50 == 0:
            ts = [t + 0.5 * j for j in range(120)]
            view.update(KEYS.command(0), TrajectoryCommand(
                vehicle=0, seq=k, issued=t, t=ts, x=[100.0 + s for s in ts], y=[50.0] * 120,
                heading=[0.0] * 120, speed=[1.0] * 120, turn_rate=[0.0] * 120, z=30.0))
        if k % 7 == 0:
            (_, a), = drawn.vehicles(0)
            (_, b), = Scene(view).vehicles(0)
            assert a.encode() == b.encode()
    (_, update), = drawn.vehicles(0)
    trail = decode(update).entities[0].lines[0].points
    assert len(trail) == len(view.vehicles[0].trail) == 40
    want = np.array([(x, y, z) for _, x, y, z in view.vehicles[0].trail]) * 0.3048  # ft
    assert np.allclose([(p.x, p.y, p.z) for p in trail], want)
