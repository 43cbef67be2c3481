"""Mission runs of a service process, one after another (smc.launch.node.MissionRun, over
one local Zenoh session, no router): a start begins a run, the end or a stop ends it, both
gated like any input; the next run takes only a later start and restores none of the last
run's checkpoints. The station's side of a stop, and the recorder's log: a segment per
mission run, rotated and bounded, read back run by run (our reader and mcap's own)."""

from __future__ import annotations

import argparse
import logging
import subprocess
import sys
import threading
import time

import msgspec
import pytest
from mcap.reader import make_reader

from smc import scenario as scenarios
from smc.launch import node, security
from smc.launch.station import Station
from smc.messages import Health, MissionStart, MissionStop, VehicleState
from smc.mission import Mission
from smc.runtime import roles
from smc.runtime import zenoh_bus as zb
from smc.runtime.bus import Keys
from smc.runtime.event_loop import EventLoop
from smc.runtime.inproc import Simulation
from smc.runtime.service import Context, Service
from smc_services.recorder import BETWEEN, EARLY_MAX, LOG_FULL, Recorder
from smc_services.recorder.mcap_log import (
    McapSink,
    log_segments,
    read_log,
    read_mcap,
    run_segments,
)

SC = scenarios.load("bimodal")
MISSION = Mission.from_scenario(SC)
KEYS = Keys("m")
LOG = logging.getLogger("test.runs")


class Probe(Service):
    """A service that says what happened to it; done with an ended mission when told."""

    role = "coordinator"

    def __init__(self, ctx: Context):
        super().__init__(ctx)
        self.calls: list[str] = []
        self.done = True
        self.restored = None

    def start(self) -> None:
        self.calls.append("start")
        self.restored = self.ctx.restore()
        self.ctx.checkpoint({"n": 1})

    def finished(self) -> bool:
        return self.done

    def stop(self) -> None:
        self.calls.append("stop")


