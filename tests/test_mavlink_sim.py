"""The MAVLink simulator (smc_services.mavlink_sim) as independent clients see it: the process
started on a free UDP port (sending to it, as PX4 SITL sends to a ground station), killed in
a finally, and driven by MAVSDK (the native 4.x binding) through a whole offboard flight, and
by plain pymavlink for the refusals of PX4's offboard rules and for bad input."""

from __future__ import annotations

import collections
import contextlib
import math
import os
import socket
import subprocess
import sys
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

mavlink = mavutil.mavlink
pytestmark = pytest.mark.timeout(120)

SCENARIO = """
name = "mavlink-sim-test"
[region]
x = [0.0, 200.0]
y = [0.0, 200.0]
origin = { lat = 47.397742, lon = 8.545594, alt = 488.0 }
rotation = 30.0
[vehicles]
count = 1
[[vehicles.start]]
x = 20.0
y = 30.0
heading = 0.5
"""
START = (20.0, 30.0)  # mission frame, ft
OFFBOARD, AUTO, LOITER = 6, 4, 3
POSITION_ONLY = 0b1001_1111_1000  # position and yaw: velocity, acceleration, yaw rate ignored
# s of LOCAL_POSITION_NED (25 messages at 50 Hz) a position read for a bound is the mean of:
# one message carries the estimate's white noise ([vehicle_sim] noise_position, 0.5 ft =
# 0.15 m a sample and axis), which alone crosses a 0.5 m bound now and then
MEAN_OVER = 0.5


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def simulator(tmp_path, port: int, *args: str, scenario: str = SCENARIO):
    """The simulator process, sending to 127.0.0.1:port; its log's tail shown on failure."""
    path, log_path = tmp_path / "scenario.toml", tmp_path / "mavlink-sim.log"
    path.write_text(scenario)
    with open(log_path, "w") as log:
        p = subprocess.Popen([sys.executable, "-m", "smc_services.mavlink_sim", "--id", "0",
                              "--scenario", str(path), "--mavlink",
                              f"udpout:127.0.0.1:{port}", *args],
                             stdout=log, stderr=subprocess.STDOUT)
    try:
        yield log_path
    except BaseException:
        sys.stderr.write("--- mavlink-sim log ---\n" + log_path.read_text()[-6000:])
        raise
    finally:
        p.terminate()
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def until(what: str, pred, timeout: float, every: float = 0.05):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if v := pred():
            return v
        time.sleep(every)
    raise AssertionError(f"{timeout} s without {what}")


# -- MAVSDK: a whole offboard flight ---------------------------------------------------------
def test_mavsdk_flies_offboard_30_m_and_back_and_lands(tmp_path):
    sdk = pytest.importorskip("mavsdk")
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import Offboard, PositionNedYaw
    from mavsdk.plugins.telemetry import FlightMode as Fm
    from mavsdk.plugins.telemetry import LandedState, Telemetry

    from smc import frames, scenario

    port = free_udp_port()
    drone = sdk.Mavsdk(sdk.Configuration.create_with_component_type(
        sdk.ComponentType.GROUND_STATION))
    assert drone.add_any_connection(f"udpin://0.0.0.0:{port}") == sdk.ConnectionResult.SUCCESS
    try:
        with simulator(tmp_path, port):
            system = drone.first_autopilot(30.0)
            assert system is not None
            tel, action, offboard = Telemetry(system), Action(system), Offboard(system)
            until("telemetry health all ok", tel.health_all_ok, 15.0)
            h = tel.health()
            assert h.is_local_position_ok and h.is_global_position_ok and h.is_home_position_ok
            assert h.is_armable
            # on the ground where the scenario starts it, on the earth by [region] origin
            frame = frames.of_region(scenario.loads(SCENARIO).region)
            lat, lon, _ = frame.to_geodetic(*START, 0.0)
            pos = until("a position", lambda: (p := tel.position()).latitude_deg and p, 5.0)
            assert math.hypot((pos.latitude_deg - lat) * 111e3,
                              (pos.longitude_deg - lon) * 75e3) < 1.5
            assert abs(pos.relative_altitude_m) < 1.0
            assert tel.landed_state() == LandedState.ON_GROUND and not tel.armed()

            def ned():
                return tel.position_velocity_ned().position

            action.arm()
            until("armed", tel.armed, 3.0)
            offboard.set_position_ned(PositionNedYaw(0.0, 0.0, -5.0, 0.0))
            time.sleep(1.3)  # PX4 enters offboard only after > 1 s of setpoints
            offboard.start()
            until("OFFBOARD", lambda: tel.flight_mode() == Fm.OFFBOARD, 3.0)
            until("5 m up", lambda: ned().down_m < -4.5, 20.0)
            offboard.set_position_ned(PositionNedYaw(30.0, 0.0, -5.0, 0.0))
            until("30 m north", lambda: abs(ned().north_m - 30.0) < 1.0, 25.0)
            offboard.set_position_ned(PositionNedYaw(0.0, 0.0, -5.0, 90.0))
            until("back", lambda: math.hypot(ned().north_m, ned().east_m) < 1.0, 25.0)
            until("yawed east", lambda: abs(tel.attitude_euler().yaw_deg - 90.0) < 5.0, 5.0)
            offboard.stop()
            until("Hold", lambda: tel.flight_mode() == Fm.HOLD, 3.0)
            action.land()
            until("landed", lambda: tel.landed_state() == LandedState.ON_GROUND, 20.0)
            until("disarmed after landing", lambda: not tel.armed(), 5.0)
            assert math.hypot(ned().north_m, ned().east_m) < 1.5
    finally:
        drone.destroy()


