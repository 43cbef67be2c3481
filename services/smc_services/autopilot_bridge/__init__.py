"""autopilot-bridge: one real autopilot (PX4 offboard, ArduPilot guided) in a mission, over
MAVLink 2 (pymavlink), in place of the vehicle simulator (paper sec. III).

    subscribes  smc/<m>/vehicle/<id>/command     TrajectoryCommand (eq. 33), gated
    publishes   smc/<m>/vehicle/<id>/state       VehicleState from the autopilot's estimate,
                                                 [vehicle_sim] state_rate
                smc/<m>/vehicle/<id>/autopilot   AutopilotReport: mode, armed, the last ACK
                                                 or failure; 1 Hz and on each ACK
    MAVLink out SET_POSITION_TARGET_LOCAL_NED    the command sampled now, [autopilot]
                                                 setpoint_rate (position; velocity and
                                                 acceleration as feed-forward; yaw, yaw
                                                 rate); COMMAND_LONG: set mode, arm, RTL
    MAVLink in  HEARTBEAT, LOCAL_POSITION_NED (or GLOBAL_POSITION_INT without it), ATTITUDE,
                HOME_POSITION / GPS_GLOBAL_ORIGIN, GPS_RAW_INT, SYS_STATUS /
                BATTERY_STATUS, COMMAND_ACK,
                MISSION_REQUEST_INT / MISSION_ACK (the fence's upload)
    parameters  --mavlink URL (udpin://HOST:PORT, udpout://, tcp://, serial:///dev/X:BAUD);
                [autopilot] flavour, setpoint_rate, stream_before_engage, battery_min,
                gps_fix_min, heartbeat_timeout; [region] origin, rotation, units (frames)

Sequence, as PX4's offboard rules ask: pre-flight checks (a heartbeat, a home / EKF origin,
a GPS fix, the battery, the vehicle fence uploaded as the autopilot's own geofence and
accepted: fence.py), then setpoints streamed for stream_before_engage (> 1 s) before
OFFBOARD (GUIDED) is asked for and the vehicle armed; while the command is fresh its
trajectory is streamed, a stale one turns into a hold setpoint inside the vehicle fence;
the mission's end asks for MAV_CMD_NAV_RETURN_TO_LAUNCH, and the bridge is done with the
mission only once the autopilot has answered it (`finished`). Every COMMAND_ACK is logged; a
refusal is counted (Health, so the run warns). If the link goes quiet the autopilot's own
failsafe acts (PX4: COM_OF_LOSS_T, COM_OBL_RC_ACT; ArduPilot: GUID_TIMEOUT).
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np

from smc import frames, gates
from smc.messages import AutopilotReport, TrajectoryCommand, VehicleState
from smc.runtime.service import Context, Service
from smc_services.autopilot_bridge import setpoints as sp
from smc_services.autopilot_bridge.fence import FenceUpload
from smc_services.autopilot_bridge.flavours import FLAVOURS, MAV_MODE_FLAG_SAFETY_ARMED
from smc_services.autopilot_bridge.link import Link, mavutil

mavlink = mavutil.mavlink
ACCEPTED = (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_IN_PROGRESS)


class AutopilotBridge(Service):
    role = "autopilot-bridge"

    def __init__(self, ctx: Context, link: Link | None = None):
        super().__init__(ctx)
        m, i = ctx.mission, ctx.ident
        if not 0 <= i < m.n_vehicles:
            raise ValueError(f"vehicle id {i} outside 0..{m.n_vehicles - 1} of the scenario")
        self.spec = m.scenario.autopilot
        self.flavour = FLAVOURS[self.spec.flavour]
        self.frame = frames.of_region(m.scenario.region)  # ValueError: no origin
        url = ctx.options.get("mavlink")
        if link is None and not url:
            raise ValueError("--mavlink: the autopilot's link is needed (e.g. "
                             "udpin://0.0.0.0:14540)")
        self.link = link or Link(url, sysid=self.spec.system_id)
        self.wall = time.monotonic  # the autopilot's rules are in its (real) time
        self.z_layer = m.altitudes[i]
        self.cmd: TrajectoryCommand | None = None
        self.last_rx: float | None = None
        self.last_issued = -1.0
        # what the autopilot said (wall time of the last heartbeat: the link's health)
        self.heartbeat: float | None = None
        self.armed = False
        self.mode_name = "unknown"
        self.origin: frames.Geodetic | None = None
        self.gps_fix = 0
        self.battery: float | None = None
        self.position: tuple[float, float, float, float, float, float] | None = None
        self._local_at = -math.inf  # wall time of the last LOCAL_POSITION_NED
        self.attitude: tuple[float, float] = (0.0, 0.0)  # yaw, yaw rate (NED)
        self.phase = "preflight"  # -> streaming -> engaged -> returning
        self._rtl_answered = False  # the autopilot acknowledged the return to launch
        self.stream_since: float | None = None
        self._said_preflight = ""
        self._since: float | None = None  # wall time pre-flight checks first failed
        self._others: set[tuple[int, int]] = set()  # other autopilots heard (ignored)
        # the vehicle fence, for the autopilot's own geofence (uploaded before arming)
        v = ctx.gates.fence.vertices
        lat, lon, _ = self.frame.to_geodetic(v[:, 0], v[:, 1], np.zeros(len(v)))
        self.fence = FenceUpload(self.link, list(zip(lat.tolist(), lon.tolist(),
                                                     strict=True)), ctx.log)
        self._hold: tuple[float, float] | None = None
        ctx.bus.subscribe(ctx.keys.command(i), TrajectoryCommand,
                          self.gated(ctx.gates.command, self.on_command))
        self._state_key, self._report_key = ctx.keys.state(i), ctx.keys.autopilot(i)
        self.last_event, self.refused = "", 0
        if link is None:  # a real link: be ready only with an autopilot behind it
            self.wait_for_autopilot(self.spec.connect_timeout)

    # -- interface -----------------------------------------------------------------------
    def start(self) -> None:
        self.ctx.clock.every(1.0 / self.spec.setpoint_rate, self.tick)
        self.ctx.clock.every(1.0 / self.ctx.mission.scenario.vehicle_sim.state_rate,
                             self._publish_state)
        self.ctx.clock.every(1.0, self.report)

    def report(self, event: str | None = None) -> None:
        """The autopilot's AutopilotReport (the coordinator puts it in MissionStatus);
        `event`: a new last ACK or failure. Before the go it is only kept."""
        if event:
            self.last_event = event
        if not self.ctx.clock.running():
            return
        self.ctx.bus.publish(self._report_key, AutopilotReport(
            vehicle=self.ctx.ident, t=self.ctx.clock.now(), mode=self.mode_name[:200],
            armed=self.armed, phase=self.phase, last=self.last_event[:200],
            refused=self.refused))

    def wait_for_autopilot(self, timeout: float) -> bool:
        """Before the go: listen until the autopilot has said who and where it is (a
        heartbeat, its origin, a position), at most `timeout` wall seconds, so that the
        bridge is ready (its liveliness token up) only with an autopilot behind it."""
        deadline = self.wall() + timeout
        while self.wall() < deadline:
            for msg in self.link.poll():
                self.on_mavlink(msg)
            if self.heartbeat is not None and self.origin is not None and \
                    self.position is not None:
                return True
            time.sleep(0.02)
        self.ctx.log.warning("vehicle %d: no autopilot heard in %.0f s (%s); it will not "
                             "arm until one is", self.ctx.ident, timeout,
                             self.preflight(self.wall()))
        return False

    def finished(self) -> bool:
        """Done with an ended mission once a vehicle that flew was told to return to launch
        and its autopilot answered (or it never flew): the bridge never leaves an armed
        vehicle in OFFBOARD with no setpoints (Context.over_by bounds the wait)."""
        if self.phase == "engaged":
            return False  # the next tick asks for RTL
        return self.phase != "returning" or self._rtl_answered

    def stop(self) -> None:
        self.link.close()

    def on_command(self, key: str, cmd: TrajectoryCommand) -> None:
        if cmd.vehicle != self.ctx.ident:
            self.ctx.rejections("TrajectoryCommand", key, "for another vehicle")
            return
        if cmd.issued <= self.last_issued:  # older than the one in effect (reordered)
            self.ctx.rejections("TrajectoryCommand", key, gates.SUPERSEDED)
            return
        self.cmd, self.last_issued, self.last_rx = cmd, cmd.issued, self.ctx.clock.now()
        self._hold = None
        if self.phase == "engaged":
            self._send_setpoint(self.ctx.clock.now())  # at once, not at the next tick

    def tick(self) -> None:
        now = self.ctx.clock.now()
        for msg in self.link.poll():
            self.on_mavlink(msg)
        self._advance(now)
        if self.phase in ("streaming", "engaged") and self.position is not None:
            self._send_setpoint(now)
        self.report_health()

    # -- the sequence ----------------------------------------------------------------------
    def _advance(self, now: float) -> None:
        wall = self.wall()
        if self.phase == "preflight":
            if self.heartbeat is not None:
                self.fence.tick(wall)
            problems = self.preflight(wall)
            if problems:
                if problems != self._said_preflight:  # a warning once it lasts a while
                    self._since = self._since or wall
                    level = logging.WARNING if wall - self._since > 3.0 else logging.INFO
                    self.ctx.log.log(level, "vehicle %d: not ready to arm: %s",
                                     self.ctx.ident, problems)
                    self._said_preflight = problems
                    self.report(f"not ready to arm: {problems}")
                return
            self.ctx.log.info("vehicle %d: pre-flight checks passed; streaming setpoints",
                              self.ctx.ident)
            self.phase, self.stream_since = "streaming", wall
            self.report("pre-flight checks passed")
        elif self.phase == "streaming" and wall - self.stream_since >= \
                self.spec.stream_before_engage:
            self._command(mavlink.MAV_CMD_DO_SET_MODE,
                          *self.flavour.set_mode_params(self.flavour.guided))
            self._command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
            if self.flavour.takeoff_first:  # ArduPilot: GUIDED setpoints only once airborne
                self._command(mavlink.MAV_CMD_NAV_TAKEOFF, *[0.0] * 6,
                              self.z_layer * self.frame.scale)  # metres above home
            self.phase = "engaged"
        if self.phase == "engaged" and now >= self.ctx.end:
            self.ctx.log.info("vehicle %d: mission over: return to launch", self.ctx.ident)
            self._command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)
            self.phase = "returning"
            self.report("mission over: return to launch")

    def preflight(self, wall: float) -> str:
        """What keeps the vehicle from arming ('' when nothing does)."""
        out = []
        if self.heartbeat is None or wall - self.heartbeat > self.spec.heartbeat_timeout:
            out.append("no heartbeat")
        if self.origin is None:
            out.append("no home position")
        if self.gps_fix < self.spec.gps_fix_min:
            out.append(f"GPS fix {self.gps_fix} < {self.spec.gps_fix_min}")
        if self.battery is None or self.battery < self.spec.battery_min:
            out.append(f"battery {self.battery if self.battery is not None else '?'} % "
                       f"< {self.spec.battery_min:g} %")
        if self.position is None:
            out.append("no local position")
        if not self.fence.accepted:
            out.append(f"fence not uploaded ({self.fence.state})")
        return ", ".join(out)

    def _send_setpoint(self, now: float) -> None:
        s = self.setpoint(now)
        self.link.mav.set_position_target_local_ned_send(
            int(self.wall() * 1e3) & 0xFFFFFFFF, *self.link.target,
            mavlink.MAV_FRAME_LOCAL_NED, s.type_mask, s.north, s.east, s.down, s.vn, s.ve,
            s.vd, s.an, s.ae, 0.0, s.yaw, s.yaw_rate)

    def setpoint(self, now: float) -> sp.Setpoint:
        """The command sampled now while it is fresh; otherwise a hold inside the fence."""
        fresh = self.last_rx is not None and \
            now - self.last_rx <= self.ctx.mission.scenario.vehicle_sim.command_timeout
        sample = sp.sample(self.cmd, now) if (fresh and self.cmd is not None) else None
        if sample is not None:
            return sp.track(self.frame, self.origin, *sample[:2], self.cmd.z, *sample[2:])
        x, y, _, heading = self._mission_position()
        if self._hold is None:
            self._hold = self.ctx.gates.fence.pulled_in(x, y)
            self.ctx.log.info("vehicle %d: no fresh command: holding at (%.1f, %.1f)",
                              self.ctx.ident, *self._hold)
        return sp.hold(self.frame, self.origin, *self._hold, self.z_layer, heading)

    def _command(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.link.mav.command_long_send(*self.link.target, command, 0, *p)
        self.ctx.log.info("vehicle %d: sent %s %s", self.ctx.ident, _name(command),
                          [round(x, 3) for x in params])

    # -- what the autopilot says -----------------------------------------------------------
    def on_mavlink(self, msg) -> None:
        """One message from the link: only the autopilot's own count, and only finite."""
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID or \
                    msg.type == mavlink.MAV_TYPE_GCS:
                return  # another ground station, a camera, ...
            source = (msg.get_srcSystem(), msg.get_srcComponent())
            if self.heartbeat is None:
                self.link.target = source  # the first autopilot heard is ours
                self.ctx.log.info("vehicle %d: autopilot is system %d, component %d",
                                  self.ctx.ident, *source)
            elif source != self.link.target:
                if source not in self._others:
                    self._others.add(source)
                    self.ctx.log.warning("vehicle %d: another autopilot on the link (system "
                                         "%d, component %d): ignored", self.ctx.ident,
                                         *source)
                return
            self.heartbeat = self.wall()
            self.armed = bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
            self.mode_name = self.flavour.mode_name(msg.custom_mode)
            return
        if msg.get_srcSystem() != self.link.target[0]:
            return
        handler = getattr(self, f"_on_{kind.lower()}", None)
        if handler is not None:
            handler(msg)

    def _on_local_position_ned(self, m) -> None:
        vals = (m.x, m.y, m.z, m.vx, m.vy, m.vz)
        if all(math.isfinite(v) for v in vals):
            self.position, self._local_at = vals, self.wall()

    def _on_global_position_int(self, m) -> None:
        """The position from GPS, NED about the origin, while no local one comes (1 s)."""
        if self.origin is None or self.wall() - self._local_at < 1.0:
            return
        lat, lon, alt = m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            return
        n, e, d = frames.ned_of(lat, lon, alt, self.origin)
        self.position = (float(n), float(e), float(d), m.vx / 100, m.vy / 100, m.vz / 100)

    def _on_attitude(self, m) -> None:
        if math.isfinite(m.yaw) and math.isfinite(m.yawspeed):
            self.attitude = (m.yaw, m.yawspeed)

    def _on_home_position(self, m) -> None:
        self._set_origin(m.latitude, m.longitude, m.altitude)

    def _on_gps_global_origin(self, m) -> None:
        self._set_origin(m.latitude, m.longitude, m.altitude)

    def _set_origin(self, lat_e7: int, lon_e7: int, alt_mm: int) -> None:
        lat, lon, alt = lat_e7 * 1e-7, lon_e7 * 1e-7, alt_mm * 1e-3
        if -90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt):
            if self.origin is None:
                self.ctx.log.info("vehicle %d: autopilot origin %.7f, %.7f, %.2f m",
                                  self.ctx.ident, lat, lon, alt)
            self.origin = frames.Geodetic(lat, lon, alt)

    def _on_gps_raw_int(self, m) -> None:
        self.gps_fix = int(m.fix_type)

    def _on_sys_status(self, m) -> None:
        if m.battery_remaining >= 0:
            self.battery = float(m.battery_remaining)

    _on_battery_status = _on_sys_status  # the same field, per battery

    def _on_mission_request_int(self, m) -> None:
        self.fence.on_request(m, self.wall())

    _on_mission_request = _on_mission_request_int  # older autopilots ask this way

    def _on_mission_ack(self, m) -> None:
        self.fence.on_ack(m)
        if not self.fence.accepted and self.fence.state.startswith("refused"):
            self.ctx.rejections("MISSION_ACK", "mavlink/fence", self.fence.state)
            self.refused += 1
        self.report(f"fence {self.fence.state}")

    def _on_command_ack(self, m) -> None:
        name, result = _name(m.command), _result(m.result)
        if m.command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH and self.phase == "returning":
            self._rtl_answered = True
        if m.result in ACCEPTED:
            self.ctx.log.info("vehicle %d: %s: %s", self.ctx.ident, name, result)
        else:
            self.ctx.log.warning("vehicle %d: %s refused: %s", self.ctx.ident, name, result)
            self.ctx.rejections("COMMAND_ACK", f"mavlink/{name}", result)
            self.refused += 1
        self.report(f"{name}: {result}")

    # -- state out ---------------------------------------------------------------------------
    def _mission_position(self) -> tuple[float, float, float, float]:
        n, e, d = self.position[:3]
        x, y, z = self.frame.from_ned(n, e, d, self.origin)
        return float(x), float(y), float(z), float(self.frame.heading_of(self.attitude[0]))

    def _publish_state(self) -> None:
        """The autopilot's latest estimate, at [vehicle_sim] state_rate."""
        if self.position is None or self.origin is None:
            return
        now = self.ctx.clock.now()
        x, y, z, heading = self._mission_position()
        vn, ve, vd = self.position[3:]
        vx, vy, vz = self.frame.velocity_from_enu(ve, vn, -vd)
        mode = self.flavour.our_mode(self.mode_name, self.armed)
        if self.phase in ("preflight", "streaming") and not self.armed:
            mode = "waiting"
        elif self.phase == "returning" and not self.armed:
            mode = "landed"
        self.ctx.bus.publish(self._state_key, VehicleState(
            vehicle=self.ctx.ident, t=now, x=x, y=y, z=z, heading=heading,
            speed=float(math.hypot(vx, vy)), turn_rate=-float(self.attitude[1]),
            vz=float(vz), mode=mode))


def _name(command: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"MAV_CMD {command}"


def _result(result: int) -> str:
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name.removeprefix("MAV_RESULT_").lower() if entry else f"result {result}"