class Harness:
    """A loop, a publisher and a liveliness watcher on the session; runs made on it."""

    def __init__(self, session, tmp_path):
        self.session, self.loop, self.wake = session, EventLoop(), threading.Event()
        self.args = argparse.Namespace(id=0, mission="m", log=None, state=str(tmp_path))
        self.pub = zb.ZenohBus(session, self.loop)
        self.alive: list[bool] = []
        self.pub.watch_alive(KEYS.alive("coordinator", 0), lambda _k, a: self.alive.append(a))
        self.runs: list[node.MissionRun] = []

    def run(self, after: float | None = None) -> node.MissionRun:
        r = node.MissionRun(Probe, self.session, self.loop, self.args, MISSION, KEYS, LOG,
                            after=after, wake=self.wake)
        self.runs.append(r)
        return r

    def spin(self, seconds: float, until=lambda: False) -> None:
        """Run the loop for `seconds` of wall time, or until `until()` holds."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline and not until():
            self.wake.clear()
            threading.Timer(0.05, self.wake.set).start()
            self.loop.run(self.wake)
        self.wake.clear()

    def close(self) -> None:
        for r in self.runs:
            if not r.closed:
                r.close(0.5, final=True)
        self.pub.close()


@pytest.fixture
def harness(peer_session, tmp_path):
    h = Harness(peer_session, tmp_path)
    yield h
    h.close()


def _start(wall_start: float, duration: float = 100.0) -> MissionStart:
    return MissionStart(mission="m", wall_start=wall_start, speed=10.0, duration=duration)


def test_a_run_begins_at_its_start_ends_at_its_stop_and_gates_both(harness):
    h = harness
    run = h.run()
    start = _start(time.time() + 0.2)
    for again in (start, start, msgspec.structs.replace(start, wall_start=start.wall_start + 9)):
        h.pub.publish(KEYS.start(), again)  # its own again (the station's answer): silent
        h.spin(0.05)  # (a start waits in a mailbox of one: the newest)
    h.spin(3.0, until=lambda: run.started)
    assert run.started and run.service.calls == ["start"]
    assert run.ctx.run == start.wall_start and run.ctx.duration == 100.0
    h.pub.publish(KEYS.stop(), MissionStop(mission="m", wall_start=start.wall_start + 1, t=1.0))
    h.pub.publish(KEYS.stop(), MissionStop(mission="m", wall_start=start.wall_start, t=1e6))
    h.pub.publish_raw(KEYS.stop(), msgspec.msgpack.encode({"type": "mission_stop/1"}))
    h.spin(0.3)
    assert not run.ended  # none of those ended it, and none crashed it
    assert run.ctx.rejections.by_reason() == {
        "MissionStart: another start while one runs": 1,
        "MissionStop: for another start": 1, "MissionStop: stamped in the future": 1}
    assert run.service.report_health.counts()["MissionStop: not a valid message"] == 1

    t = run.clock.now()
    h.pub.publish(KEYS.stop(), MissionStop(mission="m", wall_start=start.wall_start, t=t))
    h.spin(3.0, until=lambda: run.over)
    h.spin(0.2)
    assert run.over and run.ended and run.ctx.end == pytest.approx(t)
    assert h.alive == [True, False]  # the token withdrawn at the end
    run.close(1.0, final=False)
    assert run.service.calls == ["start", "stop"]


def test_the_next_run_takes_only_a_later_start_and_restores_none_of_the_last(harness):
    h = harness
    first = h.run()
    start = _start(time.time() + 0.1, duration=1.0)  # 0.1 s of wall time at x10
    h.pub.publish(KEYS.start(), start)
    h.spin(5.0, until=lambda: first.over)
    assert first.over and first.ctx.end == 1.0  # ended by its duration
    first.close(1.0, final=False)
    assert first.service.restored is None

    nxt = h.run(after=first.taken)
    h.pub.publish(KEYS.start(), start)  # the last run's start, answered again: silent
    h.pub.publish(KEYS.stop(), MissionStop(mission="m", wall_start=start.wall_start, t=0.5))
    h.spin(0.1)
    h.pub.publish(KEYS.start(), _start(start.wall_start - 5.0))
    h.spin(0.3)
    assert nxt.start_msg is None
    assert nxt.ctx.rejections.by_reason() == {"MissionStart: older than the last mission's": 1}
    later = _start(time.time() + 0.1)
    h.pub.publish(KEYS.start(), later)
    h.spin(3.0, until=lambda: nxt.started)
    assert nxt.taken == later.wall_start and nxt.service.calls == ["start"]
    assert nxt.service.restored is None  # the first run's checkpoint is not this run's

    joiner = h.run()  # a restarted process: a late joiner of the running mission
    h.pub.publish(KEYS.start(), later)
    h.spin(3.0, until=lambda: joiner.started)
    assert joiner.service.restored is not None and joiner.service.restored.data == {"n": 1}


def test_the_token_goes_at_the_end_and_the_run_waits_until_the_service_is_done(harness):
    h = harness
    run = h.run()
    run.service.done = False  # a vehicle still flying home
    h.pub.publish(KEYS.start(), _start(time.time() + 0.1, duration=1.0))
    h.spin(3.0, until=lambda: run.ended)
    h.spin(0.3)
    assert run.ended and not run.over and h.alive == [True, False]
    run.service.done = True  # landed
    h.spin(3.0, until=lambda: run.over)
    assert run.over


def test_a_stop_before_time_0_ends_the_run_without_starting_the_service(harness):
    h = harness
    run = h.run()
    start = _start(time.time() + 0.4)
    h.pub.publish(KEYS.start(), start)
    h.spin(0.15)
    h.pub.publish(KEYS.stop(), MissionStop(mission="m", wall_start=start.wall_start, t=0.0))
    h.spin(3.0, until=lambda: run.over)
    h.spin(0.5)  # past time 0
    assert run.over and not run.started and run.service.calls == []


# -- the station's side ----------------------------------------------------------------------
def test_a_stopped_station_answers_no_more():
    sim = Simulation(0, delay=0.01)
    wall = [1000.0]
    station = Station(sim.node()[0], "m", wall=lambda: wall[0])  # `smc start`'s
    stopper = Station(sim.node()[0], "m", wall=lambda: wall[0])  # `smc stop`'s
    vehicle, _ = sim.node()
    vehicle.declare_alive(KEYS.alive("vehicle-sim", 0))
    station.start_mission(speed=20.0, duration=300.0)
    stopper.ask_started()
    sim.run_until(0.1)
    assert stopper.running is not None and stopper.running.wall_start == station.wall_start
    marks = stopper.present()
    assert marks == {KEYS.alive("vehicle-sim", 0): 0}

    wall[0] += 0.5 + 2.0  # 40 s of mission at x20
    rogue, _ = sim.node()
    rogue.publish(KEYS.stop(), MissionStop(mission="m", wall_start=999.0, t=1.0))
    sim.run_until(0.2)
    assert station.stopped is None  # not its stop
    sent = stopper.stop_mission(stopper.running)
    sim.run_until(0.3)
    assert sent.t == 40.0 and station.stopped == sent  # `smc start` returns
    stopper.running = None
    stopper.ask_started()
    sim.run_until(0.4)
    assert stopper.running is None  # a stopped mission is not running: a new start may
    assert stopper.left(marks) == set()
    vehicle.close()
    sim.run_until(0.5)
    assert stopper.left(marks) == set(marks)


def test_only_the_station_may_put_the_stop():
    rules = security.access_control("m", 2)["rules"]
    putting = {r["id"] for r in rules if KEYS.stop() in r["key_exprs"] and "put" in r["messages"]}
    assert putting == {"station/put"}
    assert KEYS.stop() in roles.role("station").publishes(KEYS, 0)


# -- the recorder's log ------------------------------------------------------------------------
def _state(t: float, v: int = 0, mode: str = "tracking") -> VehicleState:
    return VehicleState(vehicle=v, t=t, x=100.0, y=100.0, z=50.0, heading=0.0, speed=8.0,
                        turn_rate=0.0, mode=mode)


def _key(v: int = 0) -> str:
    return KEYS.state(v)


def test_segments_rotate_past_their_size_and_the_log_stays_within_its_bound(tmp_path):
    log = tmp_path / "mission.mcap"
    sink = McapSink(log, SC, "m", run=1.5, max_segment=60_000, max_log=250_000)
    written = [t for t in range(5000) if sink.write(float(t), _key(), _state(float(t)))]
    sink.close()
    segments = log_segments(log)
    assert len(segments) >= 3 and segments == sink.segments
    assert sum(p.stat().st_size for p in segments) <= 250_000
    assert 0 < len(written) < 5000 and sink.dropped == 5000 - len(written)
    assert written == list(range(len(written)))  # nothing dropped before the log was full
    _, messages = read_log(log)
    assert [m.t for _, _, m in messages] == [float(t) for t in written]
    for p in segments:  # each a whole MCAP file by mcap's own reader, with its run
        with open(p, "rb") as f:
            reader = make_reader(f)
            assert reader.get_summary().statistics.message_count > 0
            meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta["mission"]["run"] == "1.5" and p.stat().st_size <= 60_000 + 20_000


def test_read_log_takes_the_segments_of_one_mission_run(tmp_path):
    log = tmp_path / "mission.mcap"
    # run 1, then a restart of its recorder; run 2, then its segment grown full
    for run, ts in ((1.0, (0.0, 1.0)), (1.0, (2.0,)), (2.0, (0.0, 5.0)), (2.0, (6.0,))):
        sink = McapSink(log, SC, "m", run=run)
        for t in ts:
            sink.write(t, _key(), _state(t))
        sink.close()
    names = [p.name for p in log_segments(log)]
    assert names == ["mission.mcap", "mission.1.mcap", "mission.2.mcap", "mission.3.mcap"]
    assert [m.t for _, _, m in read_log(tmp_path)[1]] == [0.0, 1.0, 2.0]
    assert [m.t for _, _, m in read_log(log)[1]] == [0.0, 1.0, 2.0]
    assert [m.t for _, _, m in read_log(tmp_path / "mission.2.mcap")[1]] == [0.0, 5.0, 6.0]
    assert [m.t for _, _, m in read_mcap(tmp_path / "mission.3.mcap")[1]] == [6.0]
    assert [p.name for p in run_segments(tmp_path / "mission.3.mcap")] == [
        "mission.2.mcap", "mission.3.mcap"]  # named by any of its segments
    export = _smc("export", str(tmp_path / "mission.2.mcap"), "--out", str(tmp_path / "e"))
    assert export.returncode == 0, export.stderr
    assert "and 1 more segment(s) of its mission run" in export.stdout


def _recorder(tmp_path, **options) -> tuple[Recorder, Simulation]:
    sim = Simulation(0)
    bus, clock = sim.node()
    ctx = Context(bus, clock, KEYS, MISSION, options={"path": tmp_path / "mission.mcap",
                                                        **options}, log=LOG)
    return Recorder(ctx), sim


def test_the_recorder_counts_what_its_bound_drops_and_reports_it(tmp_path):
    rec, sim = _recorder(tmp_path, max_log_mb=0.05)
    health: list[Health] = []
    sim.node()[0].subscribe(KEYS.health("recorder", 0), Health, lambda _k, m: health.append(m))
    rec.ctx.run = 7.0
    rec.start()
    sim.run_until(0.01)
    for i in range(2000):
        rec.on_message(_key(), _state(i * 0.001))
    sim.run_until(2.0)
    rec.stop()
    dropped = rec.ctx.rejections.by_reason()[f"VehicleState: {LOG_FULL}"]
    assert dropped > 0 and rec.ctx.rejections.total == rec.sink.dropped  # its Health's too
    states = [m for _, _, m in read_log(tmp_path)[1] if isinstance(m, VehicleState)]
    assert len(states) == 2000 - dropped
    assert health and health[-1].rejected[f"VehicleState: {LOG_FULL}"] == dropped


def test_what_a_recorder_hears_between_missions_is_no_log(tmp_path):
    rec, _ = _recorder(tmp_path, first_run=False)
    rec.on_alive(KEYS.alive("fusion", 0), True)
    rec.on_message(_key(1), _state(80.0, 1, "landed"))  # the last mission's straggler
    rec.stop()  # no mission started in this run
    assert log_segments(tmp_path / "mission.mcap") == []
    assert rec.ctx.rejections.by_reason() == {f"VehicleState: {BETWEEN}": 1}

    nxt, _ = _recorder(tmp_path, first_run=False)
    nxt.on_message(_key(1), _state(81.0, 1, "landed"))
    start = _start(50.0)
    nxt.on_message(KEYS.start(), start)  # the next start: kept, and from its go on, all
    nxt.ctx.run = start.wall_start
    nxt.on_message(_key(0), _state(0.0))
    nxt.start()
    nxt.stop()
    assert [type(m).__name__ for _, _, m in read_log(tmp_path)[1]] == ["MissionStart",
                                                                       "VehicleState"]
    assert log_segments(tmp_path / "mission.mcap") == [tmp_path / "mission.mcap"]


def test_a_first_run_that_never_started_keeps_what_it_heard_up_to_a_bound(tmp_path):
    first, _ = _recorder(tmp_path)  # a log even so (smc run's ^C before the start)
    for _ in range(EARLY_MAX + 5):
        first.on_message(_key(), _state(0.0))
    first.stop()
    assert len(read_mcap(tmp_path / "mission.mcap")[1]) == EARLY_MAX
    assert first.ctx.rejections.total == 5


def test_smc_stop_without_a_config_or_a_router(tmp_path):
    from smc.launch.launcher import free_port

    missing = _smc("stop", "--zenoh", str(tmp_path / "none.json5"), "--mission", "m")
    assert missing.returncode == 2 and len(missing.stderr.strip().splitlines()) == 1
    assert "no such Zenoh config file" in missing.stderr
    cfg = zb.write_config(tmp_path / "c.json5", zb.client_config(f"tcp/127.0.0.1:{free_port()}"))
    down = _smc("stop", "--zenoh", str(cfg), "--mission", "m")
    assert down.returncode == 3 and "no Zenoh session" in down.stderr, down.stderr
    assert "Traceback" not in down.stderr


def _smc(*args):
    return subprocess.run([sys.executable, "-m", "smc.app.cli", *args], capture_output=True,
                          text=True, timeout=120, stdin=subprocess.DEVNULL)


def test_a_niced_role_lowers_its_priority_once_and_runs_on_where_that_is_refused(
        monkeypatch, caplog):
    """The viewer's nice 10 (roles.Role.nice): taken from the launcher's priority; kept
    where the process already has it (a systemd unit's Nice=, `nice -n`); a refusal (the
    unit's seccomp filter denies setpriority, EPERM) is a warning, not a dead service."""
    probe = ("import logging, os; from smc.launch import node; "
             "node.lower_priority(10, logging.getLogger()); "
             "print(os.getpriority(os.PRIO_PROCESS, 0))")
    for prefix, want in (([], 10), (["nice", "-n", "12"], 12), (["nice", "-n", "3"], 13)):
        out = subprocess.run([*prefix, sys.executable, "-c", probe], capture_output=True,
                             text=True, timeout=60, check=True).stdout
        assert int(out) == want, (prefix, out)

    def refused(n):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(node.os, "getpriority", lambda which, who: 0)
    monkeypatch.setattr(node.os, "nice", refused)
    with caplog.at_level(logging.INFO):
        node.lower_priority(10, LOG)
    assert "left at nice 0" in caplog.text and "Operation not permitted" in caplog.text
