"""PX4's commander and navigator, as far as the simulator needs them: arming and disarming,
the flight mode and the task it flies, the offboard rules and their failsafe, landing.

- Boots disarmed on the ground in AUTO.LOITER (Hold): with no RC, the manual modes (MANUAL,
  ALTCTL, POSCTL, ACRO, STABILIZED) are refused, and so is AUTO.MISSION (no mission).
- OFFBOARD is entered only once setpoints have streamed at > 2 Hz for > 1 s (setpoint.Stream),
  from the ground or in the air; it flies the newest setpoint. Without setpoints for
  COM_OF_LOSS_T it fails safe by COM_OBL_RC_ACT (Hold, Return or Land).
- Arming: on the ground, not in Return or Mission, in OFFBOARD only with the stream alive;
  armed without a takeoff for COM_DISARM_PRFLT it disarms. Disarming in the air is refused,
  forced or not (the simulator drops no vehicles).
- Takeoff climbs to MIS_TAKEOFF_ALT (or the command's altitude) and holds there; Land comes
  down at MPC_LAND_SPEED; Return climbs to RTL_RETURN_ALT, flies home, lands. COM_DISARM_LAND
  after touching down (in any mode) it disarms.
Positions are the mission frame's (scenario units); parameters are PX4's (m, m/s, s)."""

from __future__ import annotations

import math
from dataclasses import replace

from smc import autopilot as ap
from smc_services.mavlink_sim import px4
from smc_services.mavlink_sim.flight import Task, Vehicle
from smc_services.mavlink_sim.link import mavlink
from smc_services.mavlink_sim.setpoint import STREAM_FOR, Setpoint, Stream

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
FORCE = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: force
ARRIVED = 1.0  # m: a point is reached (takeoff altitude, home)
FAILSAFE = {3: px4.RETURNING, 4: px4.LANDING}  # COM_OBL_RC_ACT; any other value: Hold
MANUAL_MODES = (px4.MANUAL, px4.ALTCTL, px4.POSCTL, px4.ACRO, px4.STABILIZED, px4.RATTITUDE)


