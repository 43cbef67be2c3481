"""The vehicle fence, uploaded to the autopilot before it arms, so that its own geofence
holds even without us: MAVLink's mission protocol for MAV_MISSION_TYPE_FENCE, the sender's
side. MISSION_COUNT; the autopilot asks for each item (MISSION_REQUEST_INT, or the older
MISSION_REQUEST); each is a MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION (param1: the
polygon's vertex count, x/y: lat/lon in degE7); MISSION_ACK ends it. Sent again if the
autopilot says nothing for RETRY s, at most TRIES times."""

from __future__ import annotations

from smc_services.autopilot_bridge.link import mavutil

mavlink = mavutil.mavlink
FENCE = mavlink.MAV_MISSION_TYPE_FENCE
RETRY = 1.0  # s without an answer before the upload begins again
TRIES = 5


class FenceUpload:
    """One polygon (lat, lon degrees) to the autopilot; `state` says how far it got:
    'idle', 'sending', 'accepted', or 'refused: REASON'."""

    def __init__(self, link, polygon: list[tuple[float, float]], log):
        self.link, self.log = link, log
        self.items = [(int(round(lat * 1e7)), int(round(lon * 1e7))) for lat, lon in polygon]
        self.state = "idle"
        self.tries = 0
        self._last = 0.0

    @property
    def accepted(self) -> bool:
        return self.state == "accepted"

    def tick(self, wall: float) -> None:
        """Begin, or begin again after RETRY s of silence."""
        if self.state in ("idle", "sending") and wall - self._last >= RETRY:
            if self.tries >= TRIES:
                self.state = f"refused: no answer to {TRIES} uploads"
                self.log.warning("fence upload: %s", self.state)
                return
            self.tries += 1
            self.state, self._last = "sending", wall
            self.link.mav.mission_count_send(*self.link.target, len(self.items), FENCE)

    def on_request(self, msg, wall: float) -> None:
        if getattr(msg, "mission_type", FENCE) != FENCE or self.state != "sending":
            return
        if not 0 <= msg.seq < len(self.items):
            self.log.warning("fence upload: the autopilot asked for item %d of %d", msg.seq,
                             len(self.items))
            return
        self._last = wall
        lat, lon = self.items[msg.seq]
        self.link.mav.mission_item_int_send(
            *self.link.target, msg.seq, mavlink.MAV_FRAME_GLOBAL,
            mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 0, 1,
            float(len(self.items)), 0.0, 0.0, 0.0, lat, lon, 0.0, FENCE)

    def on_ack(self, msg) -> None:
        if getattr(msg, "mission_type", FENCE) != FENCE or self.state != "sending":
            return
        if msg.type == mavlink.MAV_MISSION_ACCEPTED:
            self.state = "accepted"
            self.log.info("fence of %d vertices uploaded and accepted", len(self.items))
        else:
            entry = mavlink.enums["MAV_MISSION_RESULT"].get(msg.type)
            self.state = f"refused: {entry.name if entry else msg.type}"
            self.log.warning("fence upload %s", self.state)
