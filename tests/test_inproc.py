"""The in-process transport: key matching, seeded delay and loss, timers, liveliness."""

import pytest

from smc.messages import Look
from smc.runtime.bus import Keys, key_id, key_matches
from smc.runtime.inproc import Simulation


def look(i, t=0.0):
    return Look(vehicle=0, seq=i, t=t, x=0.0, y=0.0, radius=1.0)


@pytest.mark.parametrize("expr,key,ok", [
    ("smc/m/vehicle/*/state", "smc/m/vehicle/3/state", True),
    ("smc/m/vehicle/*/state", "smc/m/vehicle/3/command", False),
    ("smc/m/**", "smc/m/vehicle/3/state", True),
    ("smc/m/**", "smc/m", True),
    ("smc/m/alive/**", "smc/m/alive/vehicle-sim/0", True),
    ("smc/other/**", "smc/m/vehicle/3/state", False),
    ("smc/m/*/3/state", "smc/m/vehicle/3/state", True),
])
def test_key_matching(expr, key, ok):
    assert key_matches(expr, key) is ok


def test_keys_are_namespaced_by_mission():
    k = Keys("alpha")
    assert k.state(2) == "smc/alpha/vehicle/2/state"
    assert k.command() == "smc/alpha/vehicle/*/command"
    assert k.truth(1) == "smc/alpha/sim/vehicle/1/truth"
    assert k.alive("coordinator", 0) == "smc/alpha/alive/coordinator/0"
    assert key_id(k.state(7), -2) == 7
    with pytest.raises(ValueError):
        Keys("a/b")


def test_delivery_after_delay_in_order():
    sim = Simulation(delay=0.25)
    (a, _), (b, _) = sim.node(), sim.node()
    got = []
    b.subscribe("smc/m/**", Look, lambda k, m: got.append((sim.t, m.seq)))
    for i in range(3):
        a.publish("smc/m/sensor/0/look", look(i))
    sim.run_until(0.2)
    assert got == []
    sim.run_until(1.0)
    assert got == [(0.25, 0), (0.25, 1), (0.25, 2)]


def test_loss_is_seeded_and_about_right():
    def run(seed):
        sim = Simulation(seed, loss=0.3)
        (a, _), (b, _) = sim.node(), sim.node()
        got = []
        b.subscribe("smc/m/**", Look, lambda k, m: got.append(m.seq))
        for i in range(2000):
            a.publish("smc/m/x", look(i))
        sim.run_until(1.0)
        return got

    first, again, other = run(1), run(1), run(2)
    assert first == again and first != other
    assert 0.25 < 1 - len(first) / 2000 < 0.35


def test_timers_fire_on_schedule_and_stop_when_closed():
    sim = Simulation()
    _, clock = sim.node()
    ticks = []
    clock.every(0.1, lambda: ticks.append(round(sim.t, 9)))
    clock.call_at(0.35, lambda: ticks.append("once"))
    sim.run_until(0.5)
    assert ticks == [0.1, 0.2, 0.3, "once", 0.4, 0.5]
    clock.close()
    sim.run_until(1.0)
    assert len(ticks) == 6


def test_liveliness_join_and_crash():
    sim = Simulation()
    (watcher, _), (node, _) = sim.node(), sim.node()
    node.declare_alive("smc/m/alive/vehicle-sim/0")
    events = []
    watcher.watch_alive("smc/m/alive/**", lambda k, alive: events.append((k, alive)))
    sim.run_until(0.0)
    assert events == [("smc/m/alive/vehicle-sim/0", True)]  # history
    node.close()
    sim.run_until(0.1)
    assert events[-1] == ("smc/m/alive/vehicle-sim/0", False)


def test_invalid_bytes_are_dropped_not_raised():
    sim = Simulation()
    (a, _), (b, _) = sim.node(), sim.node()
    got = []
    b.subscribe("smc/m/**", Look, lambda k, m: got.append(m))
    a.publish_raw("smc/m/x", b"\x00garbage")
    a.publish("smc/m/x", look(1))
    sim.run_until(1.0)
    assert [m.seq for m in got] == [1]
    assert b.codec.rejected["Look"] == 1