# -- pymavlink: PX4's offboard rules and bad input ---------------------------------------------
class Gcs:
    """A plain pymavlink ground station listening on the port the simulator sends to."""

    def __init__(self, port: int):
        self.c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                            source_component=190)
        self.positions = collections.deque(maxlen=250)  # (time_boot_ms, x, y, z): 5 s
        self.c.message_hooks.append(self._heard)
        self.c.wait_heartbeat(timeout=30)
        self.mav = self.c.mav

    def _heard(self, _conn, msg) -> None:
        if msg.get_type() == "LOCAL_POSITION_NED":
            self.positions.append((msg.time_boot_ms, msg.x, msg.y, msg.z))

    def ack(self, command: int, *params: float, timeout: float = 3.0) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(1, 1, command, 0, *p)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = self.c.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
            if m is not None and m.command == command:
                return m.result
        raise AssertionError(f"no COMMAND_ACK for command {command}")

    def setpoint(self, n: float, e: float, d: float, mask: int = POSITION_ONLY,
                 frame: int = mavlink.MAV_FRAME_LOCAL_NED) -> None:
        self.mav.set_position_target_local_ned_send(0, 1, 1, frame, mask, n, e, d,
                                                    0, 0, 0, 0, 0, 0, 0, 0)
        self.sent = time.monotonic()

    def stream(self, seconds: float, hz: float, *where: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.setpoint(*where)
            self.drain(1.0 / hz)

    def drain(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            self.c.recv_match(blocking=True, timeout=min(left, 0.05))

    def latest(self, kind: str, timeout: float = 2.0):
        self.c.messages.pop(kind, None)
        return until(kind, lambda: self.c.recv_match(blocking=False) and
                     self.c.messages.get(kind), timeout, every=0.002)

    def position(self, seconds: float = MEAN_OVER) -> tuple[float, float, float]:
        """NED (m): the mean of the LOCAL_POSITION_NED heard over the vehicle's last `seconds`
        (by its clock, so a late reader averages the same stretch of flight)."""
        if not self.positions:
            raise AssertionError("no LOCAL_POSITION_NED heard yet")
        newest = self.positions[-1][0]
        near = [p[1:] for p in self.positions if p[0] > newest - 1000 * seconds]
        return tuple(sum(c) / len(near) for c in zip(*near, strict=True))

    def mode(self) -> tuple[int, int]:
        hb = self.latest("HEARTBEAT")
        return (hb.custom_mode >> 16) & 0xFF, hb.custom_mode >> 24


def test_offboard_is_refused_until_setpoints_have_streamed_over_2_hz_for_1_s(tmp_path):
    port = free_udp_port()
    with simulator(tmp_path, port):
        gcs = Gcs(port)
        refused = (mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
        set_offboard = (mavlink.MAV_CMD_DO_SET_MODE,
                        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, OFFBOARD)
        assert gcs.ack(*set_offboard) in refused  # no setpoints at all
        gcs.stream(0.6, 10.0, 0.0, 0.0, -5.0)
        assert gcs.ack(*set_offboard) in refused  # streaming, but not for 1 s yet
        gcs.stream(2.0, 1.5, 0.0, 0.0, -5.0)
        assert gcs.ack(*set_offboard) in refused  # 2 s, but at 1.5 Hz
        assert gcs.mode() == (AUTO, LOITER)
        assert gcs.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
        gcs.stream(1.4, 10.0, 0.0, 0.0, -5.0)
        assert gcs.ack(*set_offboard) == mavlink.MAV_RESULT_ACCEPTED
        gcs.stream(1.0, 10.0, 0.0, 0.0, -5.0)
        assert gcs.mode() == (OFFBOARD, 0)


def test_setpoint_loss_leaves_offboard_for_hold_after_COM_OF_LOSS_T(tmp_path):
    port = free_udp_port()
    with simulator(tmp_path, port):
        gcs = Gcs(port)
        gcs.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 0.6, mavlink.MAV_PARAM_TYPE_REAL32)
        v = until("PARAM_VALUE", lambda: gcs.c.recv_match(type="PARAM_VALUE", blocking=True,
                                                           timeout=0.2), 3.0)
        assert v.param_id == "COM_OF_LOSS_T" and v.param_value == pytest.approx(0.6)
        gcs.mav.param_request_list_send(1, 1)
        listed = {}
        while len(listed) < v.param_count:
            m = until("the list", lambda: gcs.c.recv_match(type="PARAM_VALUE", blocking=True,
                                                           timeout=0.2), 3.0)
            listed[m.param_index] = m.param_id
        assert "COM_OF_LOSS_T" in listed.values() and "COM_OBL_RC_ACT" in listed.values()
        # heartbeats at 20 Hz, to see the mode change when it comes
        assert gcs.ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_HEARTBEAT,
                       50_000) == mavlink.MAV_RESULT_ACCEPTED
        gcs.stream(1.3, 20.0, 3.0, 0.0, -4.0)
        assert gcs.ack(mavlink.MAV_CMD_DO_SET_MODE, 1, OFFBOARD) == mavlink.MAV_RESULT_ACCEPTED
        assert gcs.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
        end = time.monotonic() + 25.0
        while time.monotonic() < end:  # fly up to the setpoint, 4 m above, 3 m north
            gcs.stream(0.2, 20.0, 3.0, 0.0, -4.0)
            p = gcs.c.messages.get("LOCAL_POSITION_NED")
            if p and abs(p.z + 4.0) < 0.5 and abs(p.x - 3.0) < 0.5:
                break
        else:
            raise AssertionError("never reached the setpoint")
        last = gcs.sent  # the last setpoint: silence from then on
        while gcs.mode() == (OFFBOARD, 0):
            assert time.monotonic() - last < 3.0, "still OFFBOARD 3 s after the last setpoint"
        lost = time.monotonic() - last
        assert gcs.mode() == (AUTO, LOITER)
        assert 0.6 <= lost < 1.6, lost
        here = gcs.latest("LOCAL_POSITION_NED")
        gcs.drain(3.0)
        there = gcs.latest("LOCAL_POSITION_NED")  # held where it was, still up
        assert math.dist((here.x, here.y, here.z), (there.x, there.y, there.z)) < 1.0
        assert there.z < -3.0
        hb = gcs.latest("HEARTBEAT")
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def test_malformed_and_unexpected_input_is_ignored_and_logged_once(tmp_path):
    port = free_udp_port()
    with simulator(tmp_path, port) as log:
        gcs = Gcs(port)
        gcs.stream(1.3, 20.0, 0.0, 0.0, -3.0)
        assert gcs.ack(mavlink.MAV_CMD_DO_SET_MODE, 1, OFFBOARD) == mavlink.MAV_RESULT_ACCEPTED
        assert gcs.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
        end = time.monotonic() + 20.0
        while time.monotonic() < end:  # up to 3 m above its start
            gcs.stream(0.2, 20.0, 0.0, 0.0, -3.0)
            p = gcs.c.messages.get("LOCAL_POSITION_NED")
            if p and abs(p.z + 3.0) < 0.3 and math.hypot(p.x, p.y) < 0.5:
                break
        else:
            raise AssertionError("never reached the setpoint")
        (sim_address,) = gcs.c.clients  # where its datagrams come from
        hb = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(gcs.mav)
        bad_crc = hb[:-1] + bytes([hb[-1] ^ 0xFF])
        unknown_id = bytes([0xFD, 1, 0, 0, 7, 255, 190, 0x50, 0xC3, 0x00, 42, 0x12, 0x34])
        mask_apart = POSITION_ONLY | 0b10  # east ignored, north not
        for _ in range(3):  # each kind thrice: logged once
            gcs.c.port.sendto(b"\x00garbage\xff" * 5, sim_address)
            gcs.c.port.sendto(bad_crc, sim_address)
            gcs.c.port.sendto(unknown_id, sim_address)
            gcs.setpoint(math.nan, 0.0, -3.0)  # NaN where the mask says use it
            gcs.setpoint(40.0, 40.0, -3.0, frame=mavlink.MAV_FRAME_BODY_NED)
            gcs.setpoint(40.0, 40.0, -3.0, mask=mask_apart)
            gcs.setpoint(1e7, 0.0, -3.0)  # 10 000 km away
            gcs.mav.set_position_target_local_ned_send(0, 9, 1, 1, POSITION_ONLY, 40.0, 40.0,
                                                       -3.0, 0, 0, 0, 0, 0, 0, 0, 0)
            gcs.mav.manual_control_send(1, 1000, 0, 500, 0, 0)  # no RC here
            gcs.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
            gcs.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", math.nan,
                                   mavlink.MAV_PARAM_TYPE_REAL32)
            assert gcs.ack(mavlink.MAV_CMD_DO_SET_MODE, 1, math.nan) == mavlink.MAV_RESULT_DENIED
            assert gcs.ack(31999, 1, 2, 3) == mavlink.MAV_RESULT_UNSUPPORTED
            gcs.stream(0.3, 20.0, 0.0, 0.0, -3.0)  # the good stream goes on
        gcs.stream(1.0, 20.0, 0.0, 0.0, -3.0)
        p = gcs.latest("LOCAL_POSITION_NED")
        assert math.hypot(p.x, p.y) < 0.6 and abs(p.z + 3.0) < 0.5  # it never moved
        assert gcs.mode() == (OFFBOARD, 0)
        gcs.mav.param_request_read_send(1, 1, b"COM_OF_LOSS_T", -1)
        v = until("PARAM_VALUE", lambda: gcs.c.recv_match(type="PARAM_VALUE", blocking=True,
                                                           timeout=0.2), 3.0)
        assert v.param_value == pytest.approx(1.0)  # NaN was not taken
        text = log.read_text()
        for said in ("bytes ignored", "UNKNOWN_50000 ignored", "coordinate_frame",
                     "north and east ignored apart", "position north =", "for system 9",
                     "MANUAL_CONTROL ignored",
                     "NO_SUCH_PARAM", "COM_OF_LOSS_T = nan", "param2 = nan",
                     "command 31999 unsupported"):
            assert text.count(said) == 1, (said, text.count(said))


