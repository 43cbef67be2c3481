"""What a viewer of the mission knows, from the bus alone: every vehicle's state estimate,
trail, command and camera looks, fusion's tracks, the coordinator's status, and from them the
coverage flown (S_k, eq. 8-9) and the adapted prior (eq. 28-29), as the coordinator
computes them.

Fed every message of the mission (`update`), in any order; a message older than what it
replaces (a late sample, a reordered command) changes nothing. No I/O: `smc.view.scene`
draws it, the viewer service and the recorder publish what is drawn.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from smc.adapted_prior import of_tracks
from smc.coverage import MAX_SAMPLE_GAP, CoverageState
from smc.gates import FUTURE, Gates
from smc.messages import (
    Look,
    MissionStart,
    MissionStatus,
    TargetBeliefs,
    TrajectoryCommand,
    VehicleState,
)
from smc.mission import Mission
from smc.targets import Target, ground_truth

TRAIL_SECONDS = 90.0  # mission s of each vehicle's trail
TRAIL_PERIOD = 1.0  # mission s between a trail's points
LOOKS_KEPT = 6  # each vehicle's latest camera footprints
# the messages a view takes (update); any other (a true pose, a Health) changes nothing
DRAWN = (VehicleState, TrajectoryCommand, Look, TargetBeliefs, MissionStatus, MissionStart)


@dataclass
class VehicleView:
    state: VehicleState | None = None
    command: TrajectoryCommand | None = None
    trail: deque = field(default_factory=lambda: deque(maxlen=int(TRAIL_SECONDS
                                                                  / TRAIL_PERIOD)))
    looks: deque = field(default_factory=lambda: deque(maxlen=LOOKS_KEPT))

    def tracking_error(self) -> float | None:
        """|commanded - actual| horizontal position at the state's time (eq. 33), or None
        outside the command's span."""
        st, cmd = self.state, self.command
        if st is None or cmd is None or not cmd.t[0] <= st.t <= cmd.t[-1]:
            return None
        x = np.interp(st.t, cmd.t, cmd.x)
        y = np.interp(st.t, cmd.t, cmd.y)
        return float(np.hypot(x - st.x, y - st.y))


class MissionView:
    """The mission as seen on the bus (module docstring)."""

    def __init__(self, mission: Mission):
        self.mission = mission
        sc = mission.scenario
        self.vehicles: dict[int, VehicleView] = {}
        self.start: MissionStart | None = None
        self.status: MissionStatus | None = None
        self.beliefs: TargetBeliefs | None = None
        self.t = 0.0  # the newest mission time heard
        # the simulator's targets: the scenario's, as the simulated sensor draws them
        self.truth: list[Target] = ground_truth(sc, mission.region, mission.seed)
        self.coverage = CoverageState(mission.basis, mission.region, mission.mu)
        self._samples: list[tuple[float, float, float]] = []  # (x, y, dt) not yet counted
        self.sample_gap = MAX_SAMPLE_GAP  # s a state may stand for at most (coverage)
        self._prior_dirty = False
        self.mu = mission.mu  # the prior's coefficients as adapted (eq. 28)

    def vehicle(self, i: int) -> VehicleView:
        v = self.vehicles.get(i)
        if v is None:
            v = self.vehicles[i] = VehicleView()
        return v

    def update(self, key: str, msg) -> None:
        """Take one message of the mission (any key, any order)."""
        t = getattr(msg, "t", None)
        if isinstance(t, float) and not isinstance(msg, TrajectoryCommand):
            self.t = max(self.t, t)
        if isinstance(msg, VehicleState):
            self._state(msg)
        elif isinstance(msg, TrajectoryCommand):
            v = self.vehicle(msg.vehicle)
            if v.command is None or msg.seq > v.command.seq or msg.issued > v.command.issued:
                v.command = msg
        elif isinstance(msg, Look):
            self.vehicle(msg.vehicle).looks.append(msg)
        elif isinstance(msg, TargetBeliefs):
            if self.beliefs is None or msg.seq > self.beliefs.seq or msg.t > self.beliefs.t:
                self.beliefs = msg
                self._prior_dirty = True
        elif isinstance(msg, MissionStatus):
            if self.status is None or msg.t >= self.status.t:
                self.status = msg
        elif isinstance(msg, MissionStart):
            self.start = msg

    def _state(self, st: VehicleState) -> None:
        v = self.vehicle(st.vehicle)
        last = v.state
        if last is not None and st.t <= last.t:
            return  # late or repeated: the newest stays
        if last is not None and last.mode in ("waiting", "tracking", "loiter"):
            # the last sample stands for the time until this one (as the coordinator counts)
            self._samples.append((last.x, last.y, min(st.t - last.t, self.sample_gap)))
        v.state = st
        if not v.trail or st.t - v.trail[-1][0] >= TRAIL_PERIOD:
            v.trail.append((st.t, st.x, st.y, st.z))

    # -- the fields -----------------------------------------------------------------------
    def adapted_mu(self) -> np.ndarray:
        """mu_t of eq. 28 from the latest beliefs (the initial prior without any)."""
        if self._prior_dirty and self.beliefs is not None \
                and self.mission.scenario.search.adapt:
            m = self.mission
            search = m.scenario.search
            self.mu, _ = of_tracks(m.basis, m.region, m.grid, m.mu, search.w0,
                                   self.beliefs.tracks)
            self._prior_dirty = False
        return self.mu

    def deficit_coefficients(self) -> np.ndarray:
        """mu_k - c_k (eq. 8, S_k / -N t): the coverage still owed to the adapted prior,
        per mode; zeros before any vehicle time."""
        if self._samples:
            x, y, dt = (np.array(c) for c in zip(*self._samples, strict=True))
            self._samples.clear()
            self.coverage.add_samples(x[None, :], y[None, :], dt[None, :])
        self.coverage.set_prior(self.adapted_mu())
        if self.coverage.vehicle_time <= 0:
            return np.zeros_like(self.mu)
        return -self.coverage.S / self.coverage.vehicle_time



def refused(gates: Gates, key: str, msg, now: float) -> str | None:
    """Why a message is not drawn (None: it is): the gate its consumers apply (smc.gates),
    and a per-vehicle message's vehicle must be its key's. A view shows what the mission
    acts on, not what a forger says."""
    vehicle = getattr(msg, "vehicle", None)
    if vehicle is not None and key.split("/")[-2:-1] != [str(vehicle)]:
        return "another vehicle's key"
    if isinstance(msg, VehicleState):
        return gates.state(msg, now)
    if isinstance(msg, TrajectoryCommand):
        return gates.command(msg, now)
    if isinstance(msg, Look):
        return gates.look(msg, now)
    if isinstance(msg, TargetBeliefs):
        return gates.beliefs(msg, now)
    if isinstance(msg, MissionStatus):
        return FUTURE if msg.t > now + gates.future else None
    return None
