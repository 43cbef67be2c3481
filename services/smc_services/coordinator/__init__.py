"""coordinator: shared-coverage SMC for every live vehicle, from their reported states.

    subscribes  smc/<m>/vehicle/*/state          VehicleState (feedback, sec. III.B), batched
                smc/<m>/fusion/targets           TargetBeliefs (the adapted prior, later)
                smc/<m>/vehicle/*/autopilot      AutopilotReport (vehicles flown through
                                                 MAVLink: into MissionStatus)
                liveliness smc/<m>/alive/vehicle-sim/*   joins and leaves (or
                           smc/<m>/alive/autopilot-bridge/*: a real autopilot's vehicle)
    publishes   smc/<m>/vehicle/<id>/command     TrajectoryCommand (eq. 33), every replan
                smc/<m>/coordinator/status       MissionStatus: phi, live vehicles, layers,
                                                 messages turned away, autopilots
    parameters  [mission] replan_period, horizon, dt; [vehicles] model and limits, altitude
                band; [coordinator] strategy (smc | lawnmower | random), stale_timeout;
                [search] w0, adapt

Each state report is a sample of the coverage C_t (eq. 1) standing for the time until the
vehicle's next report; reports wait [coordinator] reorder_window to be counted in time
order (a late one is not lost), and the planner sees the waiting ones provisionally. A
vehicle whose liveliness token vanishes is dropped at once; one that is alive but silent
for stale_timeout is left out of planning until it reports again. A dropped vehicle whose
token does not come back but whose states do, stamped after it was dropped (beyond the
trust gates' future tolerance, so that no state of a dead one in flight counts), rejoins:
after a datalink outage Zenoh 1.10's routers may not bring a token back across a link
that came back, while the vehicle's states cross it again (tests/test_hosts.py).

The search prior adapts to the beliefs (eq. 28-29), recomputed only when they change, from
closed-form coefficients of each target's Gaussian. The coverage flown so far is kept:
S_k = (c_k - mu_k) N t with c_k N t unchanged (CoverageState.set_prior), so vehicles are
steered to where the new prior exceeds what has already been covered.

Restarts: with a state folder the coordinator checkpoints after every replan the coverage
state (S_k, mu_k as adapted, t, N t), the beliefs it adapted to, its command seq, replan
count and altitude layers; a restarted one restores them, so phi goes on from where it was
and commands from a higher seq. Meanwhile the vehicles loiter (no fresh command), and
what they fly then is not counted as coverage; nor is what was flown since the last
checkpoint (at most one replan period). Vehicles and beliefs come back by themselves:
liveliness history, the next state reports, fusion's next beliefs (or the checkpointed).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from smc.adapted_prior import of_tracks
from smc.coverage import MAX_SAMPLE_GAP, CoverageState
from smc.messages import (
    AutopilotReport,
    MissionStatus,
    TargetBeliefs,
    TrajectoryCommand,
    VehicleState,
)
from smc.mission import make_planner
from smc.runtime import checkpoint, roles
from smc.runtime.bus import key_id
from smc.runtime.service import Context, Service
from smc.vehicles import TeamState
from smc_services.coordinator.prediction import predict_team
from smc_services.coordinator.report_order import ReportOrder

COMMAND_RATE = 10.0  # Hz of the samples in a trajectory command


class Coordinator(Service):
    role = "coordinator"

    def __init__(self, ctx: Context):
        super().__init__(ctx)
        m = ctx.mission
        self.strategy = m.scenario.coordinator.strategy
        self.planner = make_planner(m)
        self.planner.warm_up(m.n_vehicles)
        self.coverage = CoverageState(m.basis, m.region, m.mu)
        self.layers = {i: float(z) for i, z in enumerate(m.altitudes)}
        self.stale = m.scenario.coordinator.stale_timeout
        self.live: set[int] = set()
        self.left: dict[int, float] = {}  # vehicle -> the mission time its token vanished
        self.latest: dict[int, VehicleState] = {}
        self.sent: dict[int, TrajectoryCommand] = {}  # the last command of each vehicle
        self.beliefs: TargetBeliefs | None = None
        self._beliefs_dirty = False
        self._bad_beliefs = 0
        self.mu0 = m.mu
        self.search = m.scenario.search
        self.replans = 0
        self.seq = 0
        # state reports in time order before they count as coverage (late ones too)
        self.reports = ReportOrder(m.scenario.coordinator.reorder_window, MAX_SAMPLE_GAP)
        self._every = max(1, int(round(1.0 / (COMMAND_RATE * m.dt))))
        k = ctx.keys
        # every state is coverage, planned on once a period: batched (less CPU a state)
        ctx.bus.subscribe(k.state(), VehicleState, self.gated(ctx.gates.state, self.on_state),
                          batched=True)
        ctx.bus.subscribe(k.targets(), TargetBeliefs,
                          self.gated(ctx.gates.beliefs, self.on_beliefs))
        ctx.bus.subscribe(k.autopilot(), AutopilotReport,
                          self.gated(ctx.gates.report, self.on_autopilot))
        self.autopilots: dict[int, str] = {}  # vehicle -> its autopilot's last report
        for role in roles.ROLES:  # what flies each vehicle: its simulator, or its bridge
            if role.autopilot is not None:
                ctx.bus.watch_alive(k.alive(role.name), self.on_alive)

    def start(self) -> None:
        self._restore()
        m = self.ctx.mission
        # first replan shortly after the vehicles' first reports, then every period
        self.ctx.clock.every(m.replan_period, self.replan, first=0.1 * m.replan_period)

    def _restore(self) -> None:
        r = self.ctx.restore()
        if r is None:
            return
        d, cov = r.data, self.coverage
        try:
            S, mu = (checkpoint.array(d[k], cov.S.shape) for k in ("S", "mu"))
            t, vehicle_time = float(d["t"]), float(d["vehicle_time"])
            beliefs = None if d["beliefs"] is None else \
                self.ctx.bus.codec.decode(bytes(d["beliefs"]), TargetBeliefs)
            seq, replans = int(d["seq"]), int(d["replans"])
            layers = {int(i): float(z) for i, z in d["layers"].items()}
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            self.ctx.log.warning("checkpoint unusable (%s): clean start", e)
            return
        cov.S, cov.mu, cov.t, cov.vehicle_time = S, mu, t, vehicle_time
        if self.beliefs is None and beliefs is not None:  # else newer ones came already
            self.beliefs, self._beliefs_dirty = beliefs, bool(d.get("beliefs_dirty"))
        self.seq, self.replans, self.layers = seq + 1, replans, layers  # seq: above any sent
        self.ctx.log.info("restored the coverage state of t=%.3f from the checkpoint "
                          "(restart %d): phi %.6g, %d replans, commands from seq %d", r.t,
                          r.restarts + 1, cov.phi, replans, self.seq)

    def _checkpoint(self) -> None:
        cov = self.coverage
        self.ctx.checkpoint({
            "S": cov.S, "mu": cov.mu, "t": cov.t, "vehicle_time": cov.vehicle_time,
            "beliefs": None if self.beliefs is None else self.ctx.bus.codec.encode(self.beliefs),
            "beliefs_dirty": self._beliefs_dirty, "seq": self.seq, "replans": self.replans,
            "layers": self.layers})

    # -- inputs ----------------------------------------------------------------------------
    def on_autopilot(self, key: str, r: AutopilotReport) -> None:
        """A vehicle's autopilot, in a line for MissionStatus (only from its own key)."""
        if key_id(key, -2) != r.vehicle:
            self.ctx.rejections("AutopilotReport", key, "for another vehicle")
            return
        armed = "armed" if r.armed else "disarmed"
        self.autopilots[r.vehicle] = (f"{r.mode}, {armed}, {r.phase}"
                                      + (f"; {r.last}" if r.last else "")
                                      + (f" ({r.refused} refused)" if r.refused else ""))[:200]

    def on_alive(self, key: str, alive: bool) -> None:
        i = key_id(key, -1)
        if i is None:
            return
        if alive:
            self.left.pop(i, None)
            if i not in self.live:
                self.live.add(i)
                self.ctx.log.info("vehicle %d joined: now %s", i, sorted(self.live))
        elif i in self.live:
            self.live.discard(i)
            self.left[i] = self.ctx.clock.now()
            self.latest.pop(i, None)
            self.sent.pop(i, None)
            x, y, dt = self.reports.drop(i)  # what it flew until it left is coverage
            if len(dt):
                self.coverage.add_samples(x, y, dt)
            self.ctx.log.info("vehicle %d left: dropped from the shared coverage, now %s", i,
                              sorted(self.live))

    def on_state(self, key: str, st: VehicleState) -> None:
        i = st.vehicle
        if key_id(key, -2) != i:
            return
        if i not in self.live:
            gone = self.left.get(i)
            if gone is None or st.t <= gone + self.ctx.gates.future:
                return
            del self.left[i]
            self.live.add(i)
            self.ctx.log.warning("vehicle %d reports again (t=%.1f s) without its liveliness "
                                 "token, gone since t=%.1f s: rejoined, now %s", i, st.t,
                                 gone, sorted(self.live))
        self.reports.add(i, st.t, st.x, st.y)  # coverage, in time order, whenever it came
        prev = self.latest.get(i)
        if prev is None or st.t > prev.t:  # planning starts from the newest
            self.latest[i] = st

    def on_beliefs(self, key: str, beliefs: TargetBeliefs) -> None:
        last = self.beliefs
        # newer by sequence, or a restarted fusion (its sequence starts again at 0)
        if last is None or beliefs.seq > last.seq or (beliefs.seq == 0 and beliefs.t > last.t):
            self.beliefs = beliefs
            self._beliefs_dirty = True

    def _adapt_prior(self) -> None:
        """mu_t of eq. 28 from the initial prior and the beliefs' weighted Gaussians."""
        self._beliefs_dirty = False
        if not self.search.adapt or self.strategy != "smc":
            return
        m = self.ctx.mission
        mu, bad = of_tracks(m.basis, m.region, m.grid, self.mu0, self.search.w0,
                            self.beliefs.tracks)
        for track, reason in bad:
            self._bad_beliefs += 1
            if self._bad_beliefs == 1:
                self.ctx.log.warning("track %d left out of the prior: %s (further ones "
                                     "only counted)", track, reason)
        self.coverage.set_prior(mu)

    # -- replanning -------------------------------------------------------------------------
    def replan(self) -> None:
        now = self.ctx.clock.now()
        x, y, dt = self.reports.take(now)
        if len(dt):
            self.coverage.add_samples(x, y, dt)
        if self._beliefs_dirty:
            self._adapt_prior()
        ids = [i for i in sorted(self.live)
               if i in self.latest and now - self.latest[i].t <= self.stale
               and self.latest[i].mode in ("waiting", "tracking", "loiter")]
        if ids:
            self._plan_and_command(ids, now)
        self.ctx.bus.publish(self.ctx.keys.status(), MissionStatus(
            t=now, phi=_finite_or_none(self.coverage.phi), live=sorted(self.live),
            altitudes=[self._layer(i) for i in sorted(self.live)], replans=self.replans,
            rejected=sum(self.report_health.counts().values()),
            autopilots=dict(self.autopilots)))
        if self.ctx.state is not None:
            self._checkpoint()
        self.report_health()

    def _plan_and_command(self, ids: list[int], now: float) -> None:
        sts = [self.latest[i] for i in ids]
        # each report carried to now, along the vehicle's command: the plan starts from
        # where the vehicles are, however late their reports came
        tol = self.ctx.mission.limits.v_max  # one second of flight off its command at most
        state = TeamState(*predict_team(sts, [self.sent.get(i) for i in ids], now, tol))
        z = [self._layer(i) for i in ids]
        z_now = np.array([s.z for s in sts])
        plan = self.planner.plan(state, self._coverage_now(), z, t0=now, ids=ids, z0=z_now)
        # ~COMMAND_RATE samples per second, always with the plan's last one
        n = len(plan.t)
        keep = list(range(0, n, self._every))
        if keep[-1] != n - 1:
            keep.append(n - 1)
        t = plan.t[keep].tolist()
        x, y, heading, speed, turn_rate = (a[keep].T.tolist() for a in (
            plan.x, plan.y, plan.heading, plan.speed, plan.turn_rate))  # a list a vehicle
        for j, i in enumerate(ids):
            cmd = self.sent[i] = TrajectoryCommand(
                vehicle=i, seq=self.seq, issued=now, t=t.copy(), x=x[j], y=y[j],
                heading=heading[j], speed=speed[j], turn_rate=turn_rate[j], z=z[j])
            self.ctx.bus.publish(self.ctx.keys.command(i), cmd)
        self.seq += 1
        self.replans += 1

    def _coverage_now(self) -> CoverageState:
        """The coverage counted, plus the reports still waiting to be put in order."""
        x, y, dt = self.reports.provisional()
        if not len(dt):
            return self.coverage
        cov = dataclasses.replace(self.coverage, S=self.coverage.S.copy())
        cov.add_samples(x, y, dt)
        return cov

    def _layer(self, i: int) -> float:
        if i not in self.layers:  # a vehicle the scenario did not list: reuse layers in turn
            self.layers[i] = list(self.layers.values())[i % len(self.layers)]
        return self.layers[i]


def _finite_or_none(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None
