"""Looks made while a vehicle's datalink is down reach fusion once it is back: the sensor's
look key is published with history (Bus.declare_publisher, Zenoh's advanced publisher),
fusion subscribes with recovery (the advanced subscriber), and fusion fuses each look
once, however late and in whatever order it comes (FusedSeqs).

Over Zenoh: a ground router and a vehicle router linked to it on loopback, a sensor's
looks (each with its copies, as the atr-sensor sends them) published on the vehicle's
router, fusion's subscription on the ground's; the vehicle router frozen (SIGSTOP: its
link says nothing, as a datalink gone) for PARTITION s while looks go on, then continued:
every sample said meanwhile arrives after it, once, in the order it was said, and the
time the replay took is measured. A plain subscription beside it loses them."""

import signal
import threading
import time
from contextlib import ExitStack, contextmanager
from pathlib import Path

import pytest

from smc import scenario
from smc.launch.processes import Launch, free_port, wait_port
from smc.messages import Detection, Look
from smc.mission import Mission
from smc.runtime import zenoh_bus as zb
from smc.runtime.bus import Keys
from smc.runtime.event_loop import EventLoop
from smc.runtime.inproc import Simulation
from smc.runtime.service import Context
from smc_services.fusion import Fusion
from smc_services.fusion.fused_seqs import FusedSeqs

KEYS = Keys("recovery")
PERIOD = 0.1  # s of wall time between looks
REPEATS = 2  # each look again with the next two, as the atr-sensor sends them
PARTITION = 4.0  # s the vehicle router is frozen
LEASE_MS = 2000  # every link's: a silent link is closed after it


# -- fusion's record of fused looks -----------------------------------------------------------
def test_a_late_look_is_fused_once_even_older_than_looks_fused_since():
    seen = FusedSeqs(span=100)
    assert all(seen.add(q) for q in range(10))
    assert all(seen.add(q) for q in range(30, 40))  # 10..29 missing: a partition
    assert not seen.add(35) and not seen.add(3)  # copies
    assert seen.floor == 9 and seen.above == set(range(30, 40))
    assert all(seen.add(q) for q in range(10, 30))  # replayed, older than 30..39
    assert seen.floor == 39 and not seen.above
    assert not any(seen.add(q) for q in range(40))  # and each once


def test_a_look_lost_for_good_is_given_up_after_the_span_and_the_record_stays_small():
    seen = FusedSeqs(span=20)
    for q in [*range(5), *range(6, 60)]:  # 5 never comes
        seen.add(q)
    assert seen.floor == 59 and not seen.above  # 5 given up once 26 came
    assert not seen.add(5)  # too old to tell: not fused
    seen.add(100)
    assert seen.floor == 80 and seen.above == {100}
    again = FusedSeqs.from_state(20, seen.state())  # a checkpoint's round trip
    assert (again.floor, again.above) == (seen.floor, seen.above) and list(again) == list(seen)
    with pytest.raises((KeyError, TypeError, ValueError)):
        FusedSeqs.from_state(20, [1, 2, 3])  # a record of before: not one


def test_fusion_fuses_a_replayed_look_once_whatever_its_order():
    """A vehicle's looks 10..29 withheld (its link down), then delivered after 30..39, with
    copies of some: each fused once; the tracks are those of the looks in seq order, up
    to rounding (least squares, sums of LLRs: no look's time or order enters)."""
    late = [*range(10), *range(30, 40), *range(10, 30), 35, 12, 3]
    in_order = sorted(set(late))
    a, b = fused(late), fused(in_order)
    assert a.looks == b.looks == 40 and a.duplicates == 3 and b.duplicates == 0
    assert a.late == 20 and b.late == 0
    assert a.seen[0].floor == 39 and not a.seen[0].above
    assert len(a.tracker.tracks) == len(b.tracker.tracks) == 1
    ta, tb = a.tracker.tracks[0], b.tracker.tracks[0]
    assert (ta.detections, ta.looks, ta.status) == (tb.detections, tb.looks, tb.status)
    assert ta.x == pytest.approx(tb.x, abs=1e-9) and ta.P == pytest.approx(tb.P, abs=1e-9)
    assert ta.llr == pytest.approx(tb.llr, abs=1e-9)


