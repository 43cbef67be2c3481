"""Messages: typed, versioned, validated where they enter; the codec never raises."""

import logging
import math

import msgspec
import pytest

from smc.messages import (
    ALL_TYPES,
    Codec,
    Look,
    MissionStart,
    MissionStatus,
    TrajectoryCommand,
    VehicleState,
)


def state(**kw):
    base = dict(vehicle=1, t=2.0, x=10.0, y=20.0, z=50.0, heading=0.5, speed=7.0,
                turn_rate=0.1)
    base.update(kw)
    return VehicleState(**base)


def raw(**fields):
    return msgspec.msgpack.encode(fields)


def test_round_trip_every_kind():
    c = Codec()
    msgs = [
        state(),
        TrajectoryCommand(vehicle=0, seq=3, issued=1.0, t=[1.0, 1.1], x=[0.0, 1.0],
                          y=[0.0, 0.0], heading=[0.0, 0.0], speed=[10.0, 10.0],
                          turn_rate=[0.0, 0.0], z=50.0),
        Look(vehicle=0, seq=0, t=1.0, x=1.0, y=2.0, radius=25.0),
        MissionStatus(t=1.0, phi=None, live=[0], altitudes=[50.0], replans=0),
        MissionStart(mission="m", wall_start=1.8e9, speed=50.0, duration=600.0),
    ]
    for m in msgs:
        assert c.decode(c.encode(m), type(m)) == m
        assert c.decode(c.encode(m)) == m  # and by the tag alone
    assert not c.rejected
    assert len(ALL_TYPES) >= 7


@pytest.mark.parametrize("data,why", [
    (b"", "empty"),
    (b"\xc1\xc1", "not msgpack"),
    (raw(type="vehicle_state/2", vehicle=1, t=1.0, x=0.0, y=0.0, z=0.0, heading=0.0,
         speed=0.0, turn_rate=0.0), "another version"),
    (raw(type="vehicle_state/1", vehicle=1, t=1.0, x=math.nan, y=0.0, z=0.0, heading=0.0,
         speed=0.0, turn_rate=0.0), "NaN"),
    (raw(type="vehicle_state/1", vehicle=1, t=1.0, x=math.inf, y=0.0, z=0.0, heading=0.0,
         speed=0.0, turn_rate=0.0), "infinite"),
    (raw(type="vehicle_state/1", vehicle=1, t=-1.0, x=0.0, y=0.0, z=0.0, heading=0.0,
         speed=0.0, turn_rate=0.0), "negative time"),
    (raw(type="vehicle_state/1", vehicle=1, t=1.0, x=0.0, y=0.0, z=0.0, heading=0.0,
         speed=-3.0, turn_rate=0.0), "negative speed"),
    (raw(type="vehicle_state/1", vehicle=1, t=1.0, x=0.0, y=0.0, z=0.0, heading=0.0,
         speed=0.0, turn_rate=0.0, colour=1), "unknown field"),
    (raw(type="vehicle_state/1", vehicle="one"), "wrong type"),
])
def test_bad_state_bytes_are_rejected_and_counted(data, why):
    c = Codec()
    assert c.decode(data, VehicleState) is None, why
    assert c.rejected["VehicleState"] == 1


def test_command_with_inconsistent_samples_is_rejected():
    c = Codec()
    base = dict(type="trajectory_command/1", vehicle=0, seq=0, issued=0.0, t=[0.0, 0.1],
                x=[0.0, 1.0], y=[0.0, 0.0], heading=[0.0, 0.0], speed=[1.0, 1.0],
                turn_rate=[0.0, 0.0], z=50.0)
    assert c.decode(raw(**base), TrajectoryCommand) is not None
    assert c.decode(raw(**{**base, "x": [0.0]}), TrajectoryCommand) is None
    assert c.decode(raw(**{**base, "t": [0.1, 0.1]}), TrajectoryCommand) is None
    assert c.decode(raw(**{**base, "t": [0.0]}), TrajectoryCommand) is None
    assert c.rejected["TrajectoryCommand"] == 3


def test_a_message_of_another_kind_is_rejected():
    c = Codec()
    data = c.encode(state())
    assert c.decode(data, Look) is None
    assert c.rejected["Look"] == 1


def test_rejections_are_logged_once_per_kind(caplog):
    c = Codec()
    with caplog.at_level(logging.WARNING, logger="smc.messages"):
        for _ in range(5):
            c.decode(b"junk", VehicleState)
        c.decode(b"junk", Look)
    assert c.rejected == {"VehicleState": 5, "Look": 1}
    assert len(caplog.records) == 2
