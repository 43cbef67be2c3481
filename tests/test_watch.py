"""The run's named warnings (smc.launch.watch) from made-up status, health and liveliness:
each condition raises its warning once while it lasts, again after it clears."""

import pytest

from smc.launch.watch import FLOOD_RATE, Watch, summary_line
from smc.messages import Health, MissionStatus
from smc.runtime import roles
from smc.runtime.bus import Keys

KEYS = Keys("watch")
N = 2


class Bus:
    """Just enough of a Bus: the watch subscribes to health."""

    def subscribe(self, keyexpr, kind, handler):
        self.handler = handler


@pytest.fixture
def watch():
    w = Watch(bus := Bus(), KEYS, N, replan_period=1.0)
    w.health = lambda role, ident, **kw: bus.handler(
        KEYS.health(role, ident), Health(role=role, ident=ident, **kw))
    return w


ALIVE = {KEYS.alive(r, i) for r, i in roles.services(N)}


def status(t, replans, live=(0, 1)):
    return MissionStatus(t=t, phi=0.1, live=list(live), altitudes=[100.0] * len(live),
                         replans=replans)


def names(ws):
    return [(w.name, w.subject) for w in ws]


def test_a_steady_mission_raises_nothing(watch):
    sts = [status(t, t) for t in range(30)]
    assert watch.check(29.5, sts, ALIVE) == []


def test_a_silent_coordinator_is_said_once_and_again_after_it_came_back(watch):
    sts = [status(t, t) for t in range(10)]
    assert names(watch.check(12.5, sts, ALIVE)) == [("coordinator silent", "coordinator")]
    assert watch.check(13.0, sts, ALIVE) == []  # still silent: said already
    sts += [status(t, t) for t in range(13, 25)]
    assert watch.check(24.5, sts, ALIVE) == []  # back
    assert names(watch.check(40.0, sts, ALIVE)) == [("coordinator silent", "coordinator")]
    assert len(watch.said) == 2 and summary_line(watch.said).startswith(
        "coordinator silent (2x, first at t=12 s)")


def test_replans_behind_over_the_window(watch):
    sts = [status(t, t // 2) for t in range(30)]  # half the replans due
    (w,) = watch.check(29.5, sts, ALIVE)
    assert w.name == "replans behind" and "10 of 20 replans" in w.detail
    sts = [status(t, t) for t in range(30)] + [status(30, 28)]  # two missed: within WARN
    assert Watch(Bus(), KEYS, N, 1.0).check(30.2, sts, ALIVE) == []


def test_a_vehicle_lost_by_its_token_or_by_the_coordinator(watch):
    sts = [status(t, t) for t in range(10)]
    gone = ALIVE - {KEYS.alive("vehicle-sim", 1)}
    assert names(watch.check(9.5, sts, gone)) == [("vehicle lost", "vehicle 1")]
    w2 = Watch(Bus(), KEYS, N, 1.0)
    sts[-1] = status(9, 9, live=[0])  # alive, but no fresh state at the coordinator
    (w,) = w2.check(9.5, sts, ALIVE)
    assert (w.name, w.subject) == ("vehicle lost", "vehicle 1") and "no fresh state" in w.detail
    assert names(Watch(Bus(), KEYS, N, 1.0).check(
        9.5, sts[:-1], ALIVE - {KEYS.alive("fusion", 0)})) == [("service down", "fusion")]


def test_a_flood_by_its_rate_and_other_rejections_by_reason(watch):
    sts = [status(t, t) for t in range(10)]
    bad = "VehicleState: not a valid message"
    watch.health("coordinator", 0, t=5.0, rejected={bad: 10})
    watch.health("coordinator", 0, t=6.0, rejected={bad: 10 + int(FLOOD_RATE) - 1})
    assert watch.check(9.5, sts, ALIVE) == []  # just below the rate
    watch.health("coordinator", 0, t=7.0, rejected={bad: 10 + 3 * int(FLOOD_RATE)})
    (w,) = watch.check(9.6, sts, ALIVE)
    assert (w.name, w.subject) == ("flood", f"coordinator: {bad}")
    watch.health("vehicle-sim", 1, t=8.0, rejected={"TrajectoryCommand: issued in the future": 1,
                                                    "MissionStart: speed beyond 1000": 1})
    got = names(watch.check(9.7, sts, ALIVE))
    assert ("rejected", "vehicle-sim-1: TrajectoryCommand: issued in the future") in got
    assert ("start refused", "vehicle-sim-1") in got


def test_a_health_report_on_another_services_key_is_not_believed(watch):
    sts = [status(t, t) for t in range(10)]
    watch._on_health(KEYS.health("fusion", 0), Health(role="coordinator", ident=0, t=1.0,
                                                      rejected={"MissionStart: x": 1}))
    assert watch.check(9.5, sts, ALIVE) == []