def fused(seqs: list[int]) -> Fusion:
    """A fusion on the in-process bus, given vehicle 0's looks of `seqs` in that order:
    footprints along a line over a target at (100, 100), seen in every other look."""
    mission = Mission.from_scenario(scenario.load("search"), vehicles=1)
    sim = Simulation()
    bus, clock = sim.node()
    fusion = Fusion(Context(bus, clock, KEYS, mission, ident=0))
    sensor, _ = sim.node()
    sim.schedule(0.0, fusion.start)
    for k, q in enumerate(seqs):
        x = 80.0 + q  # look q at 80 + q: the target inside the footprint for q in 0..40
        dets = [Detection(x=100.0 + 0.1 * (q % 7), y=100.0 - 0.1 * (q % 5),
                          adversarial=q % 3 == 0)] if q % 2 == 0 else []
        sim.schedule(1.0 + 0.01 * k, sensor.publish, KEYS.look(0), Look(
            vehicle=0, seq=q, t=1.0 + 0.01 * q, x=x, y=100.0, radius=25.0, detections=dets))
    sim.run_until(2.0)
    return fusion


# -- over Zenoh: a datalink down and back -------------------------------------------------------
@pytest.mark.zenoh
def test_the_looks_of_a_partition_are_replayed_from_the_vehicle_once_in_order(tmp_path):
    ground_port, vehicle_port = free_port(), free_port()
    lease = {"transport": {"link": {"tx": {"lease": LEASE_MS}}}}
    ground_cfg = zb.router_config(f"tcp/127.0.0.1:{ground_port}", **lease)
    vehicle_cfg = zb.router_config(  # links to the ground, and again once the link is back
        f"tcp/127.0.0.1:{vehicle_port}", connect={
            "endpoints": [f"tcp/127.0.0.1:{ground_port}"], "timeout_ms": -1,
            "exit_on_failure": False, "retry": {
                "period_init_ms": 500, "period_max_ms": 500, "period_increase_factor": 1.0}},
        **lease)
    with routers({"ground": ground_cfg, "vehicle": vehicle_cfg}, tmp_path) as procs, \
            ExitStack() as stack:
        sensor = stack.enter_context(bus_on(vehicle_port))
        fusion = stack.enter_context(bus_on(ground_port))
        recovered: list[tuple[float, Look]] = []
        plain: list[Look] = []
        fusion.subscribe(KEYS.look(), Look, lambda k, m: recovered.append((time.monotonic(),
                                                                            m)), recover=True)
        fusion.subscribe(KEYS.look(), Look, lambda k, m: plain.append(m))
        sensor.declare_publisher(KEYS.look(0), history=1000)
        said: list[tuple[float, Look]] = []  # (wall time, look), every copy, in order

        def look(seq: int) -> None:
            new = Look(vehicle=0, seq=seq, t=seq * PERIOD, x=100.0, y=100.0, radius=25.0,
                       detections=[])
            for m in [*recent, new]:
                said.append((time.monotonic(), m))
                sensor.publish(KEYS.look(0), m)
            recent.append(new)
            del recent[:-REPEATS]

        recent: list[Look] = []
        seq = 0
        deadline = time.monotonic() + 10
        while not recovered and time.monotonic() < deadline:  # until the link carries
            look(seq := seq + 1)
            time.sleep(PERIOD)
        assert recovered, "the linked routers carried nothing within 10 s"
        for _ in range(round(1.0 / PERIOD)):
            look(seq := seq + 1)
            time.sleep(PERIOD)
        procs["vehicle"].send_signal(signal.SIGSTOP)
        t_stop = time.monotonic()
        while time.monotonic() < t_stop + PARTITION:
            look(seq := seq + 1)
            time.sleep(PERIOD)
        procs["vehicle"].send_signal(signal.SIGCONT)
        t_cont = time.monotonic()
        for _ in range(round(2.0 / PERIOD)):
            look(seq := seq + 1)
            time.sleep(PERIOD)
        wait_for(lambda: len(recovered) >= len(said), 8.0)
    during = [m for t, m in said if t_stop <= t < t_cont]
    got = [m for _, m in recovered]
    assert len(during) >= 3 * (PARTITION / PERIOD) * 0.5, "the partition said too little"
    # every sample said once the link carried, once each, in the order said: the advanced
    # subscriber's. (Before its first sample came, the link was still forming: there a
    # copy of a look may be lost to the history query's start-up race, CI 2026-12-20 lost
    # one of 213, the look itself came; those must still come in order, at most once.)
    t_first = recovered[0][0]
    after = [m for t, m in said if t > t_first]
    assert len(after) > len(during) and got[len(got) - len(after):] == after, \
        (len(got), len(after), len(said))
    rest = iter([m for _, m in said])
    assert all(any(m == s for s in rest) for m in got), "a sample twice or out of order"
    # ... where a plain subscription lost what was said during the partition
    assert len([m for m in during if m in plain]) < len(during) / 2
    tail = zip([t for t, _ in said if t > t_first], recovered[len(got) - len(after):],
               strict=True)  # each sample said after the first came, and its arrival
    replay = [t_got - t_cont for t_said, (t_got, _) in tail
              if t_stop <= t_said < t_cont]  # how long after the link returned each came
    first, done = min(replay), max(replay)
    # fusion's record: each look once, copies and all
    seen = FusedSeqs(span=1000)
    fused = [m.seq for m in got if seen.add(m.seq)]
    assert fused == sorted(set(fused)) == list(range(1, seq + 1))
    print(f"\n{len(during)} samples said during a {PARTITION:g} s partition (lease "
          f"{LEASE_MS} ms): the first arrived {first:.2f} s after the link was back, the "
          f"last {done:.2f} s; {len(plain)} of {len(said)} reached a plain subscriber")
    assert done < 5.0


