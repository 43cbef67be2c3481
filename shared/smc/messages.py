"""Typed, versioned messages exchanged by the services, and their codec (msgspec/msgpack).

Every message is a msgspec Struct tagged with its kind and schema version ("type":
"vehicle_state/1"), so a message of another kind or version fails decoding. Decoding also
validates: types, ranges, and finiteness (a NaN never enters a service). The `Codec`
counts and logs (once per kind) what it rejects, and never raises on bad bytes.

Every field carries its meaning, unit and (for positions and headings) frame (`doc`): they
reach the JSON schema of each kind (`json_schema`, the log's channel schemas) and the
message reference, docs/messages.md (`python -m smc.app.message_docs`). Lengths are in the
scenario's `[region] units`, feet or metres; times are mission seconds.
"""

from __future__ import annotations

import logging
import operator
from collections import Counter
from typing import Annotated, Literal

import msgspec
from msgspec import Meta

log = logging.getLogger(__name__)

# Units: lengths and what derives from them follow the scenario's units (smc.frames).
LENGTH, SPEED, AREA = "ft or m", "ft/s or m/s", "ft^2 or m^2"
MISSION = "mission"  # the mission frame: x/y in the region, z up (smc.frames)


def doc(kind, description: str, unit: str, frame: str | None = None):
    """`kind` with its meaning and unit ("-": an id, name, flag or choice; "1": a count or
    a ratio), and its frame, for the JSON schema: the decoder checks none of them."""
    extra = {"unit": unit} | ({"frame": frame} if frame else {})
    return Annotated[kind, Meta(description=description, extra_json_schema=extra)]


Mode = Literal["waiting", "tracking", "loiter", "rtl", "landing", "landed"]
Status = Literal["tentative", "confirmed", "rejected"]

# Bounds checked in C by the decoder: NaN fails every comparison, so these also reject NaN
# and infinities where a message enters a service.
F = Annotated[float, Meta(ge=-1e9, le=1e9)]  # a finite number
Time = Annotated[float, Meta(ge=0.0, le=1e9)]  # mission time [s]
Prob = Annotated[float, Meta(ge=0.0, le=1.0)]
NonNeg = Annotated[float, Meta(ge=0.0, le=1e9)]
Id = Annotated[int, Meta(ge=0, le=1_000_000)]
Count = Annotated[int, Meta(ge=0)]
Line = Annotated[str, Meta(max_length=200)]
Wall = Annotated[float, Meta(ge=0.0, le=1e11)]  # POSIX time [s]

# Fields several kinds share, with one meaning each.
Vehicle = doc(Id, "the vehicle's id, 0 .. N-1 (as in its keys)", "-")
X = doc(F, "position along the mission frame's x axis", LENGTH, MISSION)
Y = doc(F, "position along the mission frame's y axis", LENGTH, MISSION)
Z = doc(F, "altitude above the mission frame's origin (z up)", LENGTH, MISSION)
TurnRate = doc(F, "yaw rate: d(heading)/dt, counter-clockwise positive", "rad/s", MISSION)
GroundSpeed = doc(NonNeg, "horizontal ground speed", SPEED)
Mission = doc(str, "the mission's name: the <m> of its keys", "-")


class _Message(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True,
               tag_field="type", gc=False):
    """Base of every message: a tagged, closed, immutable struct. Messages hold no
    reference cycles, so they are kept out of the cyclic GC (gc=False): a recorder holds
    tens of thousands of them."""


class VehicleState(_Message, tag="vehicle_state/1"):
    """A vehicle's state estimate (sec. III.B, S-hat), mission frame, at mission time t."""

    vehicle: Vehicle
    t: doc(Time, "mission time of the estimate", "s")
    x: X
    y: Y
    z: Z
    heading: doc(Annotated[float, Meta(ge=-7.0, le=7.0)],
                 "heading, counter-clockwise from +x, in [-pi, pi]", "rad", MISSION)
    speed: GroundSpeed
    turn_rate: TurnRate
    vz: doc(F, "vertical speed, up positive", SPEED, MISSION) = 0.0
    mode: doc(Mode, "flight mode, as PX4's failsafes: waiting (no command yet), tracking, "
              "loiter (command stale), rtl (flight time spent: back to its start), landing, "
              "landed", "-") = "tracking"


class TruePose(_Message, tag="true_pose/1"):
    """Ground truth of the simulated vehicle: for the simulated sensor and the record only."""

    vehicle: Vehicle
    t: doc(Time, "mission time of the pose", "s")
    x: X
    y: Y
    z: Z
    heading: doc(F, "heading, counter-clockwise from +x", "rad", MISSION)
    speed: GroundSpeed
    turn_rate: TurnRate


