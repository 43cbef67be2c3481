"""The autopilot's own geofence, as PX4 takes it: MAVLink's mission protocol for
MAV_MISSION_TYPE_FENCE, the receiver's side (MISSION_COUNT, then MISSION_REQUEST_INT for
each item, MISSION_ACK), one inclusion polygon of MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
items (lat/lon degE7). Flown beyond it (in the air, armed) the vehicle holds where it is
(PX4's GF_ACTION 2, Hold)."""

from __future__ import annotations

import numpy as np

from smc.geofence import ConvexFence
from smc_services.mavlink_sim.link import mavlink

FENCE = mavlink.MAV_MISSION_TYPE_FENCE
VERTEX = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
MAX_ITEMS = 64


class Geofence:
    """Receives a fence upload over `link`; `polygon` (mission frame) once accepted."""

    def __init__(self, link, frame, log):
        self.link, self.frame, self.log = link, frame, log
        self.polygon: ConvexFence | None = None
        self._want = 0
        self._items: list[tuple[float, float]] = []
        self._peer = (0, 0)
        self.breached = False

    def on_count(self, msg, t: float) -> None:
        if msg.mission_type != FENCE:
            self._ack(msg, mavlink.MAV_MISSION_UNSUPPORTED, "only fences are taken")
            return
        if not 3 <= msg.count <= MAX_ITEMS:
            self._ack(msg, mavlink.MAV_MISSION_NO_SPACE, f"{msg.count} vertices")
            return
        self._peer = (msg.get_srcSystem(), msg.get_srcComponent())
        self._want, self._items = msg.count, []
        self._request(0)

    def on_item(self, msg, t: float) -> None:
        if msg.mission_type != FENCE or self._want == 0:
            return
        if msg.seq != len(self._items):
            self._request(len(self._items))  # out of order: ask again for the one we need
            return
        if msg.command != VERTEX or int(msg.param1) != self._want or \
                msg.frame not in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT):
            self._ack(msg, mavlink.MAV_MISSION_UNSUPPORTED,
                      f"item {msg.seq}: expected one inclusion polygon of {self._want}")
            self._want = 0
            return
        self._items.append((msg.x * 1e-7, msg.y * 1e-7))
        if len(self._items) < self._want:
            self._request(len(self._items))
            return
        lat, lon = np.array(self._items).T
        x, y, _ = self.frame.from_geodetic(lat, lon, np.zeros(len(lat)))
        try:
            self.polygon = ConvexFence.from_vertices(np.column_stack([x, y]))
        except ValueError as e:
            self._ack(msg, mavlink.MAV_MISSION_INVALID, f"not a convex polygon: {e}")
            self._want = 0
            return
        self._want = 0
        self.breached = False
        self.log.info("Geofence: %d vertices accepted", len(self._items))
        self._ack(msg, mavlink.MAV_MISSION_ACCEPTED, "")

    def outside(self, x: float, y: float) -> bool:
        """Beyond the fence (and newly so: said once until back inside)."""
        if self.polygon is None:
            return False
        out = not self.polygon.contains_point(x, y)
        new, self.breached = out and not self.breached, out
        return new

    def _request(self, seq: int) -> None:
        self.link.mav.mission_request_int_send(*self._peer, seq, FENCE)

    def _ack(self, msg, result: int, why: str) -> None:
        if result != mavlink.MAV_MISSION_ACCEPTED:
            self.log.warning("Geofence upload refused: %s", why)
        self.link.mav.mission_ack_send(msg.get_srcSystem(), msg.get_srcComponent(), result,
                                       FENCE)
