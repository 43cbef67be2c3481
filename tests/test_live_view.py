"""The live view as Foxglove sees it: a WebSocket client written from the protocol
(tests/foxglove_client.py: subprotocol foxglove.sdk.v1, protobuf schemas decoded by the
protobuf package) against the viewer, in process and as `smc run --live`."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from foxglove_client import listen
from processes import children_of

from smc import scenario as scenarios
from smc.app.simulated import build
from smc.launch.launcher import on_the_earth
from smc.launch.processes import free_port
from smc.messages import VehicleState
from smc.mission import Mission

BIN = Path(sys.executable).parent
SPEED = 10.0
WELL_KNOWN = {"/scene/region": "foxglove.SceneUpdate", "/scene/vehicles": "foxglove.SceneUpdate",
              "/scene/targets": "foxglove.SceneUpdate", "/grid/prior": "foxglove.Grid",
              "/grid/adapted_prior": "foxglove.Grid", "/grid/coverage_deficit": "foxglove.Grid",
              "/tf": "foxglove.FrameTransforms", "/vehicles/poses": "foxglove.PosesInFrame",
              "/vehicle/0/fix": "foxglove.LocationFix", "/vehicle/1/fix": "foxglove.LocationFix"}
FT = 0.3048


@pytest.fixture(scope="module")
def live():
    """A 2-vehicle search mission on the earth, in process, paced to x10 with a viewer, and
    what a Foxglove client received from it over 4 wall seconds."""
    sc = on_the_earth(scenarios.load("search"))
    mission = Mission.from_scenario(sc, vehicles=2, duration=80)
    port = free_port()
    sm = build(mission, viewer={"port": port})
    sm.sim.pace(SPEED)
    flying = threading.Thread(target=sm.run_until, args=(80.0,), kwargs={"step": 0.5})
    flying.start()
    try:
        got = listen(f"ws://127.0.0.1:{port}", 4.0)
    finally:
        flying.join()
        sm.stop()
        sm.nodes[("viewer", 0)].service.server.close()
    return sm, mission, got


EPS = 1e-4  # s: mission time back from a log time in wall-clock ns (POSIX seconds near
# 1.8e9 carry ~2e-7 s in a float, times the speed)


def _mission_time(sm, ns: int) -> float:
    return (ns / 1e9 - sm.sim.wall_start) * SPEED


def test_channels_are_advertised_with_well_known_schemas(live):
    _, _, got = live
    topics = got.topics()
    for topic, schema in WELL_KNOWN.items():
        assert topics.get(topic) == schema, (topic, topics)
    ch = next(c for c in got.channels.values() if c["topic"] == "/scene/vehicles")
    assert ch["encoding"] == "protobuf" and ch["schemaEncoding"] == "protobuf"
    assert topics["/mission/status"]  # JSON, plottable
    assert got.server_info is not None


def test_vehicles_are_where_their_states_say_within_one_state_period(live):
    sm, mission, got = live
    states: dict[int, list[VehicleState]] = {0: [], 1: []}
    for _, _, msg in sm.sink.messages:
        if isinstance(msg, VehicleState):
            states[msg.vehicle].append(msg)
    period = 1.0 / mission.scenario.vehicle_sim.state_rate
    poses = got.of("/vehicles/poses")
    assert len(poses) >= 10
    checked = 0
    for ns, msg in poses:
        t = _mission_time(sm, ns)
        assert msg.frame_id == "mission"
        for i, p in enumerate(msg.poses):
            # the newest state the viewer had: within one state period before t, exactly
            near = [s for s in states[i] if t - period - EPS <= s.t <= t + EPS]
            assert near, f"vehicle {i}: no state within {period} s before t={t:.2f}"
            assert any(math.isclose(p.position.x, s.x * FT, abs_tol=1e-6)
                       and math.isclose(p.position.y, s.y * FT, abs_tol=1e-6)
                       and math.isclose(p.position.z, s.z * FT, abs_tol=1e-6)
                       for s in near), (t, p.position, near)
            checked += 1
    assert checked >= 20


def test_location_fix_is_on_the_earth_where_the_vehicle_is(live):
    sm, mission, got = live
    o = mission.scenario.region.origin
    period = 1.0 / mission.scenario.vehicle_sim.state_rate
    # an independent oracle: the length of a degree of latitude and of longitude on the
    # WGS-84 ellipsoid at the origin; the region spans a few hundred feet
    phi = math.radians(o.lat)
    per_lat = 111132.92 - 559.82 * math.cos(2 * phi) + 1.175 * math.cos(4 * phi)
    per_lon = 111412.84 * math.cos(phi) - 93.5 * math.cos(3 * phi)
    fixes = got.of("/vehicle/0/fix")
    assert len(fixes) >= 10
    for ns, fix in fixes:
        t = _mission_time(sm, ns)
        near = [m for _, _, m in sm.sink.messages if isinstance(m, VehicleState)
                and m.vehicle == 0 and t - period - EPS <= m.t <= t + EPS]
        # rotation 0: +x east, +y north; within 2 cm (the flat oracle's own error over
        # 100 m is ~1 cm; a state period of flight is ~30 cm)
        assert any(abs((fix.latitude - o.lat) * per_lat - s.y * FT) < 0.02
                   and abs((fix.longitude - o.lon) * per_lon - s.x * FT) < 0.02
                   and abs(fix.altitude - (o.alt + s.z * FT)) < 0.02 for s in near), t


def test_scene_grids_and_status_decode(live):
    _, mission, got = live
    _, scene = got.of("/scene/vehicles")[-1]
    ids = {e.id for e in scene.entities}
    assert {"vehicle/0", "vehicle/1"} <= ids
    v0 = next(e for e in scene.entities if e.id == "vehicle/0")
    assert v0.arrows and v0.texts and len(v0.lines) >= 2  # trail, command
    assert v0.cylinders  # the camera footprints
    _, region = got.of("/scene/region")[-1]
    assert {"region", "fence"} <= {e.id for e in region.entities}
    nx, ny = mission.grid.shape
    for topic in ("/grid/prior", "/grid/adapted_prior", "/grid/coverage_deficit"):
        _, grid = got.of(topic)[-1]
        assert grid.column_count == nx and len(grid.data) == 4 * nx * ny
        assert grid.fields[0].name == "value"
    _, targets = got.of("/scene/targets")[-1]
    truth = [e for e in targets.entities if e.id.startswith("truth/")]
    assert len(truth) == mission.scenario.targets.count
    _, status = got.of("/mission/status")[-1]
    assert status["live"] == 2 and status["phi"] > 0 and len(status["tracking_error"]) == 2


@pytest.mark.zenoh
def test_smc_run_live_serves_foxglove(tmp_path):
    port = free_port()
    run = subprocess.Popen(
        [str(BIN / "smc"), "run", "bimodal", "--vehicles", "1", "--speed", "5",
         "--duration", "40", "--live", str(port), "--out", str(tmp_path / "run"), "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True)
    try:
        got = listen(f"ws://127.0.0.1:{port}", 3.0, connect_timeout=60.0)
        priority = {name: (os.getpriority(os.PRIO_PROCESS, pid), os.sched_getscheduler(pid))
                    for pid, name in processes_of(tmp_path / "run")}
        out, _ = run.communicate(timeout=120)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    assert run.returncode == 0, out
    assert f"live view on ws://127.0.0.1:{port}" in out
    scenes = got.of("/scene/vehicles")
    assert scenes and any(e.id == "vehicle/0" for _, s in scenes for e in s.entities)
    assert got.of("/vehicles/poses") and got.of("/grid/coverage_deficit")
    assert (tmp_path / "run" / "logs" / "viewer.log").exists()
    assert not children_of(tmp_path / "run")  # the viewer stopped with the rest
    # the viewer draws below the flight's priority, at nice 10 under the normal policy (so
    # that it keeps up with what the router sends it: smc_services.viewer); every other
    # service of the mission runs as the launcher does, neither niced nor SCHED_IDLE
    nice, policy = priority.get("smc_services.viewer", (0, None))
    assert nice >= 10 and policy == os.SCHED_OTHER, priority
    ours = (os.getpriority(os.PRIO_PROCESS, 0), os.sched_getscheduler(0))
    flight = {f"smc_services.{m}" for m in ("vehicle_sim", "atr_sensor", "coordinator",
                                            "fusion", "recorder")}
    assert flight <= set(priority), priority
    assert all(priority[m] == ours for m in flight), (priority, ours)


def processes_of(out) -> list[tuple[int, str]]:
    """(pid, service module) of the services running with this output folder."""
    found = []
    for pid in children_of(out):
        try:
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        mods = [a.decode() for a in argv if a.startswith(b"smc_services.")]
        if mods:
            found.append((pid, mods[0]))
    return found


def test_a_taken_port_is_a_usage_error(tmp_path):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        done = subprocess.run(
            [str(BIN / "smc"), "sim", "bimodal", "--duration", "5", "--live", str(port),
             "--out", str(tmp_path / "x"), "--quiet"], capture_output=True, text=True,
            timeout=120, stdin=subprocess.DEVNULL)
    assert done.returncode == 2, done.stderr
    line = done.stderr.strip().splitlines()[-1]
    assert line.startswith("smc: error: viewer: cannot serve on 127.0.0.1:") and "in use" in line


def test_the_shipped_layout_is_generated_and_names_only_served_topics():
    import json
    import re

    from smc.view.layout import layout_json
    from smc.view.scene import TOPICS

    shipped = (Path(__file__).parent.parent / "deploy" / "foxglove" / "layout.json").read_text()
    assert shipped == layout_json(), \
        "regenerate: python -m smc.view.layout > deploy/foxglove/layout.json"
    served = {re.sub(r"/\d+/", "/<i>/", t) for t in TOPICS} | set(TOPICS)
    named = set(re.findall(r'"(/[a-z_]+(?:/[a-z0-9_<>]+)*)', shipped))
    named = {re.sub(r"/\d+/", "/<i>/", re.sub(r"[.\[].*", "", t)) for t in named}
    assert named and named <= served, named - served
    assert json.loads(shipped)["content"]["type"] == "split"
