"""The autopilot-bridge's logic, in process, against MAVLink messages packed and parsed by
pymavlink as they would cross the wire: the pre-flight checks and PX4's offboard sequence,
setpoints against an independent conversion (pymap3d directly), holds inside the fence
when the command goes stale, return to launch at the end, and untrusted input ignored."""

from __future__ import annotations

import math
import os

import msgspec
import numpy as np
import pymap3d
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from smc import scenario  # noqa: E402
from smc.messages import AutopilotReport, TrajectoryCommand, VehicleState  # noqa: E402
from smc.mission import Mission  # noqa: E402
from smc.runtime.bus import Keys  # noqa: E402
from smc.runtime.inproc import Simulation  # noqa: E402
from smc.runtime.service import Context  # noqa: E402
from smc_services.autopilot_bridge import AutopilotBridge  # noqa: E402
from smc_services.autopilot_bridge import setpoints as sp  # noqa: E402
from smc_services.autopilot_bridge.flavours import FLAVOURS  # noqa: E402

ORIGIN = (47.3977, 8.5456, 488.0)  # the mission frame's (0, 0, 0)
HOME = (47.3979, 8.5459, 489.5)  # the autopilot's EKF origin, a little away
PX4_OFFBOARD = 6 << 16
PX4_LOITER = (4 << 16) | (3 << 24)


def scenario_with_origin(rotation=20.0):
    sc = scenario.load("bimodal")
    o = scenario.sections.OriginSpec(lat=ORIGIN[0], lon=ORIGIN[1], alt=ORIGIN[2])
    return msgspec.structs.replace(sc, region=msgspec.structs.replace(
        sc.region, origin=o, rotation=rotation))


class FakeLink:
    """What the bridge sends, kept; what it reads, queued by the test (wire bytes)."""

    def __init__(self):
        self.sent: list[tuple[str, tuple]] = []
        self.inbox: list = []
        self.target = (1, 1)
        self.mav = self
        self._enc = {s: mavlink.MAVLink(None, srcSystem=s, srcComponent=1) for s in (1, 7)}
        self._dec = mavlink.MAVLink(None)

    def set_position_target_local_ned_send(self, *args):
        self.sent.append(("setpoint", args))

    def command_long_send(self, *args):
        self.sent.append(("command", args))

    # an autopilot that takes the fence: asks for each item, then accepts (unless told)
    fence_answer = mavlink.MAV_MISSION_ACCEPTED

    def mission_count_send(self, ts, tc, count, mission_type):
        self.sent.append(("fence count", (count, mission_type)))
        for seq in range(count):
            self.feed(mavlink.MAVLink_mission_request_int_message(245, 191, seq, mission_type))

    def mission_item_int_send(self, ts, tc, seq, frame, command, current, auto, p1, p2, p3,
                              p4, x, y, z, mission_type):
        self.sent.append(("fence item", (seq, frame, command, p1, x, y, mission_type)))
        if seq == int(p1) - 1:
            self.feed(mavlink.MAVLink_mission_ack_message(245, 191, self.fence_answer,
                                                          mission_type))

    def poll(self, limit=200):
        out, self.inbox = self.inbox, []
        return out

    def close(self):
        pass

    def feed(self, msg, system=1):
        """msg packed by pymavlink as autopilot `system`, then parsed back."""
        self.inbox.append(self._dec.decode(bytearray(msg.pack(self._enc[system]))))

    def commands(self):
        return [a[2] for k, a in self.sent if k == "command"]

    def setpoints(self):
        return [a for k, a in self.sent if k == "setpoint"]


