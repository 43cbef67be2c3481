"""Bus.newest: the newest message of a key, fetched when a service wants it (the atr-sensor's
pose, once a look). Over Zenoh the ring channel keeps one sample and no Python runs for the
ones it replaces; in process a subscription hands each on as it comes."""

import time

import pytest

from smc.messages import Codec, VehicleState
from smc.runtime import zenoh_bus as zb
from smc.runtime.event_loop import EventLoop
from smc.runtime.inproc import InProcBus, Simulation

KEY = "smc/newest/vehicle/0/state"


def state(t: float) -> VehicleState:
    return VehicleState(vehicle=0, t=t, x=1.0, y=2.0, z=75.0, heading=0.0, speed=10.0,
                        turn_rate=0.0)


def wait_for(cond, timeout=5.0):
    deadline = time.monotonic() + timeout
    while not cond() and time.monotonic() < deadline:
        time.sleep(0.02)


@pytest.mark.zenoh
def test_over_zenoh_fetch_hands_the_newest_once_and_decodes_nothing_else():
    cfg = zb.base_config("peer")
    cfg["listen"] = {"endpoints": ["tcp/127.0.0.1:0"]}
    with zb.open_session(cfg) as session:
        bus = zb.ZenohBus(session, EventLoop())
        decoded = []
        real = bus.codec.decode
        bus.codec.decode = lambda *a, **kw: decoded.append(1) or real(*a, **kw)
        got = []
        fetch = bus.newest(KEY, VehicleState, lambda k, m: got.append((k, m.t)))
        fetch()
        assert got == []  # nothing yet
        pub = session.declare_publisher(KEY)  # a plain Zenoh publisher
        codec = Codec()
        for i in range(50):
            pub.put(codec.encode(state(0.1 * i)))
        time.sleep(0.3)
        fetch()
        assert got == [(KEY, pytest.approx(4.9))] and len(decoded) == 1  # the last alone
        fetch()
        assert len(got) == 1  # and once
        pub.put(b"\x93not a state")
        wait_for(lambda: False, 0.3)
        fetch()
        assert len(got) == 1 and bus.codec.rejected["VehicleState"] == 1  # counted, not had
        pub.put(codec.encode(state(5.0)))
        wait_for(lambda: (fetch(), len(got) == 2)[1])
        assert got[-1] == (KEY, 5.0)
        pub.undeclare()
        bus.close()


def test_in_process_each_message_is_handed_on_as_it_comes():
    sim = Simulation(seed=0)
    a, b = InProcBus(sim), InProcBus(sim)
    got = []
    fetch = b.newest(KEY, VehicleState, lambda k, m: got.append(m.t))
    a.publish(KEY, state(1.0))
    a.publish(KEY, state(2.0))
    sim.run_until(1.0)
    assert got == [1.0, 2.0]
    fetch()
    assert got == [1.0, 2.0]
