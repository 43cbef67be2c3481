"""mavlink-sim: one simulated vehicle behind a PX4 autopilot's MAVLink 2 face, standing where
a PX4 (SITL or real) would, with no Zenoh: `python -m smc_services.mavlink_sim --id N
--scenario S --mavlink URL [--speed F]`.

    MAVLink in   HEARTBEAT (a ground station's, noted), COMMAND_LONG / COMMAND_INT (each
                 answered by a COMMAND_ACK: ARM_DISARM, DO_SET_MODE with PX4's main/sub mode
                 in param2/3, NAV_TAKEOFF, NAV_LAND, NAV_RETURN_TO_LAUNCH, REQUEST_MESSAGE,
                 SET_MESSAGE_INTERVAL, GET_MESSAGE_INTERVAL, GET_HOME_POSITION,
                 REQUEST_AUTOPILOT_CAPABILITIES; any other: MAV_RESULT_UNSUPPORTED),
                 SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED, by type_mask),
                 PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET, PING, TIMESYNC
    MAVLink out  HEARTBEAT 1 Hz (MAV_TYPE by airframe, MAV_AUTOPILOT_PX4, PX4 custom mode),
                 LOCAL_POSITION_NED and ATTITUDE 50 Hz, GLOBAL_POSITION_INT 10, GPS_RAW_INT 5,
                 VFR_HUD 4, EXTENDED_SYS_STATE 2, SYS_STATUS and BATTERY_STATUS 1,
                 HOME_POSITION and GPS_GLOBAL_ORIGIN 0.5 (telemetry.RATES); AUTOPILOT_VERSION
                 on request; PARAM_VALUE; COMMAND_ACK
    parameters   --id N (system id N + 1, component 1), --scenario (its [[vehicles.start]]
                 pose for N, on the ground; [region] origin, rotation, units; [vehicle_sim]
                 airframe, limits, gains, wind, gusts, noise; [vehicles] v_max, layer),
                 --mavlink URL, --speed F (x real time, default 1); PX4 parameters
                 COM_OF_LOSS_T, COM_OBL_RC_ACT, COM_DISARM_LAND, COM_DISARM_PRFLT,
                 MIS_TAKEOFF_ALT, RTL_RETURN_ALT, MPC_XY_CRUISE, MPC_XY_VEL_MAX, MPC_LAND_SPEED
                 (params.table)

The vehicle flies the core's flight model (smc.autopilot, as vehicle-sim does) from its
start pose on the ground; its EKF origin and home are where it stands. Modes, arming and the
offboard rules are commander.py's, as PX4's offboard documentation says them. Every time
rule runs on the simulator's clock (x --speed). Every malformed or unexpected input is
logged once per kind and reason, counted, and ignored: it never moves the vehicle.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np

from smc import frames
from smc_services.mavlink_sim import params as px4_params
from smc_services.mavlink_sim import setpoint as sp
from smc_services.mavlink_sim.commander import ACCEPTED, DENIED, Commander
from smc_services.mavlink_sim.fence import Geofence
from smc_services.mavlink_sim.flight import Vehicle
from smc_services.mavlink_sim.link import Link, mavlink
from smc_services.mavlink_sim.telemetry import IDS, NAMES, Telemetry

UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
# the params a command needs finite (1-based), for the commands handled
NEEDS = {mavlink.MAV_CMD_COMPONENT_ARM_DISARM: (1,), mavlink.MAV_CMD_DO_SET_MODE: (1, 2, 3),
         mavlink.MAV_CMD_NAV_TAKEOFF: (), mavlink.MAV_CMD_NAV_LAND: (),
         mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: (), mavlink.MAV_CMD_REQUEST_MESSAGE: (1,),
         mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: (1, 2), mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: (1,),
         mavlink.MAV_CMD_GET_HOME_POSITION: (), mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: ()}
QUIET = ("SYSTEM_TIME",)  # said by ground stations, of no use here: ignored unlogged


class MavlinkSim:
    """The simulator: a link, the vehicle, its commander, its telemetry, one clock."""

    def __init__(self, mission, ident: int, link: Link, speed: float = 1.0,
                 clock=time.monotonic, log: logging.Logger | None = None):
        sc = mission.scenario
        self.log = log or logging.getLogger("smc.mavlink_sim")
        self.frame = frames.of_region(sc.region)  # ValueError without an origin
        self.link, self.speed, self.clock = link, speed, clock
        self.sysid = link.sysid
        self._wall0 = clock()
        spec = sc.vehicle_sim
        rng = np.random.default_rng([mission.seed, 0x4D41564C, ident])  # 'MAVL'
        x, y, h = (float(a[ident]) for a in (mission.start.x, mission.start.y,
                                             mission.start.heading))
        self.vehicle = Vehicle(spec, self.frame, x, y, h, rng)
        k = self.frame.scale
        self.origin = frames.Geodetic(*(float(c) for c in self.frame.to_geodetic(x, y, 0.0)))
        self.params = px4_params.Params(px4_params.table(
            mission.limits.v_max * k, spec.speed_max * k, float(mission.altitudes[ident]) * k))
        self.commander = Commander(self.vehicle, self.params, self.frame, self.origin, self.log)
        self.telemetry = Telemetry(link, self.vehicle, self.commander, self.frame, self.origin,
                                   spec, self.now())
        self.geofence = Geofence(link, self.frame, self.log)
        self.refused: dict[tuple[str, str], int] = {}
        self.gcs: tuple[int, int] | None = None
        self.handlers = {
            "HEARTBEAT": self.on_heartbeat, "COMMAND_LONG": self.on_command,
            "COMMAND_INT": self.on_command,
            "SET_POSITION_TARGET_LOCAL_NED": self.on_setpoint,
            "PARAM_REQUEST_LIST": self.on_param_list, "PARAM_REQUEST_READ": self.on_param_read,
            "PARAM_SET": self.on_param_set, "PING": self.on_ping, "TIMESYNC": self.on_timesync,
            "MISSION_COUNT": self.geofence.on_count, "MISSION_ITEM_INT": self.geofence.on_item}
        self.log.info("vehicle %d: system %d, %s on the ground at (%.1f, %.1f) = %.7f, %.7f; "
                      "%s", ident, self.sysid, spec.airframe, x, y, self.origin.lat,
                      self.origin.lon, self.commander.mode)

    def now(self) -> float:
        """The simulator's clock: seconds since start, x speed."""
        return (self.clock() - self._wall0) * self.speed

    def run(self, running) -> None:
        while running():
            wake = self.step()
            self.link.wait((wake - self.now()) / self.speed)

    def step(self) -> float:
        """Hear what came, fly to now, say what is due; when to come back."""
        t = self.now()
        for msg in self.link.poll():
            self.receive(msg, t)
        self.commander.update(t)
        s = self.vehicle.state
        if self.commander.armed and not self.vehicle.on_ground and \
                self.geofence.outside(float(s[0]), float(s[1])):
            self.commander.hold("geofence breached (GF_ACTION: Hold)")
        self.vehicle.fly(t, self.commander.task)
        self.telemetry.send_due(t)
        return min(self.telemetry.streams.first(),
                   self.vehicle.t + self.vehicle.spec.physics_dt)

    # -- one gate per message kind ------------------------------------------------------
    def receive(self, msg, t: float) -> None:
        if msg is None or msg.get_type() == "BAD_DATA":
            self.refuse("bytes", "not a MAVLink message (bad CRC, garbled or truncated)")
            return
        kind = msg.get_type()
        if msg.get_srcSystem() == self.sysid:
            self.refuse(kind, f"from our own system id {self.sysid}")
            return
        handler = self.handlers.get(kind)
        if handler is None:
            if kind not in QUIET:
                self.refuse(kind, "unexpected here")
            return
        handler(msg, t)

    def refuse(self, kind: str, why: str) -> None:
        """Count it; log it the first time for this kind and reason (values left out)."""
        key = (kind, why.split("=")[0].split(":")[0])
        self.refused[key] = self.refused.get(key, 0) + 1
        if self.refused[key] == 1:
            self.log.warning("%s ignored: %s (said once; counted from now on)", kind, why)

    def on_heartbeat(self, msg, t: float) -> None:
        if self.gcs is None:
            self.log.info("ground station heard: system %d component %d",
                          msg.get_srcSystem(), msg.get_srcComponent())
        self.gcs = (msg.get_srcSystem(), msg.get_srcComponent())

    def on_command(self, msg, t: float) -> None:
        kind = msg.get_type()
        if msg.target_system not in (0, self.sysid) or msg.target_component not in (0, 1):
            self.refuse(kind, f"for system {msg.target_system} component "
                              f"{msg.target_component}")
            return
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        p += [msg.param5, msg.param6, msg.param7] if kind == "COMMAND_LONG" else \
            [msg.x * 1e-7, msg.y * 1e-7, msg.z]
        bad = [i for i in NEEDS.get(msg.command, ()) if not math.isfinite(p[i - 1])]
        if bad:
            self.refuse(kind, f"command {msg.command}: param{bad[0]} = {p[bad[0] - 1]}")
            result = DENIED
        else:
            result = self.command(msg.command, p, t)
        self.link.mav.command_ack_send(msg.command, result, 0, 0, msg.get_srcSystem(),
                                       msg.get_srcComponent())

    def command(self, cmd: int, p: list[float], t: float) -> int:
        c = self.commander
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            return c.arm(p[0], p[1], t)
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:
            return c.set_mode(p[0], p[1], p[2], t)
        if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            return c.takeoff(p[6])
        if cmd == mavlink.MAV_CMD_NAV_LAND:
            return c.land()
        if cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return c.return_home()
        if cmd in (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL,
                   mavlink.MAV_CMD_SET_MESSAGE_INTERVAL):
            return self.message_command(cmd, int(p[0]), p[1], t)
        if cmd == mavlink.MAV_CMD_GET_HOME_POSITION:
            return self.message_command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                                        NAMES["HOME_POSITION"], 0.0, t)
        if cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return self.message_command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                                        NAMES["AUTOPILOT_VERSION"], 0.0, t)
        self.refuse("COMMAND", f"command {cmd} unsupported (answered UNSUPPORTED)")
        return UNSUPPORTED

    def message_command(self, cmd: int, msg_id: int, interval: float, t: float) -> int:
        name = IDS.get(msg_id)
        if name is None:
            self.refuse("COMMAND", f"message id {msg_id}: not one this autopilot sends")
            return UNSUPPORTED
        tel = self.telemetry
        if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            tel.at(t)
            tel.send(name)
        elif cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            if interval != -1 and interval < 0:
                self.refuse("COMMAND", f"message interval {interval} us: expected -1, 0 or > 0")
                return DENIED
            tel.streams.set_interval(name, interval, t)
        else:
            every = tel.streams.interval.get(name)
            self.link.mav.message_interval_send(msg_id, -1 if every is None else
                                                int(every * 1e6))
        return ACCEPTED

    def on_setpoint(self, msg, t: float) -> None:
        got = sp.parse(msg, self.sysid)
        if isinstance(got, str):
            self.refuse(msg.get_type(), got)
            return
        self.commander.setpoint(got, t)

    # -- parameters, ping, time -----------------------------------------------------------
    def _for_us(self, msg) -> bool:
        if msg.target_system in (0, self.sysid) and msg.target_component in (0, 1):
            return True
        self.refuse(msg.get_type(), f"for system {msg.target_system}")
        return False

    def on_param_list(self, msg, t: float) -> None:
        if self._for_us(msg):
            for p in self.params.params:
                self.link.mav.param_value_send(*self.params.value_fields(p))

    def on_param_read(self, msg, t: float) -> None:
        if not self._for_us(msg):
            return
        p = self.params.find(msg.param_id, msg.param_index)
        if p is None:
            self.refuse("PARAM_REQUEST_READ", f"no parameter {msg.param_id!r} "
                                              f"(index {msg.param_index})")
            return
        self.link.mav.param_value_send(*self.params.value_fields(p))

    def on_param_set(self, msg, t: float) -> None:
        if not self._for_us(msg):
            return
        p = self.params.find(msg.param_id, -1)
        if p is None:
            self.refuse("PARAM_SET", f"no parameter {msg.param_id!r}")
            return
        why = self.params.set(p, msg.param_value, msg.param_type)
        if why is not None:
            self.refuse("PARAM_SET", f"{p.name} = {why}: kept {self.params[p.name]:g}")
        else:
            self.log.info("Parameter %s = %g", p.name, self.params[p.name])
        self.link.mav.param_value_send(*self.params.value_fields(p))

    def on_ping(self, msg, t: float) -> None:
        if msg.target_system == 0:  # a request: answer it to its sender
            self.link.mav.ping_send(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                    msg.get_srcComponent())

    def on_timesync(self, msg, t: float) -> None:
        if msg.tc1 == 0:  # a request: our time (ns) and theirs back
            self.link.mav.timesync_send(int(t * 1e9), msg.ts1)

