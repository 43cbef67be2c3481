"""Typed, versioned messages exchanged by the services, and their codec (msgspec/msgpack).

Every message is a msgspec Struct tagged with its kind and schema version ("type":
"vehicle_state/1"), so a message of another kind or version fails decoding. Decoding also
validates: types, ranges, and finiteness (a NaN never enters a service). The `Codec`
counts and logs (once per kind) what it rejects, and never raises on bad bytes.
"""

from __future__ import annotations

import logging
from collections import Counter
from typing import Annotated, Literal

import msgspec
from msgspec import Meta

log = logging.getLogger(__name__)

Mode = Literal["waiting", "tracking", "loiter", "rtl", "landing", "landed"]
Status = Literal["tentative", "confirmed", "rejected"]

# Bounds checked in C by the decoder: NaN fails every comparison, so these also reject NaN
# and infinities where a message enters a service.
F = Annotated[float, Meta(ge=-1e9, le=1e9)]  # a finite number
Time = Annotated[float, Meta(ge=0.0, le=1e9)]  # mission time [s]
Prob = Annotated[float, Meta(ge=0.0, le=1.0)]
NonNeg = Annotated[float, Meta(ge=0.0, le=1e9)]
Id = Annotated[int, Meta(ge=0, le=1_000_000)]


class _Message(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True,
               tag_field="type", gc=False):
    """Base of every message: a tagged, closed, immutable struct. Messages hold no
    reference cycles, so they are kept out of the cyclic GC (gc=False): a recorder holds
    tens of thousands of them."""


class VehicleState(_Message, tag="vehicle_state/1"):
    """A vehicle's state estimate (sec. III.B, S-hat), mission frame, at mission time t."""

    vehicle: Id
    t: Time
    x: F
    y: F
    z: F
    heading: Annotated[float, Meta(ge=-7.0, le=7.0)]  # rad, CCW from +x
    speed: NonNeg  # horizontal ground speed
    turn_rate: F  # rad/s
    vz: F = 0.0
    mode: Mode = "tracking"


class TruePose(_Message, tag="true_pose/1"):
    """Ground truth of the simulated vehicle: for the simulated sensor and the record only."""

    vehicle: Id
    t: Time
    x: F
    y: F
    z: F
    heading: F
    speed: NonNeg
    turn_rate: F


class TrajectoryCommand(_Message, tag="trajectory_command/1"):
    """A time-parameterised trajectory for one vehicle over [t[0], t[-1]] (eq. 33).

    Pitch, roll and their rates are commanded zero and not carried.
    """

    vehicle: Id
    seq: Annotated[int, Meta(ge=0)]
    issued: Time  # mission time of the replan
    t: Annotated[list[Time], Meta(min_length=2, max_length=100_000)]
    x: list[F]
    y: list[F]
    heading: list[F]
    speed: list[NonNeg]
    turn_rate: list[F]
    z: F  # Z_d, the vehicle's altitude layer

    def __post_init__(self) -> None:
        n = len(self.t)
        if n < 2:
            raise ValueError("t: expected at least 2 samples")
        for name in ("x", "y", "heading", "speed", "turn_rate"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name}: expected {n} samples like t")
        if any(b <= a for a, b in zip(self.t, self.t[1:], strict=False)):
            raise ValueError("t: expected strictly increasing times")


class Detection(_Message, tag="detection/1"):
    """One ATR report in a look: measured position and observed class."""

    x: F
    y: F
    adversarial: bool


class Look(_Message, tag="look/1"):
    """One camera look: the circular footprint and its detections (possibly none)."""

    vehicle: Id
    seq: Annotated[int, Meta(ge=0)]
    t: Time
    x: F  # footprint centre
    y: F
    radius: Annotated[float, Meta(gt=0.0, le=1e9)]
    detections: list[Detection] = []


class TargetBelief(_Message, tag="target_belief/1"):
    """What fusion believes about one track (sec. II.C)."""

    track: Id
    x: F
    y: F
    cov: tuple[F, F, F]  # P_xx, P_xy, P_yy
    p_detect: Prob  # pi: SPRT detection probability
    p_adversarial: Prob  # p: class probability
    status: Status
    weight: Prob  # w_i of eq. 30, normalised


class TargetBeliefs(_Message, tag="target_beliefs/1"):
    seq: Annotated[int, Meta(ge=0)]
    t: Time
    tracks: list[TargetBelief] = []


class MissionStatus(_Message, tag="mission_status/1"):
    """The coordinator's view: coverage metric phi (eq. 2), live vehicles and their layers,
    and how many messages it has turned away so far (its Health says which and why)."""

    t: Time
    phi: NonNeg | None
    live: list[Id]
    altitudes: list[F]
    replans: Annotated[int, Meta(ge=0)]
    rejected: Annotated[int, Meta(ge=0)] = 0
    # vehicle -> its autopilot's last report, in a line (vehicles flown through MAVLink)
    autopilots: Annotated[dict[Id, Line], Meta(max_length=256)] = {}


class MissionStart(_Message, tag="mission_start/1"):
    """Announced by the launcher once every service is alive: the shared mission clock."""

    mission: str
    wall_start: Annotated[float, Meta(ge=0.0, le=1e11)]  # POSIX time at mission time 0
    speed: Annotated[float, Meta(gt=0.0, le=1e6)]  # mission seconds per wall second
    duration: NonNeg


class MissionStop(_Message, tag="mission_stop/1"):
    """Announced by the station (`smc stop`): the mission that started at `wall_start` ends
    at mission time t, as it would at its duration's end (vehicles return and land). A
    stop stamped for another start is no stop of this one."""

    mission: str
    wall_start: Annotated[float, Meta(ge=0.0, le=1e11)]  # the MissionStart it ends
    t: Time  # mission time of the stop, by the station's clock


Count = Annotated[int, Meta(ge=0)]
Line = Annotated[str, Meta(max_length=200)]


class AutopilotReport(_Message, tag="autopilot_report/1"):
    """What a vehicle's autopilot says, through its bridge: its mode, whether armed, how
    far the bridge's sequence got, and the last MAVLink ACK or failure (at 1 Hz and on
    each ACK). The coordinator carries the last of each vehicle in MissionStatus."""

    vehicle: Id
    t: Time
    mode: Line  # the autopilot's own ("offboard", "auto.loiter", "guided", ...)
    armed: bool
    phase: Literal["preflight", "streaming", "engaged", "returning"]
    last: Line = ""  # e.g. "MAV_CMD_DO_SET_MODE: accepted", "not ready to arm: GPS fix 1"
    refused: Count = 0  # ACKs and uploads the autopilot refused so far


class Health(_Message, tag="health/1"):
    """What a service turned away (decoding failures, plausibility gates), published when
    its counts change, at most once a second: counts per "Kind: reason" and per key."""

    role: Annotated[str, Meta(max_length=64)]
    ident: Id
    t: Time
    rejected: Annotated[dict[str, Count], Meta(max_length=256)]
    keys: Annotated[dict[str, Count], Meta(max_length=256)] = {}
    # per kind, samples a newer one of their key replaced before they were handled (the
    # newest-wins policy, not a rejection)
    superseded: Annotated[dict[str, Count], Meta(max_length=64)] = {}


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
