"""The simulated vehicle behind the MAVLink face: the core's flight model (smc.autopilot: the
tracking autopilot, the airframe's limits, wind and gusts) in the mission frame, one Task at a
time, and what a PX4 vehicle has besides: it stands on the ground until a task lifts it, it
touches down when it reaches the ground (the land detector), and it has a yaw of its own (a
helicopter turns its nose where it is told at YAW_RATE_MAX; a fixed wing points along its
track). A fixed wing cannot hover: where a helicopter holds a point it circles it (radius
LOITER_RADII turning radii), and it leaves the ground only by a launch straight ahead."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from smc import autopilot as ap
from smc.frames import wrap

YAW_RATE_MAX = math.radians(45.0)  # rad/s, PX4's MPC_YAWRAUTO_MAX
LOITER_RADII = 1.5  # a fixed wing's loiter circle, in turning radii at its loiter speed
LAUNCH = 1.2  # a fixed wing's launch airspeed, in stall speeds
GROUND = 0.01  # m: below this a vehicle on its way down has touched the ground


@dataclass(frozen=True)
class Task:
    """What to fly, in the mission frame (scenario units, z up): 'ground' (stay there),
    'goto' a point at up to `speed`, 'track' a point with velocity and acceleration
    feed-forward, fly at a 'velocity' from (x, y) at time t0, or 'launch' straight ahead.
    Vertically: hold altitude z, or climb at `climb` (units/s, negative down), or neither:
    hold the altitude it has. yaw (NED, rad) or yaw_rate (rad/s), or neither: keep it."""

    kind: str = "ground"
    x: float = 0.0
    y: float = 0.0
    speed: float = 0.0
    vx: float = 0.0
    vy: float = 0.0
    ax: float = 0.0
    ay: float = 0.0
    t0: float = 0.0
    z: float | None = None
    climb: float | None = None
    yaw: float | None = None
    yaw_rate: float | None = None

    def wants_up(self, lift: float) -> bool:
        """Does it ask a vehicle on the ground to rise more than `lift`?"""
        if self.kind == "ground":
            return False
        return (self.z is not None and self.z > lift) or (self.climb or 0.0) > 0


class Vehicle:
    """One simulated vehicle: the kernel's state vector, its wind, its yaw, its clock."""

    def __init__(self, spec, frame, x: float, y: float, heading: float, rng):
        self.spec, self.frame, self.rng = spec, frame, rng
        self.params = ap.params_vector(spec)
        self.fixed_wing = spec.airframe == "fixed-wing"
        wind_dir = rng.uniform(-math.pi, math.pi)
        self.wind = (spec.wind_speed * math.cos(wind_dir), spec.wind_speed * math.sin(wind_dir))
        self.state = np.zeros(ap.STATE_SIZE)
        self.state[ap.X], self.state[ap.Y], self.state[ap.HEADING] = x, y, heading
        self.yaw = float(frame.yaw_of(heading))
        self.yaw_rate = 0.0
        self.t = 0.0
        self.on_ground = True
        self.lift = 0.3 / frame.scale  # a task must ask for more than 0.3 m to lift off
        self._circle = None  # (key, reference arrays) of a fixed wing's loiter circle
        self._empty = np.zeros(2)
        self._pin()
        self._load_kernel()

    @property
    def ground_velocity(self) -> tuple[float, float]:
        if self.on_ground:
            return 0.0, 0.0
        s = self.state
        return (s[ap.VX] + self.wind[0] + s[ap.GX], s[ap.VY] + self.wind[1] + s[ap.GY])

    def fly(self, t_end: float, task: Task) -> None:
        """Fly `task` from self.t to t_end (whole physics steps; the rest waits)."""
        dt = self.spec.physics_dt
        n = int((t_end - self.t) / dt + 1e-9)
        if n <= 0:
            return
        if self.on_ground:
            if not task.wants_up(self.lift) or (self.fixed_wing and task.kind != "launch"):
                self.t += n * dt
                return
            self._lift_off()
        s = self.state
        kmode, ref, goal, speed = self._horizontal(task)
        if task.z is not None:
            z_ref = task.z
        elif task.climb is not None:
            z_ref = s[ap.Z] + task.climb / max(self.spec.kz, 1e-6)
        else:
            z_ref = s[ap.Z]
        noise = self.rng.standard_normal((n, 2))
        ap.fly(s, n, dt, self.t, kmode, *ref, goal[0], goal[1], speed, z_ref, self.wind[0],
               self.wind[1], noise, self.params)
        self._turn(task, n * dt)
        self.t += n * dt
        if s[ap.Z] <= GROUND / self.frame.scale and s[ap.VZ] <= 0:
            self.on_ground = True  # touched down
            self._pin()

    # -- helpers ---------------------------------------------------------------------
    def _load_kernel(self) -> None:
        """Have numba load (or compile) the kernel now, with the argument types fly() passes:
        loaded at the first step in the air, it stopped the loop and its heartbeat for 0.3 s,
        and for 1 to over 2 s on a loaded machine, where a PX4 never stops."""
        ap.fly(self.state.copy(), 0, self.spec.physics_dt, 0.0, ap.GOTO, *(self._empty,) * 7,
               0.0, 0.0, 0.0, 0.0, 0.0, 0.0, np.zeros((0, 2)), self.params)

    def _horizontal(self, task: Task):
        """The kernel's mode, reference arrays, goal and speed for the task."""
        none = (self._empty,) * 7
        if task.kind == "goto":
            if self.fixed_wing:
                circle = self._loiter(task)
                if circle is not None:
                    return ap.TRACK, circle, (0.0, 0.0), 0.0
            return ap.GOTO, none, (task.x, task.y), task.speed
        if task.kind in ("track", "velocity"):
            far = 1e4  # s: the feed-forward holds until the next task
            t = np.array([task.t0, task.t0 + far])
            if task.kind == "track":
                x, y = np.full(2, task.x), np.full(2, task.y)
            else:
                x, y = task.x + task.vx * (t - task.t0), task.y + task.vy * (t - task.t0)
            ref = (t, x, y, np.full(2, task.vx), np.full(2, task.vy), np.full(2, task.ax),
                   np.full(2, task.ay))
            return ap.TRACK, ref, (0.0, 0.0), 0.0
        return ap.HOLD_VELOCITY, none, (0.0, 0.0), 0.0  # launch: straight ahead

    def _loiter(self, task: Task):
        """A fixed wing's circle about the task's point once it is near (else None)."""
        spec = self.spec
        v = min(max(task.speed, LAUNCH * spec.stall_speed), spec.speed_max)
        w = min(spec.turn_rate_max, self.params[11] / v)
        r = LOITER_RADII * v / w
        s = self.state
        dx, dy = s[ap.X] - task.x, s[ap.Y] - task.y
        if math.hypot(dx, dy) > 2 * r:
            return None
        key = (task.x, task.y, r, v)
        if self._circle is None or self._circle[0] != key or self.t > self._circle[1][0][-2]:
            om = v / r  # counter-clockwise from where it is now
            t = self.t + np.arange(0.0, 4 * math.pi / om, 0.1)
            th = math.atan2(dy, dx) + om * (t - self.t)
            c, si = np.cos(th), np.sin(th)
            ref = (t, task.x + r * c, task.y + r * si, -v * si, v * c, -v * om * c,
                   -v * om * si)
            self._circle = (key, ref)
        return self._circle[1]

    def _turn(self, task: Task, dt: float) -> None:
        if self.fixed_wing:  # the nose along the track
            yaw = float(self.frame.yaw_of(self.state[ap.HEADING]))
            self.yaw_rate, self.yaw = float(wrap(yaw - self.yaw)) / dt, yaw
            return
        if task.yaw is not None:
            rate = float(wrap(task.yaw - self.yaw)) / dt
        else:
            rate = task.yaw_rate or 0.0
        self.yaw_rate = min(max(rate, -YAW_RATE_MAX), YAW_RATE_MAX)
        self.yaw = float(wrap(self.yaw + self.yaw_rate * dt))

    def _lift_off(self) -> None:
        s = self.state
        self.on_ground = False
        if self.fixed_wing:  # launched along its heading
            v = min(LAUNCH * self.spec.stall_speed, self.spec.speed_max)
            s[ap.VX], s[ap.VY] = v * math.cos(s[ap.HEADING]), v * math.sin(s[ap.HEADING])

    def _pin(self) -> None:
        """On the ground: still, level, holding its place against the wind."""
        s = self.state
        s[ap.Z] = s[ap.VZ] = s[ap.AX] = s[ap.AY] = 0.0
        s[ap.VX], s[ap.VY] = -self.wind[0] - s[ap.GX], -self.wind[1] - s[ap.GY]
        self.yaw_rate = 0.0
