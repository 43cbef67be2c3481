"""Typed, versioned messages exchanged by the services, and their codec (msgspec/msgpack).

Every message is a msgspec Struct tagged with its kind and schema version ("type":
"vehicle_state/1"), so a message of another kind or version fails decoding. Decoding also
validates: types, ranges, and finiteness (a NaN never enters a service). The `Codec`
counts and logs (once per kind) what it rejects, and never raises on bad bytes.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from typing import Literal

import msgspec

log = logging.getLogger(__name__)

Mode = Literal["waiting", "tracking", "loiter", "rtl", "landing", "landed"]
Status = Literal["tentative", "confirmed", "rejected"]


class _Message(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True,
               tag_field="type"):
    """Base: every float field must be finite."""

    def __post_init__(self) -> None:
        for name in self.__struct_fields__:
            _check_finite(name, getattr(self, name))


def _check_finite(name: str, value) -> None:
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"{name}: expected a finite number, got {value}")
    elif isinstance(value, (list, tuple)) and value and isinstance(value[0], float):
        if not all(math.isfinite(v) for v in value):
            raise ValueError(f"{name}: expected finite numbers")


class VehicleState(_Message, tag="vehicle_state/1"):
    """A vehicle's state estimate (sec. III.B, S-hat), mission frame, at mission time t."""

    vehicle: int
    t: float
    x: float
    y: float
    z: float
    heading: float  # rad, CCW from +x
    speed: float  # horizontal ground speed
    turn_rate: float  # rad/s
    vz: float = 0.0
    mode: Mode = "tracking"


class TruePose(_Message, tag="true_pose/1"):
    """Ground truth of the simulated vehicle: for the simulated sensor and the record only."""

    vehicle: int
    t: float
    x: float
    y: float
    z: float
    heading: float
    speed: float
    turn_rate: float


class TrajectoryCommand(_Message, tag="trajectory_command/1"):
    """A time-parameterised trajectory for one vehicle over [t[0], t[-1]] (eq. 33).

    Pitch, roll and their rates are commanded zero and not carried.
    """

    vehicle: int
    seq: int
    issued: float  # mission time of the replan
    t: list[float]
    x: list[float]
    y: list[float]
    heading: list[float]
    speed: list[float]
    turn_rate: list[float]
    z: float  # Z_d, the vehicle's altitude layer

    def __post_init__(self) -> None:
        super().__post_init__()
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

    x: float
    y: float
    adversarial: bool


class Look(_Message, tag="look/1"):
    """One camera look: the circular footprint and its detections (possibly none)."""

    vehicle: int
    seq: int
    t: float
    x: float  # footprint centre
    y: float
    radius: float
    detections: list[Detection] = []

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.radius <= 0:
            raise ValueError("radius: expected a positive footprint radius")


class TargetBelief(_Message, tag="target_belief/1"):
    """What fusion believes about one track (sec. II.C)."""

    track: int
    x: float
    y: float
    cov: tuple[float, float, float]  # P_xx, P_xy, P_yy
    p_detect: float  # pi: SPRT detection probability
    p_adversarial: float  # p: class probability
    status: Status
    weight: float  # w_i of eq. 30, normalised


class TargetBeliefs(_Message, tag="target_beliefs/1"):
    seq: int
    t: float
    tracks: list[TargetBelief] = []


class MissionStatus(_Message, tag="mission_status/1"):
    """The coordinator's view: coverage metric phi (eq. 2), live vehicles and their layers."""

    t: float
    phi: float | None
    live: list[int]
    altitudes: list[float]
    replans: int


class MissionStart(_Message, tag="mission_start/1"):
    """Announced by the launcher once every service is alive: the shared mission clock."""

    mission: str
    wall_start: float  # POSIX time at mission time 0
    speed: float  # mission seconds per wall second
    duration: float

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.speed <= 0:
            raise ValueError("speed: expected a positive factor")


ALL_TYPES = (VehicleState, TruePose, TrajectoryCommand, Look, TargetBeliefs, MissionStatus,
             MissionStart)
Message = (VehicleState | TruePose | TrajectoryCommand | Look | TargetBeliefs | MissionStatus
           | MissionStart)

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


def to_builtins(msg: _Message) -> dict:
    """The message as plain JSON-able data (for the recorder's JSON channels)."""
    return msgspec.to_builtins(msg)


def json_schema(kind: type) -> dict:
    return msgspec.json.schema(kind)
