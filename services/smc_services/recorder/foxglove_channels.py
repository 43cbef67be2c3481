"""The log's Foxglove channels: the mission drawn as the live view draws it (smc.view:
SceneUpdate, Grid, FrameTransforms, PosesInFrame, LocationFix, the status as JSON),
written beside the raw channels at fixed periods of mission time, so that Foxglove opens a
log as a 3D scene and a map. What is drawn passed the gates its consumers apply; the raw
channels keep everything valid, forged or not."""

from __future__ import annotations

import json
from collections.abc import Callable

from smc.mission import Mission
from smc.view.model import DRAWN, MissionView, refused
from smc.view.scene import STATUS_SCHEMA, Scene

# mission s between two drawings of each: the poses at a fifth of the state rate, the
# scene every 2 s, the fields (the costliest) and the region (unchanging) seldom; and in
# wall time at most WALL_RATES of each whatever the speed, so that drawing costs a sped-up
# mission no more than the live view (at x20: poses every 1 s, the scene every 5 s)
PERIODS = {"poses": 0.5, "scene": 2.0, "grids": 10.0, "region": 30.0}
WALL_PERIODS = {"poses": 0.05, "scene": 0.25, "grids": 2.0, "region": 2.0}
STATUS_TOPIC = "/mission/status"
_STATUS_SCHEMA = json.dumps(STATUS_SCHEMA).encode()

# (topic, schema name, schema encoding, schema data, message encoding, mission t, data)
Write = Callable[[str, str, str, bytes, str, float, bytes], bool]


class FoxgloveChannels:
    def __init__(self, mission: Mission, gates, write: Write, now: Callable[[], float],
                 wall_ns: Callable[[float], int]):
        """write: the sink's write_encoded; now: mission time; wall_ns: mission time as
        the log's wall-clock nanoseconds (the drawings' own timestamps)."""
        self.view = MissionView(mission)
        self.scene = Scene(self.view)
        self._gates, self._write, self._now, self._wall_ns = gates, write, now, wall_ns
        self._schemas: dict[type, tuple[str, bytes]] = {}

    def take(self, key: str, msg, now: float) -> None:
        """A message the recorder heard at mission time `now`: drawn if it passes (half
        of what it hears, the true poses, is nothing a view draws)."""
        if isinstance(msg, DRAWN) and refused(self._gates, key, msg, now) is None:
            self.view.update(key, msg)

    def timers(self, every, speed: float = 1.0) -> None:
        """Declare the drawings on the recorder's clock (`Clock.every`), from mission time 0,
        at a mission `speed` (mission s per wall s)."""
        p = {k: max(v, WALL_PERIODS[k] * speed) for k, v in PERIODS.items()}
        every(p["poses"], lambda: self._draw(self.scene.poses), first=0.0)
        every(p["scene"], self._scene, first=0.0)
        every(p["grids"], lambda: self._draw(self.scene.grids), first=0.0)
        every(p["region"], lambda: self._draw(self.scene.region), first=0.0)

    def _scene(self) -> None:
        self._draw(self.scene.vehicles)
        self._draw(self.scene.targets)
        t = self._now()
        self._write(STATUS_TOPIC, "smc.view.MissionStatus", "jsonschema", _STATUS_SCHEMA,
                    "json", t, json.dumps(self.scene.status()).encode())

    def _draw(self, draw) -> None:
        t = self._now()
        for topic, msg in draw(self._wall_ns(t)):
            name, data = self._schema(type(msg))
            self._write(topic, name, "protobuf", data, "protobuf", t, msg.encode())

    def _schema(self, kind: type) -> tuple[str, bytes]:
        s = self._schemas.get(kind)
        if s is None:
            schema = kind.get_schema()
            s = self._schemas[kind] = (schema.name, bytes(schema.data))
        return s
