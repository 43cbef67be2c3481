"""vehicle-sim: one simulated vehicle and its trajectory-tracking autopilot.

    subscribes  smc/<m>/vehicle/<id>/command     TrajectoryCommand (eq. 33)
    publishes   smc/<m>/vehicle/<id>/state       VehicleState, estimate, [vehicle_sim] state_rate
                smc/<m>/sim/vehicle/<id>/truth   TruePose (sim-only: sensor and record);
                                                 both with STATE_HISTORY s of history, for
                                                 the recorder to recover what is lost
    parameters  [vehicle_sim]: gains, lag, limits, wind, noise, latency, command_timeout;
                [vehicles]: start pose, altitude layer Z_d, v_max (return speed);
                [mission] duration: the flight time T_f (or the shorter mission the
                launcher announced): then it returns to its start and lands

Modes, as PX4's failsafes: waiting (no command yet, holds its velocity), tracking, loiter
(command stale for longer than command_timeout: holds where it is), rtl (T_f spent: returns
to its start), landing, landed.

Restarts: the simulated vehicle's physics lives in this process, but a real vehicle keeps
flying while its companion process restarts. So with a state folder the simulator
checkpoints the vehicle (state vector, wind, mode, loiter point, the command in effect and
those pending) every CHECKPOINT_PERIOD of mission time, and a restarted one flies on from
the checkpoint to now under the same autopilot logic (the command in effect to its end,
then loiter once it is stale) instead of reappearing at its start pose.

Late ticks: a state goes out for each state period flown. A simulator held up (a loaded
machine, a mission sped up 50x where a period is 2 ms of wall time) flies through each tick
it missed and reports it, in time order, SPACING of a period apart (twice the router's
per-key limit, smc.runtime.rate_limits, which drops samples closer together); held up for
more than the coordinator's stale_timeout (2 s of mission time: no older state is planned
on), it flies straight to now and the states between are lost, as is a state that
waited that long to be sent (a host too busy to send each would fall ever further behind).
The states and true poses are kept with history (roles.Role.kept), and the recorder
recovers what is lost on the way: the router drops a state that reaches it closer than its
limit to the one before, as two do when a busy sender's or router's threads send or read
them together; a datalink drops them too.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from smc import autopilot as ap
from smc import gates
from smc.messages import TrajectoryCommand, TruePose, VehicleState
from smc.runtime import checkpoint, rate_limits, roles
from smc.runtime.service import Context, Service

CHECKPOINT_PERIOD = 1.0  # s of mission time between checkpoints (with a state folder)
STATE_HISTORY = 5.0  # s of mission time: the states (and true poses) kept for a recovering
# subscriber
SPACING = 2.0 / rate_limits.HEADROOM  # of a period: the least time between two states


class VehicleSim(Service):
    role = "vehicle-sim"

    def __init__(self, ctx: Context):
        super().__init__(ctx)
        m = ctx.mission
        i = ctx.ident
        if not 0 <= i < m.n_vehicles:
            raise ValueError(f"vehicle id {i} outside 0..{m.n_vehicles - 1} of the scenario")
        self.spec = m.scenario.vehicle_sim
        self.params = ap.params_vector(self.spec)
        self.cruise = m.limits.v_max
        self.rng = ctx.rng(self.role)
        wind_dir = self.rng.uniform(-math.pi, math.pi)
        self.wind = (self.spec.wind_speed * math.cos(wind_dir),
                     self.spec.wind_speed * math.sin(wind_dir))
        s = np.zeros(ap.STATE_SIZE)
        h, v0 = m.start.heading[i], m.start.speed[i]
        s[ap.X], s[ap.Y], s[ap.Z] = m.start.x[i], m.start.y[i], m.start_z[i]
        s[ap.VX] = v0 * math.cos(h) - self.wind[0]  # air velocity giving ground speed v0
        s[ap.VY] = v0 * math.sin(h) - self.wind[1]
        s[ap.HEADING] = h
        self.state = s
        self.home = (s[ap.X], s[ap.Y])
        self.z_ref = m.altitudes[i]
        self.t = 0.0
        self.mode = "waiting"
        self.hold = (s[ap.X], s[ap.Y])
        self.pending: deque = deque()  # (activation time, reference arrays, z)
        self.active = None
        self.last_rx: float | None = None
        self.last_issued = -1.0
        self._empty = np.zeros(2)
        self._truth_key, self._state_key = ctx.keys.truth(i), ctx.keys.state(i)
        self._saved_t = -math.inf
        self._started = False
        self._period = 1.0 / self.spec.state_rate
        self._catch_up = m.scenario.coordinator.stale_timeout  # s: how late a state may go
        self._sent = -math.inf  # mission time the last state went out
        self._outbox: deque = deque()  # (truth, state) waiting for their turn
        self._draining = False
        ap.fly(s.copy(), 1, 0.01, 0.0, ap.HOLD_VELOCITY, *(self._empty,) * 7, 0.0, 0.0, 0.0,
               0.0, 0.0, 0.0, np.zeros((1, 2)), self.params)  # load the kernel now
        # its own fence, which no command can leave: a command that would is refused (the
        # gate), and it loiters no closer than a turning radius to the fence's edge
        self.fence = ctx.gates.fence
        self.inner = self.fence.grown(-min(m.limits.turning_radius, _inradius(self.fence)))
        for key in roles.role(self.role).kept(ctx.keys, i):  # its state and true pose
            ctx.bus.declare_publisher(key, history=math.ceil(STATE_HISTORY
                                                             * self.spec.state_rate))
        ctx.bus.subscribe(ctx.keys.command(i), TrajectoryCommand,
                          self.gated(ctx.gates.command, self.on_command))

    # -- interface -----------------------------------------------------------------------
    def start(self) -> None:
        self._started = True
        if self._restore():  # fly on from the checkpoint to now, a state period at a time
            period, now = self._period, self.ctx.clock.now()
            while self.t < now - period:
                self._advance(self.t + period)
            self._advance(now)
        else:
            self.t = self.ctx.clock.now()
        self._publish()
        self._first_tick = self.ctx.clock.now() + self._period  # tick n at + (n - 1) periods
        self._ticks_done = 0  # ticks whose states are reported
        self.ctx.clock.every(self._period, self.tick, first=self._first_tick)

    def finished(self) -> bool:
        """Done with an ended mission once the vehicle has landed."""
        return self.mode == "landed"

    def on_command(self, key: str, cmd: TrajectoryCommand) -> None:
        if not self._started:  # a restarted simulator hears commands before its clock runs
            return
        now = self.ctx.clock.now()
        if cmd.vehicle != self.ctx.ident:
            self.ctx.rejections("TrajectoryCommand", key, "for another vehicle")
            return
        if cmd.issued <= self.last_issued:
            # older than one we have (a reordering network): it never replaces the command
            # in effect (the gate turned away those stamped in the future, which would latch)
            self.ctx.rejections("TrajectoryCommand", key, gates.SUPERSEDED)
            return
        self.last_issued = cmd.issued
        ref = ap.command_reference(cmd.t, cmd.x, cmd.y, cmd.heading, cmd.speed, cmd.turn_rate)
        self.pending.append((now + self.spec.latency, ref, cmd.z))
        self.last_rx = now

    def tick(self) -> None:
        """A state for each period begun since the last one: on time, one now; after a
        late timer, one at each tick it missed (the flight from the last of them to now comes
        with the next tick); held up beyond the coordinator's stale_timeout, one now."""
        period, now = self._period, self.ctx.clock.now()
        first, done = self._first_tick, self._ticks_done
        k = math.floor((now - first) / period + 1e-6) + 1  # ticks due by now
        due, self._ticks_done = k - done, k
        if due == 1 or due * period > self._catch_up:
            self._advance(now)
            self._publish()
        else:
            for j in range(done, k):  # at the times the timer would have ticked
                self._advance(first + j * period)
                self._publish()
        self.report_health()
        if self.ctx.state is not None and self.t - self._saved_t >= CHECKPOINT_PERIOD:
            self._checkpoint()  # (without a state folder nothing to build)

    def _advance(self, t_end: float) -> None:
        """Fly from self.t to t_end, taking up pending commands as they become active."""
        while self.t < t_end - 1e-12:
            nxt = self.pending[0][0] if self.pending else math.inf
            seg_end = min(t_end, nxt) if nxt > self.t else self.t
            if seg_end > self.t:
                self._fly(self.t, seg_end)
                self.t = seg_end
            while self.pending and self.pending[0][0] <= self.t + 1e-12:
                _, self.active, self.z_ref = self.pending.popleft()

    # -- restarts ----------------------------------------------------------------------------
    def _checkpoint(self) -> None:
        self._saved_t = self.t
        self.ctx.checkpoint({
            "t": self.t, "state": self.state, "wind": list(self.wind), "mode": self.mode,
            "hold": list(self.hold), "z_ref": self.z_ref, "last_rx": self.last_rx,
            "last_issued": self.last_issued,
            "active": None if self.active is None else list(self.active),
            "pending": [[t, list(ref), z] for t, ref, z in self.pending]})

    def _restore(self) -> bool:
        """The vehicle as it was at the last checkpoint of this mission, if there is one."""
        r = self.ctx.restore()
        if r is None:
            return False
        d = r.data
        try:
            state = checkpoint.array(d["state"], (ap.STATE_SIZE,))
            active = None if d["active"] is None else _reference(d["active"])
            pending = deque((float(t), _reference(ref), float(z)) for t, ref, z in d["pending"])
            wind, hold = tuple(map(float, d["wind"])), tuple(map(float, d["hold"]))
            mode = str(d["mode"])
            t, z_ref = float(d["t"]), float(d["z_ref"])
            last_rx = None if d["last_rx"] is None else float(d["last_rx"])
            last_issued = float(d["last_issued"])
        except (KeyError, TypeError, ValueError) as e:
            self.ctx.log.warning("vehicle %d: checkpoint unusable (%s): clean start",
                                 self.ctx.ident, e)
            return False
        self.state, self.active, self.pending, self.wind, self.hold = (state, active, pending,
                                                                       wind, hold)
        self.mode, self.t, self.z_ref, self.last_rx, self.last_issued = (mode, t, z_ref,
                                                                         last_rx, last_issued)
        self._saved_t = t
        self.rng = self.ctx.rng(self.role)  # seeded anew with the restart count
        self.ctx.log.info("vehicle %d: restored from its checkpoint at t=%.3f (x=%.3f, "
                          "y=%.3f, %s, restart %d); flying on to t=%.3f", self.ctx.ident, t,
                          state[ap.X], state[ap.Y], mode, r.restarts + 1,
                          self.ctx.clock.now())
        return True

    # -- flight ----------------------------------------------------------------------------
    def _fly(self, t0: float, t1: float) -> None:
        spec = self.spec
        mode = self._mode(t0)
        if mode == "landed":
            return
        n = max(1, int(math.ceil((t1 - t0) / spec.physics_dt - 1e-9)))
        dt = (t1 - t0) / n
        noise = self.rng.standard_normal((n, 2))
        z_ref = 0.0 if mode == "landing" else self.z_ref
        if mode == "tracking":
            ref = self.active
            kmode, goal, speed = ap.TRACK, (0.0, 0.0), 0.0
        else:
            ref = (self._empty,) * 7
            if mode in ("rtl", "landing"):
                kmode, goal, speed = ap.GOTO, self.home, self.cruise
            elif mode == "loiter":
                kmode, goal, speed = ap.GOTO, self.hold, self.cruise
            else:
                kmode, goal, speed = ap.HOLD_VELOCITY, (0.0, 0.0), 0.0
        ap.fly(self.state, n, dt, t0, kmode, *ref, goal[0], goal[1], speed, z_ref,
               self.wind[0], self.wind[1], noise, self.params)
        if mode == "landing" and self.state[ap.Z] <= 0.3:
            self.state[ap.Z] = 0.0
            self.state[ap.VX] = self.state[ap.VY] = self.state[ap.VZ] = 0.0
            self.state[ap.AX] = self.state[ap.AY] = 0.0
            self.mode = "landed"

    def _mode(self, t: float) -> str:
        """The flight mode at time t (a small state machine, PX4-like failsafes)."""
        s = self.state
        prev = self.mode
        if prev == "landed":
            return prev
        if t >= self.ctx.end - 1e-9:  # the mission's end (at most T_f): home and land
            near = math.hypot(s[ap.X] - self.home[0], s[ap.Y] - self.home[1]) < 2.0
            mode = "landing" if prev == "landing" or near else "rtl"
        else:
            since = t - (self.last_rx if self.last_rx is not None else 0.0)
            fresh = since <= self.spec.command_timeout
            if self.active is not None and fresh and t <= self.active[0][-1]:
                mode = "tracking"
            elif self.active is None and fresh and self.inner.contains_point(s[ap.X], s[ap.Y]):
                mode = "waiting"  # no command in effect yet: keep flying as we are
            else:
                mode = "loiter"
        if mode == "loiter" and prev != "loiter":
            self.hold = self._inside(s[ap.X], s[ap.Y])
            self.ctx.log.info("vehicle %d: no fresh command, loitering at (%.1f, %.1f)",
                              self.ctx.ident, *self.hold)
        if mode == "rtl" and prev != "rtl":
            self.ctx.log.info("vehicle %d: flight time spent, returning to start",
                              self.ctx.ident)
        self.mode = mode
        return mode

    def _publish(self) -> None:
        """The vehicle's true pose and estimated state now: sent at once, or after those
        still waiting, no two within SPACING of a period."""
        pair = self._messages()
        now = self.ctx.clock.now()
        if not self._outbox and now - self._sent >= SPACING * self._period:
            self._send(pair, now)
            return
        self._outbox.append(pair)
        if not self._draining:
            self._draining = True
            self.ctx.clock.call_at(max(now, self._sent + SPACING * self._period), self._drain)

    def _drain(self) -> None:
        now = self.ctx.clock.now()
        while len(self._outbox) > 1 and now - self._outbox[0][1].t > self._catch_up:
            self._outbox.popleft()  # a host too busy to send them: the newest matter more
        self._send(self._outbox.popleft(), now)
        self._draining = bool(self._outbox)
        if self._draining:
            self.ctx.clock.call_at(now + SPACING * self._period, self._drain)

    def _send(self, pair, now: float) -> None:
        self._sent = now
        self.ctx.bus.publish(self._truth_key, pair[0])
        self.ctx.bus.publish(self._state_key, pair[1])

    def _messages(self) -> tuple[TruePose, VehicleState]:
        s, spec, i, t = self.state.tolist(), self.spec, self.ctx.ident, float(self.t)
        vgx = s[ap.VX] + self.wind[0] + s[ap.GX]
        vgy = s[ap.VY] + self.wind[1] + s[ap.GY]
        speed = math.hypot(vgx, vgy)
        turn = (vgx * s[ap.AY] - vgy * s[ap.AX]) / speed**2 \
            if speed > spec.hover_speed else 0.0
        if self.mode == "landed":
            speed = turn = 0.0
        heading = math.remainder(s[ap.HEADING], math.tau)
        truth = TruePose(vehicle=i, t=t, x=s[ap.X], y=s[ap.Y], z=s[ap.Z], heading=heading,
                         speed=speed, turn_rate=turn)
        n = self.rng.standard_normal(5).tolist()
        return truth, VehicleState(
            vehicle=i, t=t,
            x=s[ap.X] + spec.noise_position * n[0], y=s[ap.Y] + spec.noise_position * n[1],
            z=s[ap.Z] + spec.noise_position * n[2],
            heading=math.remainder(heading + spec.noise_heading * n[3], math.tau),
            speed=max(0.0, speed + spec.noise_velocity * n[4]), turn_rate=turn, vz=s[ap.VZ],
            mode=self.mode)

    def _inside(self, x: float, y: float) -> tuple[float, float]:
        """Where to loiter from (x, y): there, or if that is too near the fence or beyond
        it, the nearest point towards the fence's centre that is not."""
        return self.inner.pulled_in(x, y)  # the inner fence keeps the fence's vertices


def _inradius(fence) -> float:
    """A lower bound of how far the fence's vertex centroid is from its edges."""
    c = fence.vertices.mean(axis=0)
    return float(max(0.0, -fence.outside(c[0], c[1])) * 0.9)


def _reference(arrays) -> tuple:
    """A restored command reference: the 7 arrays (t, x, y, vx, vy, ax, ay), equal lengths."""
    ref = tuple(checkpoint.array(a) for a in arrays)
    if len(ref) != 7 or len({a.shape for a in ref}) != 1 or ref[0].ndim != 1:
        raise ValueError("a command reference: expected 7 arrays of one length")
    return ref