@contextmanager
def bus_on(port: int):
    """A ZenohBus of a client of the router on `port`, its loop on a thread of its own."""
    session = zb.open_session(zb.client_config(
        f"tcp/127.0.0.1:{port}", transport={"link": {"tx": {"lease": LEASE_MS}}}))
    loop, stop = EventLoop(), threading.Event()
    bus = zb.ZenohBus(session, loop)
    thread = threading.Thread(target=loop.run, args=(stop,), daemon=True)
    thread.start()
    try:
        yield bus
    finally:
        stop.set()
        thread.join(5)
        bus.close()
        session.close()


@contextmanager
def routers(configs: dict[str, dict], dir: Path):
    """Each config's router as its own process (smc.launch.router, spawned and stopped as
    a mission's are: logs/NAME.log); yields {name: Popen} once all listen, and stops every
    one on leaving, a frozen one continued first."""
    launch = Launch(dir, dir / "none.toml", KEYS.mission, 0, 1.0, 0.0)
    try:
        for name, cfg in configs.items():
            path = zb.write_config(dir / f"{name}.json5", cfg)
            launch.spawn(name, ["-m", "smc.launch.router", "--config", str(path)], "router")
        for name, cfg in configs.items():
            wait_port(int(cfg["listen"]["endpoints"][0].rsplit(":", 1)[1]), launch.procs[name])
        yield {name: p.popen for name, p in launch.procs.items()}
    finally:
        for p in launch.procs.values():
            if p.popen.poll() is None:
                p.popen.send_signal(signal.SIGCONT)
        launch.stop_all()


def wait_for(cond, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not cond() and time.monotonic() < deadline:
        time.sleep(0.02)
    return cond()
