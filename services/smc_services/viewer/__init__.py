"""viewer: the mission live in Foxglove, over its WebSocket protocol (foxglove-sdk).

    subscribes  smc/<m>/vehicle/*/state          VehicleState  (each behind the gate its
                smc/<m>/vehicle/*/command        TrajectoryCommand   consumers apply, smc.gates:
                smc/<m>/sensor/*/look            Look          what the mission acts on,
                smc/<m>/fusion/targets           TargetBeliefs not what a forger says)
                smc/<m>/coordinator/status       MissionStatus
                smc/<m>/mission/start            MissionStart
    publishes   smc/<m>/health/viewer/0          Health: what it turned away, once a second
    serves      ws://HOST:PORT, Foxglove's WebSocket protocol (subprotocol foxglove.sdk.v1):
                the topics of smc.view.scene.TOPICS in Foxglove's well-known schemas
                (SceneUpdate, Grid, FrameTransforms, PosesInFrame, LocationFix) and the
                status as JSON; open it in Foxglove with deploy/foxglove/layout.json
    options     port (default 8765; 0: a free one, said in the log), host (default
                127.0.0.1: this machine only; 0.0.0.0 to serve a ground-station network)

Rates are in wall time, whatever the mission's speed: poses POSE_PERIOD, the scene
SCENE_PERIOD, the fields GRID_PERIOD (reconstructing them costs most), and the region again
every REGION_PERIOD for clients that connect later. Log times are the wall clock of the
mission (its announced start plus mission time over speed). The server outlives the
process's mission runs (one port), showing each in turn.

CPU: below the services that fly, at nice 10 (roles.Role.nice), and not lower. Every
publisher puts with CongestionControl.BLOCK: once a subscriber's socket buffers are full,
the router waits (up to its wait_before_close) to hand it more, and so can hold up that
publisher's samples to everyone. A view must keep up with what it is sent (a tenth of a
core at x20 with 4 vehicles, a third of it Zenoh receiving the states its ingress drops);
nice 10 is a share that a busy machine still grants, SCHED_IDLE (a core only when nothing
else wants one) next to none under sustained load, and at x20 on 2 cores it kept the mission no
more states than nice 10 did.
"""

from __future__ import annotations

from smc.messages import (
    Look,
    MissionStart,
    MissionStatus,
    TargetBeliefs,
    TrajectoryCommand,
    VehicleState,
)
from smc.runtime.health import HEALTH_PERIOD
from smc.runtime.service import Context, Service
from smc.view.model import MissionView, refused
from smc.view.scene import Scene
from smc_services.viewer.server import live_server

DEFAULT_PORT = 8765
POSE_PERIOD = 0.1  # wall s
SCENE_PERIOD = 0.25
GRID_PERIOD = 1.0
REGION_PERIOD = 2.0


INGRESS_HZ = {"state": 20.0, "command": 4.0, "look": 8.0}  # wall Hz, per vehicle's key


class Viewer(Service):
    role = "viewer"

    @classmethod
    def session_config(cls, mission, keys) -> dict:
        """Its Zenoh session drops, in Zenoh's Rust before any Python sees them, a vehicle's
        states, commands and looks beyond INGRESS_HZ of wall time: what a view at its rates
        cannot show, and at x20 with 4 vehicles nine in ten states (the view took a fifth
        of a core decoding and gating them). The router still sends them all, and
        receiving them is a third of what the view costs; only the router's own config
        (an egress item on the viewer's link) could drop them before."""
        per = {"state": keys.state, "command": keys.command, "look": keys.look}
        rules = [{"key_expr": per[k](i), "freq": hz} for i in range(_fleet(mission))
                 for k, hz in INGRESS_HZ.items()]
        return {"downsampling": [{"id": "viewer-ingress", "flows": ["ingress"],
                                  "messages": ["put"], "rules": rules}]}

    def __init__(self, ctx: Context):
        super().__init__(ctx)
        o = ctx.options
        self.server = live_server(o.get("host") or "127.0.0.1",
                                  int(o.get("port", DEFAULT_PORT)))
        self.view = MissionView(ctx.mission)
        self.scene = Scene(self.view)
        k, sub = ctx.keys, ctx.bus.subscribe
        for key, kind in ((k.state(), VehicleState), (k.command(), TrajectoryCommand),
                          (k.look(), Look), (k.targets(), TargetBeliefs),
                          (k.status(), MissionStatus)):
            sub(key, kind, self.on_message, batched=True)  # drawn a few times a second
        sub(k.start(), MissionStart, self.view.update)

    def on_message(self, key: str, msg) -> None:
        clock = self.ctx.clock
        if not clock.running():
            return
        reason = refused(self.ctx.gates, key, msg, clock.now())
        if reason is None:
            self.view.update(key, msg)
        else:
            self.ctx.rejections(type(msg).__name__, key, reason)

    def start(self) -> None:
        every, speed = self.ctx.clock.every, self.ctx.clock.speed
        # a state stands for the time to the next one the view hears (INGRESS_HZ): the
        # coverage deficit counts what was flown between them
        self.view.sample_gap = max(self.view.sample_gap,
                                   2.0 * speed / INGRESS_HZ["state"])
        every(POSE_PERIOD * speed, lambda: self._publish(self.scene.poses))
        every(SCENE_PERIOD * speed, self.publish_scene, first=0.0)
        every(GRID_PERIOD * speed, lambda: self._publish(self.scene.grids), first=0.0)
        every(REGION_PERIOD * speed, lambda: self._publish(self.scene.region), first=0.0)
        every(HEALTH_PERIOD, self.report_health)

    def publish_scene(self) -> None:
        self._publish(self.scene.vehicles)
        self._publish(self.scene.targets)
        self.server.publish("/mission/status", self.scene.status(), self._ns())

    def _publish(self, draw) -> None:
        ns = self._ns()
        for topic, msg in draw(ns):
            self.server.publish(topic, msg, ns)

    def _ns(self) -> int:
        """Now as the mission's wall clock, in POSIX ns (mission time on a clock with none)."""
        t = self.ctx.clock.now()
        wall = self.ctx.clock.wall_of(t)
        return int(round((t if wall is None else wall) * 1e9))


def _fleet(mission) -> int:
    """Vehicles whose keys it limits: the scenario's, and as many again (a mission may
    fly more than its scenario lists: smc run --vehicles)."""
    return max(2 * mission.n_vehicles, 16)


__all__ = ["DEFAULT_PORT", "Viewer"]