class Commander:
    def __init__(self, vehicle: Vehicle, params, frame, origin, log):
        """origin: the EKF origin (smc.frames.Geodetic) that setpoints are about."""
        self.vehicle, self.params, self.frame, self.log = vehicle, params, frame, log
        self.origin = origin
        self.k = frame.scale  # metres per mission unit
        s = vehicle.state
        self.home = (float(s[ap.X]), float(s[ap.Y]))
        self.mode = px4.HOLD
        self.armed = False
        self.armed_at = self.landed_at = -math.inf
        self.took_off = False  # since it was armed
        self.stream = Stream()
        self.offboard = Task()  # the newest setpoint, as a task
        self._offboard_z: float | None = None
        self.point = (self.home[0], self.home[1], 0.0)  # what Hold, Takeoff, Land keep
        self.rtl = "climb"  # -> home -> land
        self.task = Task()

    @property
    def landed_state(self) -> int:
        if self.vehicle.on_ground:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.mode == px4.TAKING_OFF:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.mode == px4.LANDING or (self.mode == px4.RETURNING and self.rtl == "land"):
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    # -- commands (each answers a MAV_RESULT) --------------------------------------------
    def arm(self, arm: float, force: float, t: float) -> int:
        v = self.vehicle
        if arm not in (0.0, 1.0):
            return self._no(DENIED, f"arm/disarm: param1 = {arm}: expected 1 or 0")
        if arm == 0.0:
            if not self.armed:
                return ACCEPTED
            if not v.on_ground:
                return self._no(DENIED, "disarm refused: in the air" +
                                (" (forced too: it would drop the vehicle)" if force == FORCE
                                 else ""))
            self._disarm("commanded")
            return ACCEPTED
        if self.armed:
            return ACCEPTED
        if self.mode in (px4.RETURNING, px4.Mode(px4.AUTO, px4.MISSION)):
            return self._no(DENIED, f"arming refused in {self.mode}: switch to Hold first")
        if self.mode == px4.OFFBOARD_MODE and self.stream.silent_for(t) > self._loss_t:
            return self._no(DENIED, "arming refused in OFFBOARD: no setpoints")
        self.armed, self.armed_at, self.took_off = True, t, False
        self.log.info("Armed in %s", self.mode)
        return ACCEPTED

    def set_mode(self, base: float, main: float, sub: float, t: float) -> int:
        if not int(base) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return self._no(DENIED, f"set mode: base mode {base}: only PX4 custom modes "
                                    f"(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)")
        if not (main == int(main) and sub == int(sub)):
            return self._no(DENIED, f"set mode: main {main}, sub {sub}: expected integers")
        want = px4.Mode(int(main), int(sub) if int(main) == px4.AUTO else 0)
        if want == self.mode:
            return ACCEPTED
        if want == px4.OFFBOARD_MODE:
            return self.start_offboard(t)
        if want == px4.HOLD:
            self._hold("commanded")
            return ACCEPTED
        if want == px4.TAKING_OFF:
            return self.takeoff(math.nan)
        if want == px4.LANDING:
            return self.land()
        if want == px4.RETURNING:
            return self.return_home()
        if want.main in MANUAL_MODES:
            return self._no(DENIED, f"{want} refused: no manual control (RC) on this vehicle")
        return self._no(DENIED, f"{want} refused: " +
                        ("no mission uploaded" if want.main == px4.AUTO else "unknown mode"))

    def start_offboard(self, t: float) -> int:
        streamed = self.stream.alive_for(t)
        if streamed <= STREAM_FOR:
            return self._no(REJECTED, f"OFFBOARD refused: setpoints have streamed for "
                                      f"{streamed:.2f} s (> 2 Hz for > {STREAM_FOR:g} s needed)")
        self._switch(px4.OFFBOARD_MODE, f"setpoints streaming for {streamed:.1f} s")
        return ACCEPTED

    def takeoff(self, altitude_amsl: float) -> int:
        if not self.armed:
            return self._no(REJECTED, "takeoff refused: disarmed (arm first)")
        if math.isfinite(altitude_amsl):
            z = (altitude_amsl - self.frame.origin.alt) / self.k
        else:
            z = self.params["MIS_TAKEOFF_ALT"] / self.k
        if z * self.k < 0.5:
            return self._no(DENIED, f"takeoff refused: altitude {z * self.k:.1f} m above "
                                    f"home (at least 0.5 m)")
        s = self.vehicle.state
        self.point = (float(s[ap.X]), float(s[ap.Y]), max(z, float(s[ap.Z])))
        self._switch(px4.TAKING_OFF, f"to {self.point[2] * self.k:.1f} m")
        return ACCEPTED

    def land(self) -> int:
        s = self.vehicle.state
        self.point = (float(s[ap.X]), float(s[ap.Y]), 0.0)
        self._switch(px4.LANDING, "here")
        return ACCEPTED

    def return_home(self) -> int:
        if self.vehicle.on_ground:
            return self._no(DENIED, "Return refused: on the ground")
        self.rtl = "climb"
        s = self.vehicle.state
        self.point = (float(s[ap.X]), float(s[ap.Y]),
                      max(float(s[ap.Z]), self.params["RTL_RETURN_ALT"] / self.k))
        self._switch(px4.RETURNING, f"home at {self.point[2] * self.k:.1f} m")
        return ACCEPTED

    def setpoint(self, sp: Setpoint, t: float) -> None:
        """The newest offboard setpoint (NED about the EKF origin), as a task."""
        self.stream.heard(t)
        f, k, s = self.frame, self.k, self.vehicle.state
        north, east = sp.position if sp.position is not None else (0.0, 0.0)
        x, y, z = (float(c) for c in f.from_ned(north, east, sp.down or 0.0,
                                                about=self.origin))
        vx, vy, _ = f.velocity_from_enu(*reversed(sp.velocity or (0.0, 0.0)))
        ax, ay, _ = f.velocity_from_enu(*reversed(sp.accel or (0.0, 0.0)))
        task = Task(t0=t, yaw=sp.yaw, yaw_rate=sp.yaw_rate, vx=float(vx), vy=float(vy),
                    ax=float(ax), ay=float(ay), speed=self.params["MPC_XY_VEL_MAX"] / k)
        if sp.position is None:  # a velocity from where it is now
            task = replace(task, kind="velocity", x=float(s[ap.X]), y=float(s[ap.Y]))
        else:  # a point, with the velocity as feed-forward if given
            task = replace(task, kind="goto" if sp.velocity is None else "track", x=x, y=y)
        if sp.down is not None:
            self._offboard_z = z
        elif sp.vd is not None:
            self._offboard_z = None
            task = replace(task, climb=-sp.vd / k)
        elif self._offboard_z is None:  # silent on the vertical: hold the altitude
            self._offboard_z = float(s[ap.Z])
        self.offboard = task if task.climb is not None else replace(task, z=self._offboard_z)

    # -- time ---------------------------------------------------------------------------
    def update(self, t: float) -> None:
        """Failsafes, the land detector, auto-disarm, the end of a takeoff or a Return's
        leg; then the task of the mode."""
        v, p = self.vehicle, self.params
        s = v.state
        if not v.on_ground:
            self.took_off, self.landed_at = True, math.inf
        elif self.took_off and self.landed_at == math.inf:
            self.landed_at = t
            self.log.info("Landed (%s)", self.mode)
        if self.mode == px4.OFFBOARD_MODE and self.stream.silent_for(t) > self._loss_t:
            mode = FAILSAFE.get(int(p["COM_OBL_RC_ACT"]), px4.HOLD)
            self.log.warning("Offboard setpoints lost for %.2f s (COM_OF_LOSS_T %.2f s): "
                             "failsafe %s", self.stream.silent_for(t), self._loss_t, mode)
            if mode == px4.RETURNING and not v.on_ground:
                self.return_home()
            elif mode == px4.LANDING:
                self.land()
            else:
                self._hold("failsafe")
        if self.armed and v.on_ground:
            if self.took_off and 0 < p["COM_DISARM_LAND"] <= t - self.landed_at:
                self._disarm("landed (COM_DISARM_LAND)")
            elif not self.took_off and 0 < p["COM_DISARM_PRFLT"] <= t - self.armed_at:
                self._disarm("no takeoff (COM_DISARM_PRFLT)")
        if self.mode == px4.TAKING_OFF and s[ap.Z] >= self.point[2] - ARRIVED / self.k:
            self._switch(px4.HOLD, "takeoff done")  # holding the takeoff's point
        if self.mode == px4.RETURNING:
            self._return_leg()
        self.task = self._task()

    def _task(self) -> Task:
        p, k = self.params, self.k
        if not self.armed:
            return Task()
        if self.mode == px4.OFFBOARD_MODE:
            return self.offboard
        x, y, z = self.point
        cruise = p["MPC_XY_CRUISE"] / k
        if self.mode == px4.TAKING_OFF and self.vehicle.on_ground and self.vehicle.fixed_wing:
            return Task("launch", z=z)
        landing = self.mode == px4.LANDING or (self.mode == px4.RETURNING and
                                               self.rtl == "land")
        if landing:
            return Task("goto", x=x, y=y, speed=cruise, climb=-p["MPC_LAND_SPEED"] / k)
        if self.mode == px4.RETURNING and self.rtl == "home":
            x, y = self.home
        return Task("goto", x=x, y=y, speed=cruise, z=z)

    def _return_leg(self) -> None:
        s = self.vehicle.state
        if self.rtl == "climb" and s[ap.Z] >= self.point[2] - ARRIVED / self.k:
            self.rtl = "home"
            self.log.info("Return: at %.1f m, flying home", s[ap.Z] * self.k)
        near = ARRIVED / self.k
        if self.vehicle.fixed_wing:  # it circles home: land from the circle
            near = 3 * self.params["MPC_XY_CRUISE"] / self.vehicle.spec.turn_rate_max / self.k
        if self.rtl == "home" and math.hypot(s[ap.X] - self.home[0],
                                             s[ap.Y] - self.home[1]) < near:
            self.rtl = "land"
            self.point = (self.home[0], self.home[1], 0.0)
            self.log.info("Return: home, landing")

    # -- helpers ------------------------------------------------------------------------
    @property
    def _loss_t(self) -> float:
        return self.params["COM_OF_LOSS_T"]

    def hold(self, why: str) -> None:
        """Hold where it is now (a failsafe's, or the geofence's action)."""
        self._hold(why)

    def _hold(self, why: str) -> None:
        s = self.vehicle.state
        self.point = (float(s[ap.X]), float(s[ap.Y]), float(s[ap.Z]))
        self._switch(px4.HOLD, why)

    def _switch(self, mode: px4.Mode, why: str) -> None:
        if mode != self.mode:
            self.log.info("Mode %s -> %s (%s)", self.mode, mode, why)
        self.mode = mode

    def _disarm(self, why: str) -> None:
        self.armed = False
        self.log.info("Disarmed: %s", why)

    def _no(self, result: int, why: str) -> int:
        self.log.warning("%s", why)
        return result
