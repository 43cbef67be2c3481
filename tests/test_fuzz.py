"""Bad input, property-based (hypothesis): every decoder and the scenario loader on random
and mutated input never raise anything but their own clear error, and a running mission
keeps running while garbage arrives on every key."""

import math

import msgspec
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from smc import scenario
from smc.app.simulated import build
from smc.messages import (
    ALL_TYPES,
    Codec,
    Look,
    MissionStatus,
    TrajectoryCommand,
    VehicleState,
)
from smc.mission import Mission

SAMPLES = [
    VehicleState(vehicle=1, t=2.0, x=10.0, y=20.0, z=50.0, heading=0.5, speed=7.0,
                 turn_rate=0.1),
    TrajectoryCommand(vehicle=0, seq=3, issued=1.0, t=[1.0, 1.1, 1.2], x=[0.0, 1.0, 2.0],
                      y=[0.0] * 3, heading=[0.0] * 3, speed=[10.0] * 3, turn_rate=[0.0] * 3,
                      z=50.0),
    Look(vehicle=0, seq=0, t=1.0, x=1.0, y=2.0, radius=25.0),
    MissionStatus(t=1.0, phi=0.1, live=[0, 1], altitudes=[50.0, 100.0], replans=3),
]
ENCODED = [msgspec.msgpack.encode(m) for m in SAMPLES]
KINDS = [*ALL_TYPES, None]
FUZZ = settings(max_examples=300, deadline=None,
                suppress_health_check=[HealthCheck.too_slow])


def _finite(obj) -> bool:
    if isinstance(obj, float):
        return math.isfinite(obj)
    if isinstance(obj, (list, tuple)):
        return all(_finite(v) for v in obj)
    if isinstance(obj, dict):
        return all(_finite(v) for v in obj.values())
    return True


def _check(codec: Codec, data: bytes) -> None:
    for kind in KINDS:
        msg = codec.decode(data, kind)  # must not raise
        if msg is not None:
            assert _finite(msgspec.to_builtins(msg))
            assert codec.decode(codec.encode(msg), type(msg)) == msg


@FUZZ
@given(st.binary(max_size=512))
def test_decoders_survive_random_bytes(data):
    _check(Codec(), data)


@FUZZ
@given(st.sampled_from(ENCODED), st.lists(st.tuples(st.integers(0, 10_000),
                                                     st.integers(0, 255)), max_size=8),
       st.integers(0, 64))
def test_decoders_survive_mutated_messages(data, flips, cut):
    b = bytearray(data)
    for pos, val in flips:
        b[pos % len(b)] = val
    if cut:
        b = b[: max(0, len(b) - cut)]
    _check(Codec(), bytes(b))


@FUZZ
@given(st.sampled_from(SAMPLES), st.sampled_from(["x", "t", "speed", "z", "radius", "phi"]),
       st.sampled_from([math.nan, math.inf, -math.inf, -1.0, 1e300]))
def test_nan_and_out_of_range_values_are_rejected_where_they_enter(msg, field, value):
    raw = msgspec.to_builtins(msg)
    if field not in raw or (value == -1.0 and field not in ("t", "speed", "radius", "phi")):
        return  # a negative position or altitude is a valid value
    raw[field] = value
    codec = Codec()
    out = codec.decode(msgspec.msgpack.encode(raw), type(msg))
    assert out is None
    assert sum(codec.rejected.values()) == 1


GOOD = (b'name = "f"\n[region]\nx = [0.0, 100.0]\ny = [0.0, 50.0]\ngrid = [10, 10]\n'
        b'[vehicles]\ncount = 2\n[[vehicles.start]]\nx = 10.0\ny = 10.0\n'
        b'[prior]\nkind = "gaussian_mixture"\n[[prior.gaussians]]\nmean = [20.0, 20.0]\n'
        b'sigma = [5.0, 5.0]\n[targets]\ncount = 2\nadversarial = 1\n')


def _load(data: bytes) -> None:
    try:
        sc = scenario.loads(data, source="fuzz.toml")
        Mission.from_scenario(sc)
    except scenario.ScenarioError as e:
        assert str(e).startswith("fuzz.toml")  # names the file


@FUZZ
@given(st.binary(max_size=400))
def test_scenario_loader_on_random_bytes(data):
    _load(data)


@FUZZ
@given(st.lists(st.tuples(st.integers(0, len(GOOD) - 1), st.sampled_from(
    list(b'0123456789.-e[]=",\n xyz') + [0x80, 0xff])), min_size=1, max_size=6))
def test_scenario_loader_on_mutated_files(edits):
    b = bytearray(GOOD)
    for pos, val in edits:
        b[pos] = val
    _load(bytes(b))


@pytest.mark.parametrize("seed", [0, 1])
def test_a_running_mission_keeps_running_under_garbage(seed):
    import numpy as np

    m = Mission.from_scenario(scenario.load("search"), vehicles=2, duration=40.0, seed=seed)
    sm = build(m)
    pub, clock = sm.sim.node()
    rng = np.random.default_rng(seed)
    keys = [sm.keys.state(0), sm.keys.state(1), sm.keys.command(0), sm.keys.command(1),
            sm.keys.truth(0), sm.keys.look(1), sm.keys.targets(), sm.keys.status()]

    def spray() -> None:
        for k in keys:
            n = int(rng.integers(0, 64))
            data = bytes(rng.integers(0, 256, n, dtype=np.uint8))
            if rng.random() < 0.5:  # a valid message, mangled
                e = bytearray(ENCODED[int(rng.integers(len(ENCODED)))])
                e[int(rng.integers(len(e)))] = int(rng.integers(256))
                data = bytes(e)
            pub.publish_raw(k, data)

    clock.every(0.05, spray)
    sm.run_until(40.0)
    cmds = [msg for _, _, msg in sm.sink.messages
            if isinstance(msg, TrajectoryCommand) and msg.t[0] > 35.0]
    assert {c.vehicle for c in cmds} == {0, 1}  # still planning for both
    states = [msg for _, _, msg in sm.sink.messages
              if isinstance(msg, VehicleState) and msg.t > 38.0 and msg.vehicle in (0, 1)]
    assert {s.mode for s in states} == {"tracking"}
    rejected = sum(sum(n.bus.codec.rejected.values()) for n in sm.nodes.values())
    assert rejected > 1000
