"""Batched subscriptions (Bus.subscribe(..., batched=True): the recorder, the coordinator's
states, the viewer): over Zenoh the samples wait in Zenoh's own ring and the loop takes them
every few ms; each is handed on once, in the order it came, on the loop's thread, and what
still waits when the loop stops is handed on by its drain, as the recorder needs."""

import threading
import time

import pytest

from smc.messages import Codec, VehicleState
from smc.runtime import zenoh_bus as zb
from smc.runtime.event_loop import EventLoop

KEYS = [f"smc/batched/vehicle/{i}/state" for i in range(2)]


def state(i: int, t: float) -> VehicleState:
    return VehicleState(vehicle=i, t=t, x=1.0, y=2.0, z=75.0, heading=0.0, speed=10.0,
                        turn_rate=0.0)


def running(loop: EventLoop):
    stop = threading.Event()
    thread = threading.Thread(target=loop.run, args=(stop,), daemon=True)
    thread.start()
    return stop, thread


@pytest.mark.zenoh
def test_every_sample_is_handed_on_once_in_order_on_the_loop_and_a_bad_one_counted(peer_session):
    loop = EventLoop()
    bus = zb.ZenohBus(peer_session, loop)
    got, threads = [], set()

    def handler(key, msg):
        got.append((key, msg.t))
        threads.add(threading.get_ident())

    bus.subscribe("smc/batched/vehicle/*/state", VehicleState, handler, batched=True)
    stop, thread = running(loop)
    pubs = [peer_session.declare_publisher(k) for k in KEYS]  # plain Zenoh publishers
    codec = Codec()
    for n in range(1000):
        for i, pub in enumerate(pubs):
            pub.put(codec.encode(state(i, 0.01 * n)))
    pubs[0].put(b"\x93not a state")
    deadline = time.monotonic() + 10
    while len(got) < 2000 and time.monotonic() < deadline:
        time.sleep(0.02)
    stop.set()
    thread.join(5)
    for key in KEYS:  # each once, in the order it was put
        assert [t for k, t in got if k == key] == [pytest.approx(0.01 * n) for n in range(1000)]
    assert len(got) == 2000
    assert threads == {thread.ident}  # the loop's, not Zenoh's
    assert bus.codec.rejected["VehicleState"] == 1 and bus.overflow == {}
    for pub in pubs:
        pub.undeclare()
    bus.close()


@pytest.mark.zenoh
def test_what_waits_when_the_loop_stops_is_handed_on_by_its_drain(peer_session):
    loop = EventLoop()  # never run: everything still waits in Zenoh's ring
    bus = zb.ZenohBus(peer_session, loop)
    got = []
    bus.subscribe(KEYS[0], VehicleState, lambda k, m: got.append(m.t), batched=True)
    pub, codec = peer_session.declare_publisher(KEYS[0]), Codec()
    for n in range(300):
        pub.put(codec.encode(state(0, float(n))))
    time.sleep(0.5)
    assert got == []  # nothing runs as the samples come
    loop.drain(5.0)
    assert got == [float(n) for n in range(300)]
    pub.undeclare()
    bus.close()
    assert loop.drain(1.0) == 0  # a closed bus's ring is no longer the loop's


@pytest.mark.zenoh
def test_a_ring_that_overflowed_is_counted_and_keeps_the_newest(peer_session):
    loop = EventLoop()
    bus = zb.ZenohBus(peer_session, loop)
    got = []
    bus.subscribe(KEYS[0], VehicleState, lambda k, m: got.append(m.t), backlog=8,
                  batched=True)
    pub, codec = peer_session.declare_publisher(KEYS[0]), Codec()
    for n in range(100):
        pub.put(codec.encode(state(0, float(n))))
    time.sleep(0.5)
    loop.drain(5.0)
    assert got == [float(n) for n in range(92, 100)]
    assert bus.overflow == {"VehicleState": 1}
    pub.undeclare()
    bus.close()


def test_a_source_with_a_backlog_takes_turns_with_what_is_posted():
    loop, turns, posted = EventLoop(), [], []
    loop.add_source(lambda: turns.append(1) or True, 0.001)  # never empty: a flood
    stop, thread = running(loop)
    time.sleep(0.05)
    loop.post(lambda: posted.append(len(turns)))
    deadline = time.monotonic() + 5
    while not posted and time.monotonic() < deadline:
        time.sleep(0.01)
    stop.set()
    thread.join(5)
    assert posted and len(turns) > 10  # the posted callback ran, amid the source's turns