class TrajectoryCommand(_Message, tag="trajectory_command/1"):
    """A time-parameterised trajectory for one vehicle over [t[0], t[-1]] (eq. 33).

    Pitch, roll and their rates are commanded zero and not carried.
    """

    vehicle: doc(Id, "the vehicle it commands", "-")
    seq: doc(Count, "the coordinator's command counter, increasing", "-")
    issued: doc(Time, "mission time of the replan that made it", "s")
    t: doc(Annotated[list[Time], Meta(min_length=2, max_length=100_000)],
           "mission times of the samples, strictly increasing", "s")
    x: doc(list[F], "x of the trajectory at each t", LENGTH, MISSION)
    y: doc(list[F], "y of the trajectory at each t", LENGTH, MISSION)
    heading: doc(list[F], "heading at each t, counter-clockwise from +x", "rad", MISSION)
    speed: doc(list[NonNeg], "horizontal speed at each t", SPEED)
    turn_rate: doc(list[F], "yaw rate at each t, counter-clockwise positive", "rad/s",
                   MISSION)
    z: doc(F, "Z_d, the vehicle's altitude layer, held along it", LENGTH, MISSION)

    def __post_init__(self) -> None:
        n = len(self.t)
        if n < 2:
            raise ValueError("t: expected at least 2 samples")
        for name in ("x", "y", "heading", "speed", "turn_rate"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name}: expected {n} samples like t")
        if any(map(operator.ge, self.t, self.t[1:])):  # some b <= a before it
            raise ValueError("t: expected strictly increasing times")


class Detection(_Message, tag="detection/1"):
    """One ATR report in a look: measured position and observed class."""

    x: doc(F, "measured x of the target", LENGTH, MISSION)
    y: doc(F, "measured y of the target", LENGTH, MISSION)
    adversarial: doc(bool, "the class the ATR observed: adversarial or not", "-")


class Look(_Message, tag="look/1"):
    """One camera look: the circular footprint and its detections (possibly none)."""

    vehicle: doc(Id, "the vehicle whose camera looked", "-")
    seq: doc(Count, "the sensor's look counter (a look sent again keeps its seq)", "-")
    t: doc(Time, "mission time of the look", "s")
    x: doc(F, "x of the footprint's centre", LENGTH, MISSION)
    y: doc(F, "y of the footprint's centre", LENGTH, MISSION)
    radius: doc(Annotated[float, Meta(gt=0.0, le=1e9)], "R, the footprint's radius", LENGTH)
    detections: doc(list[Detection], "what the ATR reported in the footprint (none: "
                    "nothing seen, which is evidence too)", "-") = []


class TargetBelief(_Message, tag="target_belief/1"):
    """What fusion believes about one track (sec. II.C)."""

    track: doc(Id, "the track's id, fusion's", "-")
    x: doc(F, "estimated x of the target (RLS)", LENGTH, MISSION)
    y: doc(F, "estimated y of the target (RLS)", LENGTH, MISSION)
    cov: doc(tuple[F, F, F], "P, the position's covariance: [P_xx, P_xy, P_yy]", AREA, MISSION)
    p_detect: doc(Prob, "pi: the SPRT's probability that the track is a target", "1")
    p_adversarial: doc(Prob, "p: the probability that the target is adversarial", "1")
    status: doc(Status, "the SPRT's decision so far; a confirmed track is shown tentative "
                "while the looks have not said it is no other confirmed track's target "
                "split in two (smc.belief.Tracker.shown)", "-")
    weight: doc(Prob, "w_i of eq. 30, normalised over the tracks", "1")


class TargetBeliefs(_Message, tag="target_beliefs/1"):
    """Fusion's beliefs about every track, at start and whenever they change."""

    seq: doc(Count, "fusion's counter (the same beliefs sent again keep theirs)", "-")
    t: doc(Time, "mission time of the beliefs", "s")
    tracks: doc(list[TargetBelief], "one belief per track", "-") = []


class MissionStatus(_Message, tag="mission_status/1"):
    """The coordinator's view: coverage metric phi (eq. 2), live vehicles and their layers,
    and how many messages it has turned away so far (its Health says which and why)."""

    t: doc(Time, "mission time of the replan", "s")
    phi: doc(NonNeg | None, "phi of eq. 2, all vehicles together (null: no coverage yet)",
             "1")
    live: doc(list[Id], "the vehicles being planned", "-")
    altitudes: doc(list[F], "Z_d of each vehicle of `live`, in its order", LENGTH, MISSION)
    replans: doc(Count, "replans so far", "1")
    rejected: doc(Count, "messages the coordinator turned away so far", "1") = 0
    autopilots: doc(Annotated[dict[Id, Line], Meta(max_length=256)],
                    "vehicle -> its autopilot's last report, in a line (vehicles flown "
                    "through MAVLink)", "-") = {}


