"""What the simulator says, as PX4 says it: each message built from the vehicle and the
commander at one instant, streamed at the rates of RATES (Hz of the simulator's clock;
MAV_CMD_SET_MESSAGE_INTERVAL changes them) or sent once when asked (MAV_CMD_REQUEST_MESSAGE).

Positions are the state estimate (truth plus [vehicle_sim] noise, drawn once per instant):
LOCAL_POSITION_NED about the EKF origin, GLOBAL_POSITION_INT / GPS_RAW_INT on the earth
(altitudes are [region] origin's plus height, as MSL). Health, as MAVSDK reads it: SYS_STATUS
has gyro, accelerometer, magnetometer, barometer, GPS, AHRS and battery present, enabled and
healthy, and the pre-arm check passed; GPS_RAW_INT a 3D fix. The battery (4S) drains
linearly over ENDURANCE s armed; nothing fails safe on it."""

from __future__ import annotations

import math

from smc import autopilot as ap
from smc.frames import wrap
from smc_services.mavlink_sim import px4
from smc_services.mavlink_sim.link import mavlink

RATES = {"HEARTBEAT": 1.0, "SYS_STATUS": 1.0, "BATTERY_STATUS": 1.0, "GPS_RAW_INT": 5.0,
         "LOCAL_POSITION_NED": 50.0, "ATTITUDE": 50.0, "GLOBAL_POSITION_INT": 10.0,
         "HOME_POSITION": 0.5, "GPS_GLOBAL_ORIGIN": 0.5, "EXTENDED_SYS_STATE": 2.0,
         "VFR_HUD": 4.0}
ON_REQUEST = ("AUTOPILOT_VERSION",)
ENDURANCE = 1800.0  # s armed on a full battery
SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_AHRS
           | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY)
NAMES = {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in (*RATES, *ON_REQUEST)}
IDS = {i: name for name, i in NAMES.items()}