def telemetry(link, n=0.0, e=0.0, d=-20.0, yaw=0.0, armed=False, custom=0, battery=80,
              fix=3, system=1):
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (128 if armed else 0)
    link.feed(mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_HELICOPTER, mavlink.MAV_AUTOPILOT_PX4, base, custom,
        mavlink.MAV_STATE_ACTIVE, 3), system)
    lat, lon, alt = (int(HOME[0] * 1e7), int(HOME[1] * 1e7), int(HOME[2] * 1e3))
    link.feed(mavlink.MAVLink_home_position_message(lat, lon, alt, 0, 0, 0, [1, 0, 0, 0],
                                                    0, 0, 0), system)
    link.feed(mavlink.MAVLink_gps_raw_int_message(0, fix, lat, lon, alt, 100, 100, 0, 0, 12),
              system)
    link.feed(mavlink.MAVLink_sys_status_message(0, 0, 0, 500, 12000, 100, battery, 0, 0, 0,
                                                 0, 0, 0), system)
    link.feed(mavlink.MAVLink_local_position_ned_message(0, n, e, d, 1.0, 0.5, 0.0), system)
    link.feed(mavlink.MAVLink_attitude_message(0, 0.0, 0.0, yaw, 0.0, 0.0, 0.1), system)


@pytest.fixture
def rig():
    sim = Simulation()
    bus, clock = sim.node()
    keys = Keys("bridge")
    mission = Mission.from_scenario(scenario_with_origin(), vehicles=2, duration=30.0)
    link = FakeLink()
    b = AutopilotBridge(Context(bus, clock, keys, mission, ident=1), link=link)
    b.wall = lambda: 100.0 + sim.t  # real time: the wall keeps pace with the mission
    states = []
    sink, _ = sim.node()
    sink.subscribe(keys.state(1), VehicleState, lambda k, m: states.append(m))
    station, _ = sim.node()
    sim.schedule(0.0, b.start)

    return sim, b, link, sim.run_until, states, station, keys


def command(t0, vehicle=1, x0=60.0, y0=80.0, heading=0.3, speed=8.0, z=75.0, issued=None):
    t = np.linspace(t0, t0 + 5.0, 11)
    return TrajectoryCommand(vehicle=vehicle, seq=int(t0), issued=t0 if issued is None else
                             issued, t=t.tolist(),
                             x=(x0 + speed * np.cos(heading) * (t - t0)).tolist(),
                             y=(y0 + speed * np.sin(heading) * (t - t0)).tolist(),
                             heading=[heading] * 11, speed=[speed] * 11,
                             turn_rate=[0.0] * 11, z=z)


def test_no_arming_before_the_preflight_checks_pass(rig):
    sim, b, link, run, *_ = rig
    telemetry(link, battery=10, fix=1)
    run(3.0)
    assert link.commands() == [] and link.setpoints() == []
    assert "battery 10.0 % < 30 %" in b.preflight(b.wall()) and "GPS fix 1" in b.preflight(
        b.wall())


