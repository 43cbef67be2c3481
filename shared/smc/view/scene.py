"""The mission in Foxglove's well-known schemas: what `smc.view.model.MissionView` knows,
drawn as SceneUpdate, Grid, FrameTransforms, PosesInFrame and LocationFix messages, and the
mission's status as a plottable JSON message.

Foxglove works in metres: every length of the mission frame (the scenario's unit, ft or
m) is scaled by `frames.metres_per` here, and nowhere else. Frames: `mission` (the
mission's axes, metres, its origin at the region's origin), its parent `enu` (east-north-up
about the same origin: `[region] rotation` between them) and `vehicle/<i>` for each
vehicle (x forward, its heading). The topics and their schemas are `TOPICS`, in one place.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from foxglove import messages as fg

from smc.frames import metres_per, of_region
from smc.view.model import MissionView, VehicleView

MISSION_FRAME, ENU_FRAME = "mission", "enu"

# topic -> Foxglove schema (a foxglove.messages class), or "json" for a JSON channel
TOPICS: dict[str, object] = {
    "/scene/region": fg.SceneUpdate,  # outline, zero-prior zones, no-fly zones, geofence
    "/scene/vehicles": fg.SceneUpdate,  # arrows, trails, commands (eq. 33), footprints
    "/scene/targets": fg.SceneUpdate,  # beliefs (covariance ellipses), true targets
    "/grid/prior": fg.Grid,  # the initial prior mu
    "/grid/adapted_prior": fg.Grid,  # mu_t of eq. 28-29
    "/grid/coverage_deficit": fg.Grid,  # sum_k (mu_k - c_k) f_k: coverage still owed
    "/tf": fg.FrameTransforms,
    "/vehicles/poses": fg.PosesInFrame,
    "/vehicle/<i>/fix": fg.LocationFix,  # each vehicle's, once [region] has an origin
    "/mission/status": "json",
}

STATUS_SCHEMA = {
    "type": "object", "title": "smc.view.MissionStatus",
    "description": "The coordinator's status and each vehicle's tracking error, to plot",
    "properties": {
        "t": {"type": "number", "description": "mission time", "unit": "s"},
        "phi": {"type": ["number", "null"], "description": "coverage metric (eq. 2)",
                "unit": "1"},
        "live": {"type": "integer", "description": "vehicles in planning", "unit": "1"},
        "replans": {"type": "integer", "description": "replans so far", "unit": "1"},
        "rejected": {"type": "integer", "description": "messages turned away", "unit": "1"},
        "tracking_error": {"type": "array", "items": {"type": ["number", "null"]},
                           "description": "per vehicle id: |commanded - actual| position",
                           "unit": "m"},
        "tracks": {"type": "integer", "description": "fusion's tracks", "unit": "1"},
        "confirmed": {"type": "integer", "description": "confirmed tracks", "unit": "1"},
    },
}

COMMAND_POINTS = 40  # of a drawn command
FOOTPRINT_THICKNESS = 0.1  # m: a camera footprint drawn as a flat disc on the ground

GREY = fg.Color(r=0.6, g=0.6, b=0.6, a=0.9)
RED = fg.Color(r=0.9, g=0.15, b=0.1, a=1.0)
ORANGE = fg.Color(r=1.0, g=0.55, b=0.0, a=1.0)
WHITE = fg.Color(r=1.0, g=1.0, b=1.0, a=1.0)
PALETTE = [(0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16),
           (0.58, 0.4, 0.74), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5)]


def vehicle_frame(i: int) -> str:
    return f"vehicle/{i}"


def colour(i: int, a: float = 1.0) -> fg.Color:
    r, g, b = PALETTE[i % len(PALETTE)]
    return fg.Color(r=r, g=g, b=b, a=a)


def class_colour(p_adversarial: float, a: float = 1.0) -> fg.Color:
    """Blue (benign) to red (adversarial) by the class probability p."""
    p = min(max(p_adversarial, 0.0), 1.0)
    return fg.Color(r=p, g=0.2, b=1.0 - p, a=a)


def stamp(ns: int) -> fg.Timestamp:
    return fg.Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def yaw(angle: float) -> fg.Quaternion:
    return fg.Quaternion(x=0.0, y=0.0, z=math.sin(angle / 2), w=math.cos(angle / 2))


def pose(x: float, y: float, z: float, heading: float = 0.0) -> fg.Pose:
    return fg.Pose(position=fg.Vector3(x=x, y=y, z=z), orientation=yaw(heading))


class Scene:
    """Draws one MissionView; every method returns [(topic, message)] at wall time `ns`."""

    def __init__(self, view: MissionView):
        self.view = view
        # what is drawn again unchanged, kept as Foxglove points (building them was most of
        # a scene's cost): each vehicle's trail and its command
        self._trails: dict[int, tuple[float, deque]] = {}
        self._commands: dict[int, tuple[tuple, list[fg.Point3]]] = {}
        m = view.mission
        self.s = metres_per(m.scenario.region.units)  # metres per mission length unit
        self.size = m.region.scale * self.s  # metres: sizes drawn relative to the region
        try:
            self.earth = of_region(m.scenario.region)
        except ValueError:
            self.earth = None  # no geodetic origin: no LocationFix

    # -- geometry helpers -------------------------------------------------------------------
    def _points(self, xy, z: float = 0.0) -> list[fg.Point3]:
        s = self.s
        return [fg.Point3(x=float(x) * s, y=float(y) * s, z=z) for x, y in xy]

    def _loop(self, xy, color: fg.Color, z: float = 0.0, thickness: float = 2.0,
              kind=fg.LinePrimitiveLineType.LineLoop) -> fg.LinePrimitive:
        return self._line(self._points(xy, z), color, thickness, kind)

    def _entity(self, ns: int, ident: str, **primitives) -> fg.SceneEntity:
        return fg.SceneEntity(timestamp=stamp(ns), frame_id=MISSION_FRAME, id=ident,
                              **primitives)

    # -- topics -------------------------------------------------------------------------------
    def region(self, ns: int) -> list:
        """/scene/region: the region, zero-prior zones, no-fly polygons, the vehicle fence."""
        m = self.view.mission
        r = m.region
        box = [(r.x_min, r.y_min), (r.x_max, r.y_min), (r.x_max, r.y_max), (r.x_min, r.y_max)]
        ents = [self._entity(ns, "region", lines=[self._loop(box, WHITE, thickness=3)]),
                self._entity(ns, "fence", lines=[self._loop(m.vehicle_fence.vertices, RED)])]
        for k, z in enumerate(m.scenario.prior.zero_zones):
            ents.append(self._entity(ns, f"zero-zone/{k}", lines=[self._loop(z.polygon, GREY)]))
        for k, z in enumerate(m.scenario.safety.no_fly):
            ents.append(self._entity(ns, f"no-fly/{k}", lines=[self._loop(z.polygon, RED, 0.0, 4)]))
        return [("/scene/region", fg.SceneUpdate(entities=ents))]

    def poses(self, ns: int) -> list:
        """/tf, /vehicles/poses and /vehicle/<i>/fix (with a geodetic origin) of every vehicle
        heard: light, at the state rate."""
        s, out, tfs, poses = self.s, [], [self._enu_transform(ns)], []
        for i, v in sorted(self.view.vehicles.items()):
            st = v.state
            if st is None:
                continue
            at = fg.Vector3(x=st.x * s, y=st.y * s, z=st.z * s)
            poses.append(fg.Pose(position=at, orientation=yaw(st.heading)))
            tfs.append(fg.FrameTransform(
                timestamp=stamp(ns), parent_frame_id=MISSION_FRAME,
                child_frame_id=vehicle_frame(i), translation=at, rotation=yaw(st.heading)))
            if self.earth is not None:
                out.append((f"/vehicle/{i}/fix", self._fix(ns, i, st)))
        return [("/tf", fg.FrameTransforms(transforms=tfs)),
                ("/vehicles/poses", fg.PosesInFrame(timestamp=stamp(ns), frame_id=MISSION_FRAME,
                                                    poses=poses)), *out]

    def vehicles(self, ns: int) -> list:
        """/scene/vehicles: each vehicle's arrow, trail, command, footprints and label."""
        radius = self.view.mission.scenario.sensor.radius
        ents = [self._vehicle_entity(ns, i, v, radius)
                for i, v in sorted(self.view.vehicles.items()) if v.state is not None]
        return [("/scene/vehicles", fg.SceneUpdate(entities=ents))]

    def _vehicle_entity(self, ns: int, i: int, v: VehicleView,
                        radius: float) -> fg.SceneEntity:
        st, s, L = v.state, self.s, 0.03 * self.size
        p = pose(st.x * s, st.y * s, st.z * s, st.heading)
        arrow = fg.ArrowPrimitive(pose=p, shaft_length=L, shaft_diameter=0.25 * L,
                                  head_length=0.5 * L, head_diameter=0.6 * L, color=colour(i))
        lines = []
        if len(v.trail) > 1:
            lines.append(self._line(self._trail(i, v.trail), colour(i, 0.8), 2,
                                    fg.LinePrimitiveLineType.LineStrip))
        if v.command is not None:  # eq. 33, at most COMMAND_POINTS of it
            lines.append(self._line(self._command(i, v.command), colour(i, 0.5), 1,
                                    fg.LinePrimitiveLineType.LineStrip))
        # the camera's footprints as flat discs, the newest bright, older ones faint
        discs = [fg.CylinderPrimitive(
            pose=pose(look.x * s, look.y * s, 0.5 * FOOTPRINT_THICKNESS),
            size=fg.Vector3(x=2 * look.radius * s, y=2 * look.radius * s,
                            z=FOOTPRINT_THICKNESS), bottom_scale=1.0, top_scale=1.0,
            color=colour(i, 0.45 if k == len(v.looks) - 1 else 0.12))
            for k, look in enumerate(v.looks)]
        label = fg.TextPrimitive(
            pose=pose(st.x * s, st.y * s, st.z * s + 0.8 * L), billboard=True, font_size=14,
            scale_invariant=True, color=WHITE, text=f"{i} {st.mode} z={st.z:.0f}")
        return self._entity(ns, f"vehicle/{i}", arrows=[arrow], lines=lines,
                            cylinders=discs, texts=[label],
                            metadata=[fg.KeyValuePair(key="radius", value=f"{radius:g}")])

    def _line(self, points: list[fg.Point3], color: fg.Color, thickness: float,
              kind=fg.LinePrimitiveLineType.LineLoop) -> fg.LinePrimitive:
        return fg.LinePrimitive(type=kind, pose=pose(0, 0, 0), thickness=thickness,
                                scale_invariant=True, points=points, color=color)

    def _trail(self, i: int, trail: deque) -> list[fg.Point3]:
        """The trail's points: those drawn before, and the ones added since."""
        last, points = self._trails.get(i, (-math.inf, None))
        if points is None:
            points = deque(maxlen=trail.maxlen)
        s, new = self.s, []
        for t, x, y, z in reversed(trail):
            if t <= last:
                break
            new.append(fg.Point3(x=x * s, y=y * s, z=z * s))
        points.extend(reversed(new))
        self._trails[i] = (trail[-1][0], points)
        return list(points)

    def _command(self, i: int, cmd) -> list[fg.Point3]:
        """The points of vehicle i's command, made once per command."""
        key = (cmd.seq, cmd.issued)
        drawn = self._commands.get(i)
        if drawn is None or drawn[0] != key:
            drawn = self._commands[i] = (key, self._points(self._command_xy(cmd),
                                                           cmd.z * self.s))
        return drawn[1]

    @staticmethod
    def _command_xy(cmd) -> list[tuple[float, float]]:
        every = max(1, len(cmd.t) // COMMAND_POINTS)
        xy = list(zip(cmd.x[::every], cmd.y[::every], strict=True))
        xy.append((cmd.x[-1], cmd.y[-1]))
        return xy

    def _enu_transform(self, ns: int) -> fg.FrameTransform:
        rot = math.radians(self.view.mission.scenario.region.rotation)
        return fg.FrameTransform(timestamp=stamp(ns), parent_frame_id=ENU_FRAME,
                                 child_frame_id=MISSION_FRAME,
                                 translation=fg.Vector3(x=0.0, y=0.0, z=0.0), rotation=yaw(rot))

    def _fix(self, ns: int, i: int, st) -> fg.LocationFix:
        lat, lon, alt = self.earth.to_geodetic(st.x, st.y, st.z)
        ve, vn, vu = self.earth.velocity_to_enu(st.speed * math.cos(st.heading),
                                                st.speed * math.sin(st.heading), st.vz)
        north_cw = math.pi / 2 - float(self.earth.yaw_of(st.heading))
        return fg.LocationFix(timestamp=stamp(ns), frame_id=vehicle_frame(i),
                              latitude=float(lat), longitude=float(lon), altitude=float(alt),
                              heading=north_cw % (2 * math.pi),
                              velocity=fg.Vector3(x=float(ve), y=float(vn), z=float(vu)),
                              color=colour(i))

    def targets(self, ns: int) -> list:
        """/scene/targets: each track's 2-sigma covariance ellipse coloured by its class
        probability, with its status; the true targets (simulation) as spheres."""
        s, ents = self.s, []
        b = self.view.beliefs
        for tr in b.tracks if b is not None else []:
            P = np.array([[tr.cov[0], tr.cov[1]], [tr.cov[1], tr.cov[2]]])
            w, V = np.linalg.eigh(P)
            a = np.linspace(0, 2 * np.pi, 36, endpoint=False)
            unit = np.column_stack([np.cos(a), np.sin(a)]) * 2 * np.sqrt(np.maximum(w, 0))
            xy = unit @ V.T + [tr.x, tr.y]
            confirmed = tr.status == "confirmed"
            alpha = 0.35 if tr.status == "rejected" else 1.0
            text = fg.TextPrimitive(
                pose=pose(tr.x * s, tr.y * s, 1.0), billboard=True, font_size=12,
                scale_invariant=True, color=class_colour(tr.p_adversarial, alpha),
                text=f"track {tr.track} {tr.status} p={tr.p_adversarial:.2f} "
                     f"pi={tr.p_detect:.2f}")
            ents.append(self._entity(ns, f"track/{tr.track}", texts=[text], lines=[
                self._loop(xy, class_colour(tr.p_adversarial, alpha), 0.1,
                           thickness=4 if confirmed else 2)]))
        d = 0.015 * self.size
        for k, tg in enumerate(self.view.truth):
            ents.append(self._entity(ns, f"truth/{k}", spheres=[fg.SpherePrimitive(
                pose=pose(tg.x * s, tg.y * s, 0.0), size=fg.Vector3(x=d, y=d, z=d),
                color=ORANGE if tg.adversarial else fg.Color(r=0.2, g=0.8, b=0.3, a=1.0))]))
        # a track no longer reported is deleted: the update replaces the whole topic
        return [("/scene/targets", fg.SceneUpdate(
            deletions=[fg.SceneEntityDeletion(timestamp=stamp(ns), id="",
                                              type=fg.SceneEntityDeletionType.All)],
            entities=ents))]

    def grids(self, ns: int) -> list:
        """/grid/*: the prior, the adapted prior (eq. 28-29) and the coverage deficit, each
        reconstructed on the mission grid (cells of the scenario's `[region] grid`)."""
        m = self.view.mission
        nx, ny = m.grid.shape
        adapted = m.basis.reconstruct(self.view.adapted_mu(), nx, ny)
        deficit = m.basis.reconstruct(self.view.deficit_coefficients(), nx, ny)
        return [("/grid/prior", self._grid(ns, m.density, -0.3)),
                ("/grid/adapted_prior", self._grid(ns, adapted, -0.2)),
                ("/grid/coverage_deficit", self._grid(ns, deficit, -0.1))]

    def _grid(self, ns: int, field: np.ndarray, z: float) -> fg.Grid:
        m = self.view.mission
        nx, ny = field.shape
        data = np.ascontiguousarray(field.T, dtype="<f4")  # rows along y, columns along x
        return fg.Grid(
            timestamp=stamp(ns), frame_id=MISSION_FRAME,
            pose=pose(m.region.x_min * self.s, m.region.y_min * self.s, z),
            column_count=nx,
            cell_size=fg.Vector2(x=m.region.width / nx * self.s, y=m.region.height / ny * self.s),
            row_stride=4 * nx, cell_stride=4,
            fields=[fg.PackedElementField(name="value", offset=0,
                                          type=fg.PackedElementFieldNumericType.Float32)],
            data=data.tobytes())

    def status(self) -> dict:
        """/mission/status as a JSON object (STATUS_SCHEMA)."""
        v, st = self.view, self.view.status
        n = max(v.vehicles, default=-1) + 1
        errors = [v.vehicles[i].tracking_error() if i in v.vehicles else None for i in range(n)]
        tracks = v.beliefs.tracks if v.beliefs is not None else []
        return {"t": v.t, "phi": st.phi if st else None, "live": len(st.live) if st else 0,
                "replans": st.replans if st else 0, "rejected": st.rejected if st else 0,
                "tracking_error": [None if e is None else e * self.s for e in errors],
                "tracks": len(tracks),
                "confirmed": sum(1 for tr in tracks if tr.status == "confirmed")}
