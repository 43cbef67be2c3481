"""Missions back to back on one deployment (real processes over Zenoh on loopback): the
services started one by one, as systemd does; `smc start`, then `smc stop` ends the first
mission (vehicles come home and land), and `smc start` flies a second one against the same
running services. The log holds one segment per mission, each mission's data in its own,
and the second mission restores none of the first's checkpoints."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from foxglove_client import listen
from mcap.reader import make_reader

from smc.launch.launcher import free_port, wait_port
from smc.messages import (
    Health,
    MissionStart,
    MissionStop,
    TrajectoryCommand,
    TruePose,
    VehicleState,
)
from smc.runtime import zenoh_bus as zb
from smc.runtime.event_loop import EventLoop
from smc_services.recorder.mcap_log import log_segments, read_log, read_mcap

SERVICES = [("recorder", 0), ("fusion", 0), ("coordinator", 0), ("viewer", 0),
            ("vehicle-sim", 0), ("atr-sensor", 0), ("vehicle-sim", 1),
            ("atr-sensor", 1)]  # bimodal: 2 vehicles; the viewer, as a ground station runs it
MODULES = {"recorder": "smc_services.recorder", "fusion": "smc_services.fusion",
           "coordinator": "smc_services.coordinator", "vehicle-sim": "smc_services.vehicle_sim",
           "atr-sensor": "smc_services.atr_sensor", "viewer": "smc_services.viewer"}


class Deployment:
    """A router and every service as its own process (own session, own process group);
    `close` ends them all, SIGTERM then SIGKILL of the group, also after a failure."""

    def __init__(self, tmp: Path, mission: str):
        self.tmp, self.mission = tmp, mission
        self.port = free_port()
        self.config = zb.write_config(tmp / "client.json5",
                                      zb.client_config(f"tcp/127.0.0.1:{self.port}"))
        self.log = tmp / "log" / "mission.mcap"
        self.viewer = free_port()
        self.procs: dict[str, subprocess.Popen] = {}

    def spawn(self, name: str, argv: list[str]) -> subprocess.Popen:
        with open(self.tmp / f"{name}.log", "wb") as f:
            p = subprocess.Popen([sys.executable, *argv], stdout=f, stderr=subprocess.STDOUT,
                                 stdin=subprocess.DEVNULL, start_new_session=True)
        self.procs[name] = p
        return p

    def up(self) -> None:
        router = self.spawn("router", ["-m", "smc.launch.router", "--listen",
                                       f"tcp/127.0.0.1:{self.port}"])
        wait_port(self.port, _Proc(router, self.tmp / "router.log"))
        for role, i in SERVICES:
            argv = ["-m", MODULES[role], "--scenario", "bimodal", "--zenoh", str(self.config),
                    "--mission", self.mission, "--id", str(i), "--state", str(self.tmp / "state")]
            if role == "recorder":
                argv += ["--log", str(self.log)]
            if role == "viewer":
                argv += ["--port", str(self.viewer)]
            self.spawn(_name(role, i), argv)

    def smc(self, *args, timeout=120) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "smc.app.cli", *args], capture_output=True,
                              text=True, timeout=timeout, stdin=subprocess.DEVNULL)

    def start(self, *args) -> subprocess.Popen:
        p = subprocess.Popen(
            [sys.executable, "-m", "smc.app.cli", "start", "--scenario", "bimodal", "--zenoh",
             str(self.config), "--mission", self.mission, "--timeout", "120", *args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL,
            start_new_session=True)
        self.procs[f"start-{len(self.procs)}"] = p
        return p

    def text(self, name: str) -> str:
        path = self.tmp / f"{name}.log"
        return path.read_text() if path.exists() else ""

    def wait_log(self, name: str, words: str, count: int = 1, timeout: float = 120.0) -> None:
        deadline = time.monotonic() + timeout
        while self.text(name).count(words) < count:
            dead = [n for n, p in self.procs.items() if p.poll() is not None
                    and not n.startswith("start")]
            assert not dead, f"exited: {dead}: {self.text(dead[0])[-2000:]}"
            assert time.monotonic() < deadline, f"{name}: no {words!r} ({count}) in " \
                f"{timeout:g} s: {self.text(name)[-2000:]}"
            time.sleep(0.1)

    def close(self) -> dict[str, int]:
        """SIGTERM every group, services before the router; SIGKILL what is left."""
        order = [n for n in self.procs if n != "router"] + ["router"]
        for n in order:
            if n in self.procs and self.procs[n].poll() is None:
                _signal_group(self.procs[n], signal.SIGTERM)
        codes = {}
        for n in order:
            p = self.procs.get(n)
            if p is None:
                continue
            try:
                codes[n] = p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                _signal_group(p, signal.SIGKILL)
                codes[n] = p.wait()
        return codes


class _Proc:  # what wait_port looks at
    def __init__(self, popen, log):
        self.popen, self.log = popen, log


def _name(role: str, i: int) -> str:
    return f"{role}-{i}" if role in ("vehicle-sim", "atr-sensor") else role


def _signal_group(p: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(p.pid, sig)
    except ProcessLookupError:
        pass


@pytest.mark.zenoh
@pytest.mark.timeout(240)
def test_stop_then_start_again_flies_a_second_mission_on_the_same_services(tmp_path):
    d = Deployment(tmp_path, "life")
    try:
        d.up()
        first = d.start("--speed", "20", "--duration", "300")
        d.wait_log("coordinator", "mission life starts")
        forge(d, MissionStop(mission="life", wall_start=1.0, t=5.0))  # untrusted, like all
        time.sleep(0.5)
        stopped = d.smc("stop", "--zenoh", str(d.config), "--mission", "life")
        assert stopped.returncode == 0, stopped.stderr
        assert "mission life stopped at t=" in stopped.stdout
        out, err = first.communicate(timeout=30)  # the first `smc start` returns
        assert first.returncode == 0, err
        assert "mission life stopped at t=" in out
        again = d.smc("stop", "--zenoh", str(d.config), "--mission", "life")
        assert again.returncode == 1, again.stderr
        lines = again.stderr.strip().splitlines()
        assert len(lines) == 1 and "mission life is not running" in lines[0], again.stderr
        # the next start waits until every service is done with the first (landed) and
        # ready again, then flies a mission of its own to its end; a Foxglove client of
        # the viewer, which serves one mission run after another on its one port, watches
        watching = {}
        watcher = threading.Thread(target=lambda: watching.update(got=listen(
            f"ws://127.0.0.1:{d.viewer}", 12.0)))
        watcher.start()
        second = d.start("--speed", "20", "--duration", "20")
        out, err = second.communicate(timeout=120)
        watcher.join()
        assert second.returncode == 0, err
        assert "mission life started" in out
        d.wait_log("recorder", "mission over", count=2)  # the second's vehicles landed too
        for i in (0, 1):
            d.wait_log(f"vehicle-sim-{i}", "mission over", count=2)
    finally:
        codes = d.close()
    assert codes == {n: 0 for n in codes}, {n: d.text(n)[-1500:] for n, c in codes.items()
                                            if c != 0 and not n.startswith("start")}
    for name in ("coordinator", "vehicle-sim-0", "vehicle-sim-1", "recorder", "viewer"):
        text = d.text(name)
        assert "Traceback" not in text, text[-2000:]
        assert text.count("mission life starts") == 2, text[-2000:]
    for i in (0, 1):  # the second mission flew from the start pose: no checkpoint restored
        assert "restored" not in d.text(f"vehicle-sim-{i}")
    assert "restored" not in d.text("coordinator")

    segments = log_segments(d.log)
    assert [p.name for p in segments] == ["mission.mcap", "mission.1.mcap"]
    _, one = read_log(d.log)
    _, two = read_log(segments[1])
    assert [m for _, _, m in one] == [m for _, _, m in read_mcap(segments[0])[1]]
    starts = [{m.wall_start for _, _, m in run if isinstance(m, MissionStart)}
              for run in (one, two)]
    assert len(starts[0] | starts[1]) == 2  # each segment its own mission's start
    second_start = min(starts[1])  # the viewer drew the second mission's vehicles
    poses = [ns for ns, m in watching["got"].of("/vehicles/poses")
             if ns >= second_start * 1e9 and len(m.poses) == 2]
    assert len(poses) >= 5, watching["got"].topics()
    stop = [m for _, _, m in one if isinstance(m, MissionStop) and m.wall_start != 1.0]
    assert stop and stop[0].wall_start in starts[0] and 5.0 < stop[0].t < 300.0
    counted = {h.role for _, _, h in one if isinstance(h, Health)
               and h.rejected.get("MissionStop: for another start")}
    assert {"vehicle-sim", "recorder"} <= counted  # the forged stop: counted, nothing ended
    assert any(k.startswith("message: not a valid") for _, _, h in one
               if isinstance(h, Health) and h.role == "recorder" for k in h.rejected)
    for run, end in ((one, stop[0].t), (two, 20.0)):
        for v in (0, 1):
            states = [m for _, _, m in run if isinstance(m, VehicleState) and m.vehicle == v]
            assert states[0].t < 5.0  # from the mission's start (on loaded cores)
            # home at the end, once told (a loaded machine may take 100 ms to tell it)
            assert [s.mode for s in states if s.t > end + 5.0][0] in ("rtl", "landing")
            assert states[-1].mode == "landed"  # home, then the segment closed
        assert {m.vehicle for _, _, m in run if isinstance(m, TrajectoryCommand)} == {0, 1}
    poses = [m for _, _, m in two if isinstance(m, TruePose) and m.t < 1.0]
    assert poses  # the second mission's vehicles fly from the start again

    for seg, messages in zip(segments, (one, two), strict=True):  # mcap's own reader
        with open(seg, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            assert summary is not None and summary.statistics is not None  # closed cleanly
            meta = {m.name: m.metadata for m in reader.iter_metadata()}
            ours = sum(1 for _, schema, _ in _topics(reader) if schema.startswith("smc.")
                       and schema != "smc.AliveEvent" and not schema.startswith("smc.view."))
        assert meta["mission"]["mission"] == "life" and meta["mission"]["run"]
        assert ours == len(messages)
    runs = {_meta(seg)["run"] for seg in segments}
    assert len(runs) == 2


def forge(d: Deployment, stop: MissionStop) -> None:
    """A plain client puts a stop stamped for another start, and bytes that are none."""
    with zb.open_session(zb.client_config(f"tcp/127.0.0.1:{d.port}")) as session:
        bus = zb.ZenohBus(session, EventLoop())
        time.sleep(0.3)  # its routes first
        bus.publish(f"smc/{d.mission}/mission/stop", stop)
        bus.publish_raw(f"smc/{d.mission}/mission/stop", b"\x81\xa4type\xa3bad")
        time.sleep(0.2)
        bus.close()


def _topics(reader):
    for schema, channel, _ in reader.iter_messages():
        yield channel.topic, schema.name, None


def _meta(seg: Path) -> dict:
    with open(seg, "rb") as f:
        return {m.name: m.metadata for m in make_reader(f).iter_metadata()}["mission"]