class Streams:
    """Each message's interval and when it is next due."""

    def __init__(self, t: float):
        self.interval = {name: 1.0 / hz for name, hz in RATES.items()}
        self.next = dict.fromkeys(RATES, t)

    def due(self, t: float) -> list[str]:
        out = [name for name, when in self.next.items() if when <= t]
        for name in out:  # the next slot of its grid after t: late, it skips, never bursts
            when, every = self.next[name], self.interval[name]
            self.next[name] = when + every * (math.floor((t - when) / every) + 1)
        return out

    def first(self) -> float:
        return min(self.next.values(), default=math.inf)

    def set_interval(self, name: str, us: float, t: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL's interval: microseconds, -1 stops, 0 the default."""
        if us < 0:
            self.interval.pop(name, None)
            self.next.pop(name, None)
            return
        self.interval[name] = us * 1e-6 if us > 0 else 1.0 / RATES.get(name, 1.0)
        self.next[name] = t


class Telemetry:
    """The messages, sent on the link from the simulator's vehicle and commander."""

    def __init__(self, link, vehicle, commander, frame, origin, spec, t: float):
        self.mav, self.vehicle, self.cmdr = link.mav, vehicle, commander
        self.frame, self.origin, self.spec = frame, origin, spec
        self.airframe = px4.MAV_TYPE[spec.airframe]
        self.streams = Streams(t)
        self.home_geo = frame.to_geodetic(*commander.home, 0.0)
        self.t = t
        self._est = None  # the estimate at self.t: (x, y, z, vx, vy, vz, yaw)
        self._energy = 1.0  # battery left, 0..1
        self._last_attitude = (0.0, 0.0, t)

    def send_due(self, t: float) -> None:
        names = self.streams.due(t)
        if names:
            self.at(t)
            for name in names:
                self.send(name)

    def at(self, t: float) -> None:
        """The instant the next messages describe."""
        if self.cmdr.armed:
            self._energy = max(0.0, self._energy - (t - self.t) / ENDURANCE)
        self.t, self._est = t, None

    def send(self, name: str) -> None:
        getattr(self, "_" + name.lower())()

    # -- the estimate ---------------------------------------------------------------
    @property
    def estimate(self):
        if self._est is None:
            v, sp = self.vehicle, self.spec
            s = v.state
            n = v.rng.standard_normal(6)
            if v.on_ground:
                n[3:5] = 0.0  # standing still is known
            vgx, vgy = v.ground_velocity
            self._est = (s[ap.X] + sp.noise_position * n[0], s[ap.Y] + sp.noise_position * n[1],
                         s[ap.Z] + sp.noise_position * n[2],
                         vgx + sp.noise_velocity * n[3], vgy + sp.noise_velocity * n[4],
                         0.0 if v.on_ground else s[ap.VZ], v.yaw + sp.noise_heading * n[5])
        return self._est

    def _ned(self):
        x, y, z, vx, vy, vz, _ = self.estimate
        n, e, d = self.frame.to_ned(x, y, z, about=self.origin)
        ve, vn, vu = self.frame.velocity_to_enu(vx, vy, vz)
        return float(n), float(e), float(d), float(vn), float(ve), -float(vu)

    def _geodetic(self):
        x, y, z = self.estimate[:3]
        return (float(c) for c in self.frame.to_geodetic(x, y, z))

    @property
    def _ms(self) -> int:
        return int(self.t * 1000) & 0xFFFFFFFF

    # -- messages -------------------------------------------------------------------
    def _heartbeat(self):
        c = self.cmdr
        self.mav.heartbeat_send(
            self.airframe, mavlink.MAV_AUTOPILOT_PX4, px4.base_mode(c.mode, c.armed),
            c.mode.custom_mode,
            mavlink.MAV_STATE_ACTIVE if c.armed else mavlink.MAV_STATE_STANDBY)

    def _sys_status(self):
        healthy = SENSORS | mavlink.MAV_SYS_STATUS_PREARM_CHECK
        volts, amps, left = self._battery()
        self.mav.sys_status_send(SENSORS, SENSORS, healthy, 200, volts, amps, left,
                                 0, 0, 0, 0, 0, 0)

    def _battery(self):
        """(mV, cA, %) of the 4S battery now."""
        volts = int(1000 * (14.0 + 2.8 * self._energy))
        amps = 1000 if self.cmdr.armed else 50
        return volts, amps, int(round(100 * self._energy))

    def _battery_status(self):
        volts, amps, left = self._battery()
        used = int(5000 * (1 - self._energy))  # mAh of a 5000 mAh pack
        self.mav.battery_status_send(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767,
            [volts] + [65535] * 9, amps, used, -1, left,
            int(self._energy * ENDURANCE), mavlink.MAV_BATTERY_CHARGE_STATE_OK)

    def _gps_raw_int(self):
        lat, lon, alt = self._geodetic()
        vx, vy = self.estimate[3:5]
        ve, vn, _ = self.frame.velocity_to_enu(vx, vy)
        cog = math.degrees(math.atan2(float(ve), float(vn))) % 360.0
        self.mav.gps_raw_int_send(
            int(self.t * 1e6), mavlink.GPS_FIX_TYPE_3D_FIX, round(lat * 1e7), round(lon * 1e7),
            round(alt * 1000), 80, 120, round(100 * math.hypot(ve, vn)), round(cog * 100) %
            36000, 14)

    def _local_position_ned(self):
        self.mav.local_position_ned_send(self._ms, *self._ned())

    def _global_position_int(self):
        lat, lon, alt = self._geodetic()
        _, _, d, vn, ve, vd = self._ned()
        hdg = round(math.degrees(self.estimate[6]) % 360.0 * 100) % 36000
        self.mav.global_position_int_send(
            self._ms, round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
            round((alt - self.home_geo[2]) * 1000), round(vn * 100), round(ve * 100),
            round(vd * 100), hdg)

    def _attitude(self):
        """Roll and pitch from the achieved acceleration (a multirotor's tilt, a fixed wing's
        bank), yaw and its rate from the vehicle; body rates of roll and pitch by difference."""
        v, s = self.vehicle, self.vehicle.state
        yaw = self.estimate[6]
        ae, an, _ = self.frame.velocity_to_enu(s[ap.AX], s[ap.AY])  # m/s^2
        fwd = float(an) * math.cos(yaw) + float(ae) * math.sin(yaw)
        right = -float(an) * math.sin(yaw) + float(ae) * math.cos(yaw)
        g = self.spec.gravity * self.frame.scale
        roll, pitch = math.atan2(right, g), -math.atan2(fwd, g)
        if v.on_ground:
            roll = pitch = 0.0
        r0, p0, t0 = self._last_attitude
        dt = self.t - t0
        rates = ((roll - r0) / dt, (pitch - p0) / dt) if dt > 0 else (0.0, 0.0)
        self._last_attitude = (roll, pitch, self.t)
        self.mav.attitude_send(self._ms, roll, pitch, float(wrap(yaw)), *rates, v.yaw_rate)

    def _home_position(self):
        lat, lon, alt = self.home_geo
        n, e, d = self.frame.to_ned(*self.cmdr.home, 0.0, about=self.origin)
        self.mav.home_position_send(round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
                                    float(n), float(e), float(d), [1.0, 0.0, 0.0, 0.0],
                                    0.0, 0.0, 0.0, int(self.t * 1e6))

    def _gps_global_origin(self):
        o = self.origin
        self.mav.gps_global_origin_send(round(o.lat * 1e7), round(o.lon * 1e7),
                                        round(o.alt * 1000), int(self.t * 1e6))

    def _extended_sys_state(self):
        self.mav.extended_sys_state_send(mavlink.MAV_VTOL_STATE_UNDEFINED,
                                         self.cmdr.landed_state)

    def _vfr_hud(self):
        x, y, z, vx, vy, vz, yaw = self.estimate
        v = self.vehicle
        air = math.hypot(v.state[ap.VX], v.state[ap.VY])  # the velocity through the air
        k = self.frame.scale
        _, _, alt = self._geodetic()
        self.mav.vfr_hud_send(0.0 if v.on_ground else air * k, math.hypot(vx, vy) * k,
                              round(math.degrees(yaw)) % 360, 50 if self.cmdr.armed else 0,
                              alt, vz * k)

    def _autopilot_version(self):
        sysid = self.mav.srcSystem
        self.mav.autopilot_version_send(px4.CAPABILITIES, px4.FLIGHT_SW_VERSION, 0, 0, 0,
                                        [0] * 8, [0] * 8, [0] * 8, 0, 0, sysid)