def test_setpoints_stream_over_a_second_before_offboard_and_arming(rig):
    sim, b, link, run, *_ = rig
    telemetry(link)
    run(1.0)
    assert link.setpoints() and link.commands() == []  # streaming, not yet engaged
    first = b.stream_since
    run(2.0)
    cmds = link.commands()
    assert cmds == [mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
    mode_args = [a for k, a in link.sent if k == "command"][0]
    assert mode_args[4:6] == (1, 6.0)  # custom mode enabled, PX4 main mode OFFBOARD
    before = [a for a in link.setpoints()]
    assert len(before) >= b.spec.setpoint_rate * (b.spec.stream_before_engage - 0.1)
    assert b.stream_since == first


def test_ardupilot_is_put_in_guided_armed_and_told_to_take_off(rig):
    sim, b, link, run, *_ = rig
    b.flavour = FLAVOURS["ardupilot"]
    telemetry(link)
    run(2.0)
    cmds = [a for k, a in link.sent if k == "command"]
    assert [a[2] for a in cmds] == [mavlink.MAV_CMD_DO_SET_MODE,
                                    mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                                    mavlink.MAV_CMD_NAV_TAKEOFF]
    assert cmds[0][4:6] == (1, 4.0)  # custom mode enabled, ArduCopter GUIDED
    assert cmds[2][10] == pytest.approx(b.z_layer * 0.3048)  # param7: metres above home


def test_a_command_older_than_the_one_in_effect_is_dropped_and_counted(rig):
    sim, b, link, run, _, station, keys = rig
    telemetry(link, armed=True, custom=PX4_OFFBOARD)
    run(3.0)
    station.publish(keys.command(1), command(3.0))
    station.publish(keys.command(1), command(2.5, x0=10.0))  # reordered on the way
    run(3.5)
    assert b.last_issued == 3.0
    assert b.ctx.rejections.by_reason() == {
        "TrajectoryCommand: older than the command in effect": 1}


def test_a_tracking_setpoint_is_the_command_in_the_autopilots_ned(rig):
    sim, b, link, run, _, station, keys = rig
    telemetry(link, armed=True, custom=PX4_OFFBOARD)
    run(2.0)
    cmd = command(2.0)
    station.publish(keys.command(1), cmd)
    run(3.0)
    args = link.setpoints()[-1]
    t_boot, ts, tc, frame, mask, n, e, d, vn, ve, vd, an, ae = args[:13]
    yaw, yaw_rate = args[14:16]
    assert frame == mavlink.MAV_FRAME_LOCAL_NED and mask == sp.TRACK_MASK
    # independently: the sample at now, mission ft -> ENU about ORIGIN (rotated 20 deg)
    # -> geodetic -> NED about HOME, by pymap3d alone
    t = sim.t
    x, y = np.interp(t, cmd.t, cmd.x), np.interp(t, cmd.t, cmd.y)
    r = math.radians(20.0)
    east, north = 0.3048 * (math.cos(r) * x - math.sin(r) * y), 0.3048 * (
        math.sin(r) * x + math.cos(r) * y)
    lat, lon, alt = pymap3d.enu2geodetic(east, north, 0.3048 * cmd.z, *ORIGIN)
    want = pymap3d.geodetic2ned(lat, lon, alt, *HOME)
    assert np.allclose((n, e, d), want, atol=1e-3)
    course = 0.3 + r  # CCW from east
    assert np.allclose((ve, vn), (8.0 * 0.3048 * math.cos(course),
                                  8.0 * 0.3048 * math.sin(course)), atol=1e-6)
    assert yaw == pytest.approx(math.pi / 2 - course) and yaw_rate == 0.0
    assert (an, ae) == (0.0, 0.0)  # a straight line at constant speed: no feed-forward


def test_the_feed_forward_acceleration_is_the_turns_centripetal_one(rig):
    sim, b, link, run, _, station, keys = rig
    telemetry(link, armed=True, custom=PX4_OFFBOARD)
    run(2.0)
    t = np.linspace(2.0, 7.0, 51)
    w, v, r0 = 0.2, 8.0, 40.0  # a left turn of radius v / w, at constant speed
    h = 0.5 + w * (t - 2.0)
    station.publish(keys.command(1), TrajectoryCommand(
        vehicle=1, seq=2, issued=2.0, t=t.tolist(), x=(100 + r0 * np.sin(h)).tolist(),
        y=(100 - r0 * np.cos(h)).tolist(), heading=h.tolist(), speed=[v] * 51,
        turn_rate=[w] * 51, z=75.0))
    run(4.0)
    args = link.setpoints()[-1]
    an, ae = args[11:13]
    assert args[4] == sp.TRACK_MASK
    # v w toward the centre of the turn, left of the heading, rotated 20 deg, in m/s^2
    hdg = np.interp(sim.t, t, h) + math.radians(20.0)
    want = 0.3048 * v * w * np.array([math.cos(hdg + math.pi / 2), math.sin(hdg + math.pi / 2)])
    assert np.allclose((ae, an), want, atol=1e-6)


def test_a_stale_command_becomes_a_hold_inside_the_fence_and_the_end_returns_home(rig):
    sim, b, link, run, *_, station, keys = rig
    telemetry(link, armed=True, custom=PX4_OFFBOARD)
    run(2.0)
    station.publish(keys.command(1), command(2.0))
    run(3.0)
    run(10.0)  # 5 s of trajectory flown out, no new command: hold
    args = link.setpoints()[-1]
    assert args[4] == sp.HOLD_MASK
    x, y, _ = b.frame.from_ned(*args[5:8], b.origin)
    assert b.ctx.gates.fence.contains_point(float(x), float(y))
    run(b.ctx.end + 0.5)
    assert link.commands()[-1] == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH
    n = len(link.setpoints())
    run(b.ctx.end + 2.0)
    assert len(link.setpoints()) == n  # no more setpoints once returning


def test_the_mission_is_not_over_for_the_bridge_until_the_return_is_answered(rig):
    """The node ends a service once it is `finished`: an engaged bridge is not until it has
    asked for RTL and the autopilot has answered (CI once saw a bridge stop at the end
    before its next tick sent RTL, leaving its vehicle in OFFBOARD)."""
    sim, b, link, run, *_ = rig
    assert b.finished()  # never flew: nothing to do at the end
    telemetry(link, armed=True, custom=PX4_OFFBOARD)
    run(5.0)
    assert b.phase == "engaged" and not b.finished()
    run(b.ctx.end + 0.5)
    assert link.commands()[-1] == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH
    assert not b.finished()  # asked, not answered
    link.feed(mavlink.MAVLink_command_ack_message(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
                                                  mavlink.MAV_RESULT_ACCEPTED))
    run(b.ctx.end + 1.0)
    assert b.finished()


def test_untrusted_input_is_ignored_and_refusals_counted(rig):
    sim, b, link, run, states, *_ = rig
    telemetry(link)
    run(0.5)
    good = b.position
    link.feed(mavlink.MAVLink_local_position_ned_message(0, math.nan, 0, 0, 0, 0, 0))
    telemetry(link, n=-5000.0, e=-5000.0, system=7)  # another system on the link
    run(1.0)
    assert b.position == good and b.link.target == (1, 1)
    link.feed(mavlink.MAVLink_command_ack_message(mavlink.MAV_CMD_DO_SET_MODE,
                                                  mavlink.MAV_RESULT_DENIED))
    reports = []
    station = rig[5]
    station.subscribe(b.ctx.keys.autopilot(1), AutopilotReport, lambda k, m: reports.append(m))
    run(2.6)
    assert b.ctx.rejections.by_reason() == {"COMMAND_ACK: denied": 1}
    assert reports and reports[-1].last == "MAV_CMD_DO_SET_MODE: denied"
    assert reports[-1].refused == 1 and reports[-1].vehicle == 1
    assert states and all(s.mode == "waiting" for s in states)


def test_states_are_the_autopilots_estimate_in_the_mission_frame(rig):
    sim, b, link, run, states, *_ = rig
    telemetry(link, n=12.0, e=-3.0, d=-22.0, yaw=0.4, armed=True, custom=PX4_LOITER)
    run(1.0)
    s = states[-1]
    lat, lon, alt = pymap3d.ned2geodetic(12.0, -3.0, -22.0, *HOME)
    e, n, u = pymap3d.geodetic2enu(lat, lon, alt, *ORIGIN)
    r = math.radians(20.0)
    want = ((math.cos(r) * e + math.sin(r) * n) / 0.3048,
            (-math.sin(r) * e + math.cos(r) * n) / 0.3048, u / 0.3048)
    assert np.allclose((s.x, s.y, s.z), want, atol=1e-3)
    assert s.heading == pytest.approx(math.pi / 2 - 0.4 - r) and s.mode == "loiter"
    assert s.turn_rate == pytest.approx(-0.1)


@pytest.mark.parametrize("url, device", [
    ("udpin://0.0.0.0:14540", ("udpin:0.0.0.0:14540", None)),
    ("udpout:127.0.0.1:14550", ("udpout:127.0.0.1:14550", None)),
    ("tcp://10.0.0.2:5760", ("tcp:10.0.0.2:5760", None)),
    ("serial:///dev/ttyUSB0:57600", ("/dev/ttyUSB0", 57600)),
])
def test_links_as_mavsdk_and_pymavlink_spell_them(url, device):
    from smc_services.autopilot_bridge.link import pymavlink_device

    assert pymavlink_device(url) == device


@pytest.mark.parametrize("url, words", [
    ("http://x:1", "expected one of"), ("udpin://x", "HOST:PORT"),
    ("udpin://0.0.0.0:99999", "HOST:PORT"), ("serial://ttyUSB0", "serial:///dev/NAME:BAUD"),
    ("serial:///dev/nonexistent-smc:57600", "cannot open it"),
])
def test_a_bad_link_is_one_line_naming_it(url, words):
    import socket

    from smc_services.autopilot_bridge.link import Link

    with pytest.raises(ValueError, match=words) as e:
        Link(url)
    assert "\n" not in str(e.value) and url in str(e.value)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        busy = f"udpin://127.0.0.1:{taken.getsockname()[1]}"
        with pytest.raises(ValueError, match="cannot open it"):
            Link(busy)


def test_the_vehicle_fence_is_the_autopilots_own_geofence_before_arming(rig):
    sim, b, link, run, *_ = rig
    telemetry(link)
    run(2.5)
    items = [a for k, a in link.sent if k == "fence item"]
    v = b.ctx.gates.fence.vertices
    assert [a[0] for a in items] == list(range(len(v)))
    r = math.radians(20.0)
    for (_, frame, command, p1, x, y, mtype), (vx, vy) in zip(items, v, strict=True):
        assert frame == mavlink.MAV_FRAME_GLOBAL and mtype == mavlink.MAV_MISSION_TYPE_FENCE
        assert command == mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION and p1 == len(v)
        east = 0.3048 * (math.cos(r) * vx - math.sin(r) * vy)
        north = 0.3048 * (math.sin(r) * vx + math.cos(r) * vy)
        lat, lon, _ = pymap3d.enu2geodetic(east, north, 0.0, *ORIGIN)
        assert (x, y) == (round(lat * 1e7), round(lon * 1e7))
    assert b.fence.accepted and mavlink.MAV_CMD_COMPONENT_ARM_DISARM in link.commands()


def test_a_refused_fence_keeps_the_vehicle_on_the_ground(rig):
    sim, b, link, run, *_ = rig
    link.fence_answer = mavlink.MAV_MISSION_NO_SPACE
    telemetry(link)
    run(4.0)
    assert mavlink.MAV_CMD_COMPONENT_ARM_DISARM not in link.commands()
    assert "fence not uploaded (refused: MAV_MISSION_NO_SPACE)" in b.preflight(b.wall())
    assert b.ctx.rejections.by_reason() == {"MISSION_ACK: refused: MAV_MISSION_NO_SPACE": 1}


def test_without_a_local_position_the_gps_one_is_used(rig):
    sim, b, link, run, states, *_ = rig
    lat, lon, alt = pymap3d.ned2geodetic(30.0, -10.0, -25.0, *HOME)
    link.feed(mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_HELICOPTER, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 3, 3))
    link.feed(mavlink.MAVLink_home_position_message(
        int(HOME[0] * 1e7), int(HOME[1] * 1e7), int(HOME[2] * 1e3), 0, 0, 0, [1, 0, 0, 0],
        0, 0, 0))
    link.feed(mavlink.MAVLink_global_position_int_message(
        0, round(lat * 1e7), round(lon * 1e7), round(alt * 1e3), 25000, 150, -50, 0, 0))
    run(0.5)
    n, e, d, vn, ve, vd = b.position
    assert np.allclose((n, e, d), (30.0, -10.0, -25.0), atol=0.02)  # degE7, mm of the wire
    assert (vn, ve, vd) == (1.5, -0.5, 0.0)
    telemetry(link, n=1.0, e=2.0, d=-3.0)  # a local position again: it wins
    run(1.0)
    assert b.position[:3] == (1.0, 2.0, -3.0)
