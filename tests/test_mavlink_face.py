"""The MAVLink simulator's face, in process: URL spellings, PX4's custom-mode encoding, the
setpoint gate by type_mask (messages packed and parsed by pymavlink), the stream's proof of
life, and PX4's byte-wise INT32 parameters."""

import math
import struct

import pytest

from smc_services.mavlink_sim import px4
from smc_services.mavlink_sim import setpoint as sp
from smc_services.mavlink_sim.link import device, mavlink
from smc_services.mavlink_sim.params import INT32, REAL32, Params, table


@pytest.mark.parametrize("url, dev", [
    ("udpout:127.0.0.1:14540", "udpout:127.0.0.1:14540"),
    ("udpout://127.0.0.1:14540", "udpout:127.0.0.1:14540"),
    ("udpin://0.0.0.0:14550", "udpin:0.0.0.0:14550"),
    ("udp://:14540", "udpin:0.0.0.0:14540"),
    ("tcpin:0.0.0.0:5760", "tcpin:0.0.0.0:5760"),
])
def test_urls_as_pymavlink_and_mavsdk_spell_them(url, dev):
    assert device(url) == dev


@pytest.mark.parametrize("url", ["serial:/dev/ttyUSB0", "udpout:host", "udpin:0.0.0.0:99999",
                                 "14540", "http://x:1"])
def test_other_urls_are_refused_naming_the_flag(url):
    with pytest.raises(ValueError, match="--mavlink"):
        device(url)


def test_px4_custom_modes_main_in_bits_16_to_23_sub_in_24_to_31():
    assert px4.OFFBOARD_MODE.custom_mode == 6 << 16
    assert px4.HOLD.custom_mode == (4 << 16) | (3 << 24)
    assert px4.RETURNING.custom_mode == (4 << 16) | (5 << 24)
    for mode in (px4.HOLD, px4.TAKING_OFF, px4.LANDING, px4.RETURNING, px4.OFFBOARD_MODE):
        assert px4.Mode.of(mode.custom_mode) == mode
    flags = px4.base_mode(px4.OFFBOARD_MODE, armed=True)
    assert flags & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert flags & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert not px4.base_mode(px4.HOLD, armed=False) & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def packed(mask, x=1.0, y=2.0, z=-3.0, vx=0.5, vy=0.0, vz=0.0, yaw=0.0, yaw_rate=0.0,
           frame=mavlink.MAV_FRAME_LOCAL_NED, target=1):
    """A SET_POSITION_TARGET_LOCAL_NED as it comes off the wire."""
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    buf = mavlink.MAVLink_set_position_target_local_ned_message(
        0, target, 1, frame, mask, x, y, z, vx, vy, vz, 0.0, 0.0, 0.0, yaw, yaw_rate).pack(mav)
    return mavlink.MAVLink(None).parse_char(buf)


def test_a_setpoint_is_read_by_its_type_mask():
    got = sp.parse(packed(0b1001_1111_1000), 1)  # position and yaw
    assert got == sp.Setpoint(position=(1.0, 2.0), down=-3.0, yaw=0.0)
    got = sp.parse(packed(0b0000_0101_1100_0111, yaw_rate=0.2), 1)  # velocity, yaw rate
    assert got == sp.Setpoint(velocity=(0.5, 0.0), vd=0.0, yaw_rate=pytest.approx(0.2))
    got = sp.parse(packed(0b0000_1101_1100_0100, x=4.0), 1)  # north, east + velocity ff
    assert got.position == (4.0, 2.0) and got.down is None and got.velocity == (0.5, 0.0)
    ignored_nan = packed(0b1001_1111_1000, vx=math.nan)  # NaN where it is ignored
    assert isinstance(sp.parse(ignored_nan, 1), sp.Setpoint)


@pytest.mark.parametrize("msg, why", [
    (packed(0b1001_1111_1000, x=math.nan), "position north = nan"),
    (packed(0b1001_1111_1000, frame=mavlink.MAV_FRAME_BODY_NED), "coordinate_frame 8"),
    (packed(0b1001_1111_1010), "ignored apart"),
    (packed(0b0000_1101_1111_1111), "neither a position nor a velocity"),
    (packed(0b0000_1111_1111_1000), "force"),
    (packed(0b1001_1111_1000, target=2), "for system 2"),
    (packed(0b1001_1111_1000, z=-2e4), "z = -20000"),
])
def test_a_bad_setpoint_is_refused_saying_why(msg, why):
    got = sp.parse(msg, 1)
    assert isinstance(got, str) and why in got


def test_the_stream_proves_life_at_over_2_hz_for_over_1_s():
    s = sp.Stream()
    assert s.alive_for(0.0) == 0.0 and s.silent_for(0.0) == math.inf
    for k in range(13):  # 10 Hz for 1.2 s
        s.heard(0.1 * k)
    assert s.alive_for(1.25) == pytest.approx(1.25)
    assert s.alive_for(1.8) == 0.0  # 0.6 s silent: broken
    s.heard(2.0)  # a new stream from here
    assert s.alive_for(2.1) == pytest.approx(0.1)
    for t in (3.0, 3.6, 4.2):  # 1.67 Hz: never a stream
        s.heard(t)
        assert s.alive_for(t) == 0.0


def test_int32_parameters_travel_bytewise_and_bad_sets_are_refused():
    ps = Params(table(3.0, 4.5, 22.9))
    act = ps.find("COM_OBL_RC_ACT", -1)
    name, wire, kind, count, index = ps.value_fields(act)
    assert (name, kind, count) == (b"COM_OBL_RC_ACT", INT32, len(ps.params))
    assert struct.unpack("<i", struct.pack("<f", wire))[0] == 0
    assert ps.set(act, struct.unpack("<f", struct.pack("<i", 3))[0], INT32) is None
    assert ps["COM_OBL_RC_ACT"] == 3
    assert "expected" in ps.set(act, 9.0, REAL32)  # out of range
    assert "type" in ps.set(ps.find("COM_OF_LOSS_T", -1), 1.0, INT32)
    assert ps.find("", index) is act and ps.find("NOPE", -1) is None
    assert ps["MPC_XY_CRUISE"] == 3.0 and ps["RTL_RETURN_ALT"] == 22.9
