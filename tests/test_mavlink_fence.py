"""The simulated PX4's own geofence (smc_services.mavlink_sim.fence), fed by a plain
pymavlink ground station through MAVLink's mission protocol: a square 10 m about home is
taken, and offboard setpoints 30 m out end in Hold at its edge; a fence of two vertices is
refused."""

from __future__ import annotations

import time

import pymap3d
from test_mavlink_sim import OFFBOARD, Gcs, free_udp_port, simulator, until

from smc_services.mavlink_sim.link import mavlink

FENCE = mavlink.MAV_MISSION_TYPE_FENCE


def upload(gcs: Gcs, polygon) -> int:
    """The mission protocol, the sender's side; the MISSION_ACK's result."""
    gcs.mav.mission_count_send(1, 1, len(polygon), FENCE)
    while True:
        m = until("a request or an ack", lambda: gcs.c.recv_match(
            type=["MISSION_REQUEST_INT", "MISSION_ACK"], blocking=True, timeout=0.2), 5.0)
        if m.get_type() == "MISSION_ACK":
            return m.type
        lat, lon = polygon[m.seq]
        gcs.mav.mission_item_int_send(
            1, 1, m.seq, mavlink.MAV_FRAME_GLOBAL,
            mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 0, 1, len(polygon), 0, 0, 0,
            int(round(lat * 1e7)), int(round(lon * 1e7)), 0, FENCE)


def test_the_autopilot_holds_at_its_own_geofence(tmp_path):
    port = free_udp_port()
    with simulator(tmp_path, port) as log:
        gcs = Gcs(port)
        home = until("home", lambda: gcs.c.recv_match(type="HOME_POSITION", blocking=True,
                                                       timeout=0.2), 10.0)
        h = (home.latitude * 1e-7, home.longitude * 1e-7, home.altitude * 1e-3)
        square = [pymap3d.ned2geodetic(n, e, 0.0, *h)[:2]
                  for n, e in ((-10, -10), (10, -10), (10, 10), (-10, 10))]
        assert upload(gcs, [square[0], square[1]]) == mavlink.MAV_MISSION_NO_SPACE
        assert upload(gcs, square) == mavlink.MAV_MISSION_ACCEPTED
        gcs.stream(1.3, 20.0, 0.0, 0.0, -4.0)
        assert gcs.ack(mavlink.MAV_CMD_DO_SET_MODE, 1, OFFBOARD) == mavlink.MAV_RESULT_ACCEPTED
        assert gcs.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
        gcs.stream(6.0, 20.0, 0.0, 0.0, -4.0)  # up
        end = time.monotonic() + 30.0
        while gcs.mode() == (OFFBOARD, 0):  # told to fly 30 m north, beyond the fence
            assert time.monotonic() < end, "never held at the fence"
            gcs.stream(0.3, 20.0, 30.0, 0.0, -4.0)
        assert gcs.mode() == (4, 3)  # AUTO LOITER: Hold
        gcs.stream(3.0, 20.0, 30.0, 0.0, -4.0)  # setpoints go on: it holds all the same
        p = gcs.latest("LOCAL_POSITION_NED")
        assert 9.0 < p.x < 15.0 and abs(p.y) < 3.0 and p.z < -2.0, (p.x, p.y, p.z)
    said = log.read_text()
    assert "Geofence: 4 vertices accepted" in said and "geofence breached" in said
    assert "Geofence upload refused: 2 vertices" in said