def test_a_scenario_without_an_origin_is_refused_on_one_line(tmp_path):
    path = tmp_path / "no-origin.toml"
    path.write_text(SCENARIO.replace("origin = ", "# origin = "))
    r = subprocess.run([sys.executable, "-m", "smc_services.mavlink_sim", "--scenario",
                        str(path), "--mavlink", "udpin://0.0.0.0:14999"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "origin" in r.stderr and str(path) in r.stderr


def test_a_fixed_wing_launches_circles_and_lands_without_stalling(tmp_path):
    port = free_udp_port()
    fixed_wing = SCENARIO + '[vehicle_sim]\nairframe = "fixed-wing"\nwind_speed = 0.0\n'
    with simulator(tmp_path, port, scenario=fixed_wing):
        gcs = Gcs(port)
        assert gcs.latest("HEARTBEAT").type == mavlink.MAV_TYPE_FIXED_WING
        assert gcs.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
        assert gcs.ack(mavlink.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7) == \
            mavlink.MAV_RESULT_ACCEPTED
        stall = 5.0 * 0.3048  # [vehicle_sim] stall_speed's default, m/s
        airspeeds, places = [], []
        end = time.monotonic() + 20.0
        while time.monotonic() < end and gcs.mode() != (AUTO, LOITER):
            airspeeds.append(gcs.latest("VFR_HUD").airspeed)
        assert gcs.mode() == (AUTO, LOITER), "the takeoff never ended"
        end = time.monotonic() + 8.0
        while time.monotonic() < end:  # holding: it circles its takeoff point
            airspeeds.append(gcs.latest("VFR_HUD").airspeed)
            p = gcs.latest("LOCAL_POSITION_NED")
            places.append((p.x, p.y, p.z))
        assert min(airspeeds[5:]) >= stall * 0.99
        assert max(math.hypot(x, y) for x, y, _ in places) < 25.0  # close to it
        assert math.dist(places[0], places[-1]) > 1.0  # and never still
        assert all(z < -1.0 for *_, z in places)
        assert gcs.ack(mavlink.MAV_CMD_NAV_LAND) == mavlink.MAV_RESULT_ACCEPTED
        until("landed", lambda: gcs.latest("EXTENDED_SYS_STATE").landed_state ==
              mavlink.MAV_LANDED_STATE_ON_GROUND, 20.0)
        until("disarmed", lambda: not gcs.latest("HEARTBEAT").base_mode &
              mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 5.0)


def test_takeoff_to_the_commanded_altitude_then_return_home_land_and_disarm(tmp_path):
    port = free_udp_port()
    with simulator(tmp_path, port):
        gcs = Gcs(port)
        gcs.mav.param_set_send(1, 1, b"RTL_RETURN_ALT", 5.0, mavlink.MAV_PARAM_TYPE_REAL32)
        assert gcs.ack(mavlink.MAV_CMD_NAV_TAKEOFF) == \
            mavlink.MAV_RESULT_TEMPORARILY_REJECTED  # disarmed
        assert gcs.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
        home = gcs.latest("GLOBAL_POSITION_INT")
        amsl = (home.alt - home.relative_alt) / 1000 + 4.0  # 4 m above home
        assert gcs.ack(mavlink.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 6, amsl) == \
            mavlink.MAV_RESULT_ACCEPTED
        until("Hold after the takeoff", lambda: gcs.mode() == (AUTO, LOITER), 20.0)
        gcs.drain(2.0)
        n, e, d = gcs.position()
        assert abs(d + 4.0) < 0.5 and math.hypot(n, e) < 0.5
        gcs.stream(1.2, 20.0, 12.0, -5.0, -4.0)  # away, offboard
        assert gcs.ack(mavlink.MAV_CMD_DO_SET_MODE, 1, OFFBOARD) == mavlink.MAV_RESULT_ACCEPTED
        end = time.monotonic() + 20.0
        while time.monotonic() < end:
            gcs.stream(0.2, 20.0, 12.0, -5.0, -4.0)
            p = gcs.c.messages["LOCAL_POSITION_NED"]
            if math.hypot(p.x - 12.0, p.y + 5.0) < 0.5:
                break
        else:
            raise AssertionError("never got there")
        assert gcs.ack(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH) == mavlink.MAV_RESULT_ACCEPTED
        assert gcs.mode() == (AUTO, 5)
        highest = 0.0
        end = time.monotonic() + 40.0
        while time.monotonic() < end and gcs.latest("EXTENDED_SYS_STATE").landed_state != \
                mavlink.MAV_LANDED_STATE_ON_GROUND:
            highest = min(highest, gcs.position()[2])  # the last 0.5 s, every 0.5 s
        assert -5.5 < highest < -4.5  # by RTL_RETURN_ALT
        until("disarmed", lambda: not gcs.latest("HEARTBEAT").base_mode &
              mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 5.0)
        n, e, d = gcs.position()  # on the ground for COM_DISARM_LAND (2 s) by now
        assert math.hypot(n, e) < 1.0 and abs(d) < 0.5  # home