class MissionStart(_Message, tag="mission_start/1"):
    """Announced by the launcher once every service is alive: the shared mission clock."""

    mission: Mission
    wall_start: doc(Wall, "POSIX time at mission time 0", "s")
    speed: doc(Annotated[float, Meta(gt=0.0, le=1e6)], "mission seconds per wall second",
               "1")
    duration: doc(NonNeg, "mission time of the end: vehicles return and land (0 or past "
                  "T_f: at T_f)", "s")


class MissionStop(_Message, tag="mission_stop/1"):
    """Announced by the station (`smc stop`): the mission that started at `wall_start` ends
    at mission time t, as it would at its duration's end (vehicles return and land). A
    stop stamped for another start is no stop of this one."""

    mission: Mission
    wall_start: doc(Wall, "the wall_start of the MissionStart it ends", "s")
    t: doc(Time, "mission time of the stop, by the station's clock", "s")


class AutopilotReport(_Message, tag="autopilot_report/1"):
    """What a vehicle's autopilot says, through its bridge: its mode, whether armed, how
    far the bridge's sequence got, and the last MAVLink ACK or failure (at 1 Hz and on
    each ACK). The coordinator carries the last of each vehicle in MissionStatus."""

    vehicle: Vehicle
    t: doc(Time, "mission time of the report", "s")
    mode: doc(Line, "the autopilot's own mode (\"offboard\", \"auto.loiter\", \"guided\", "
              "...)", "-")
    armed: doc(bool, "whether the autopilot is armed", "-")
    phase: doc(Literal["preflight", "streaming", "engaged", "returning"],
               "how far the bridge's sequence got: preflight (its checks), streaming "
               "(setpoints before the mode switch), engaged (following commands), "
               "returning (to launch)", "-")
    last: doc(Line, "the last ACK or failure, e.g. \"MAV_CMD_DO_SET_MODE: accepted\", "
              "\"not ready to arm: GPS fix 1\"", "-") = ""
    refused: doc(Count, "ACKs and uploads the autopilot refused so far", "1") = 0


class Health(_Message, tag="health/1"):
    """What a service turned away (decoding failures, plausibility gates), published when
    its counts change, at most once a second: counts per "Kind: reason" and per key."""

    role: doc(Annotated[str, Meta(max_length=64)], "the service's role (\"coordinator\", "
              "\"vehicle-sim\", ...)", "-")
    ident: doc(Id, "the service's id: its vehicle's, or 0", "-")
    t: doc(Time, "mission time of the counts", "s")
    rejected: doc(Annotated[dict[str, Count], Meta(max_length=256)],
                  "messages turned away so far, per \"Kind: reason\"", "1")
    keys: doc(Annotated[dict[str, Count], Meta(max_length=256)],
              "messages turned away so far, per key", "1") = {}
    superseded: doc(Annotated[dict[str, Count], Meta(max_length=64)],
                    "per kind, samples a newer one of their key replaced before they were "
                    "handled (the newest-wins policy, not a rejection)", "1") = {}


ALL_TYPES = (VehicleState, TruePose, TrajectoryCommand, Look, TargetBeliefs, MissionStatus,
             MissionStart, MissionStop, Health, AutopilotReport)
Message = (VehicleState | TruePose | TrajectoryCommand | Look | TargetBeliefs | MissionStatus
           | MissionStart | MissionStop | Health | AutopilotReport)

ENCODING = "application/x-msgpack"


class Codec:
    """msgpack encode/decode with validation; bad input is counted and dropped, not raised."""

    def __init__(self) -> None:
        self._enc = msgspec.msgpack.Encoder()
        self._decoders: dict[type, msgspec.msgpack.Decoder] = {}
        self._any = msgspec.msgpack.Decoder(Message)
        self.rejected: Counter[str] = Counter()

    def encode(self, msg: _Message) -> bytes:
        return self._enc.encode(msg)

    def decode(self, data: bytes, expected: type | None = None, *, where: str = ""):
        """The message, or None if `data` is not a valid message of the expected type."""
        dec = self._any if expected is None else self._decoders.get(expected)
        if dec is None:
            dec = self._decoders[expected] = msgspec.msgpack.Decoder(expected)
        try:
            return dec.decode(data)
        except (msgspec.ValidationError, msgspec.DecodeError) as e:
            kind = expected.__name__ if expected is not None else "message"
            self.rejected[kind] += 1
            if self.rejected[kind] == 1:
                log.warning("rejected an invalid %s%s: %s (further ones are only counted)",
                            kind, f" on {where}" if where else "", e)
            return None


def json_schema(kind: type) -> dict:
    return msgspec.json.schema(kind)
