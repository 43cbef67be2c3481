"""The interfaces services are written against: `Bus` (typed publish/subscribe, queries and
liveliness) and `Clock` (mission time and timers), plus the mission's key expressions.

A service never sees bytes or Zenoh: it publishes Structs and its handlers receive decoded,
validated Structs; a message that fails validation is counted and dropped by the bus.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from smc.messages import Codec

Handler = Callable[[str, Any], None]  # (key, message)
AliveHandler = Callable[[str, bool], None]  # (key, alive)
Answer = Callable[[str], Any]  # (key asked) -> the message to reply with, or None: no reply


class Bus(ABC):
    """Typed publish/subscribe with liveliness (presence) tokens."""

    codec: Codec

    @abstractmethod
    def publish(self, key: str, msg) -> None:
        """Publish a message Struct on a concrete key."""

    @abstractmethod
    def declare_publisher(self, key: str, *, history: int) -> None:
        """Keep this node's last `history` messages on `key` for the subscribers that
        recover (subscribe(..., recover=True)): after a partition (a datalink down) they
        get what they missed, in order, once each. publish() on it as on any key."""

    @abstractmethod
    def subscribe(self, keyexpr: str, kind: type, handler: Handler, *,
                  recover: bool = False, backlog: int | None = None,
                  batched: bool = False) -> None:
        """Call handler(key, msg) for every valid message of `kind` on keys matching keyexpr.
        recover: also what a publisher that keeps history (declare_publisher) said while
        it was out of reach, once the link returns, in its order; a late message may then
        be older than ones already handled. backlog: how many messages of one key may wait
        for a busy handler (default: the kind's; a recorder keeps a stall's worth).
        batched: for a subscriber of many messages that needs none of them at once (a
        recorder; a coordinator that counts every state but plans once a period): they
        may be handed on a few ms of wall time late, a batch at a time, for less CPU per
        message (ZenohBus: they wait in Zenoh's own queue, `backlog` of all keys together;
        here, as they come)."""

    def newest(self, key: str, kind: type, handler: Handler) -> Callable[[], None]:
        """For a service that wants only the newest message of `key`, and only now and then
        (a camera that looks once a second, at a pose sent fifty times as often): handler
        (key, msg) has it by the time the returned fetch() returns. Here a subscription
        hands each message on as it comes, and fetch does nothing; ZenohBus keeps the
        newest sample in Zenoh's Rust, where those it replaces cost no Python, and fetch
        decodes it and hands it on."""
        self.subscribe(key, kind, handler, backlog=1)
        return _nothing

    @abstractmethod
    def declare_queryable(self, key: str, answer: Answer) -> None:
        """Answer queries on `key` with the message answer(key) returns (none while it
        returns None): how a late joiner asks the station for the mission start."""

    @abstractmethod
    def query(self, keyexpr: str, kind: type, handler: Handler, timeout: float = 2.0) -> None:
        """Ask every queryable matching keyexpr; handler(key, msg) for each valid reply of
        `kind`, on the service's loop like every other event."""

    @abstractmethod
    def declare_alive(self, key: str) -> None:
        """Declare this node present under `key` until it closes (or dies)."""

    @abstractmethod
    def watch_alive(self, keyexpr: str, handler: AliveHandler) -> None:
        """Call handler(key, True/False) as tokens matching keyexpr appear and vanish,
        including those already present."""


class Timer:
    """A periodic or one-shot timer; cancel() stops it."""

    def __init__(self) -> None:
        self.cancelled = False

    def cancel(self) -> None:
        self.cancelled = True


class Clock(ABC):
    """Mission time in seconds, and timers in mission seconds."""

    speed: float = 1.0  # mission seconds per wall second

    def wall_of(self, t: float) -> float | None:
        """The POSIX time of mission time t; None where mission time runs on no wall clock
        (the seeded simulation, run as fast as it goes) or has not started."""
        return None

    @abstractmethod
    def now(self) -> float: ...

    def running(self) -> bool:
        """Has mission time 0 been announced (is now() mission time yet)?"""
        return True

    @abstractmethod
    def every(self, period: float, callback: Callable[[], None], *, first: float | None = None,
              ) -> Timer:
        """Call callback every `period` mission seconds, first at mission time `first`
        (default: now + period)."""

    @abstractmethod
    def call_at(self, t: float, callback: Callable[[], None]) -> Timer:
        """Call callback once at mission time t (at once if t has passed)."""


@dataclass(frozen=True)
class Keys:
    """Key expressions of one mission (DESIGN.md), so several missions can share a network."""

    mission: str

    def __post_init__(self) -> None:
        if not self.mission or any(c in self.mission for c in "/*$#?"):
            raise ValueError(f"mission name {self.mission!r}: expected a plain word")

    def _k(self, *parts) -> str:
        return "/".join(("smc", self.mission, *map(str, parts)))

    def state(self, vehicle="*") -> str:
        return self._k("vehicle", vehicle, "state")

    def command(self, vehicle="*") -> str:
        return self._k("vehicle", vehicle, "command")

    def autopilot(self, vehicle="*") -> str:
        return self._k("vehicle", vehicle, "autopilot")

    def truth(self, vehicle="*") -> str:
        return self._k("sim", "vehicle", vehicle, "truth")

    def look(self, vehicle="*") -> str:
        return self._k("sensor", vehicle, "look")

    def targets(self) -> str:
        return self._k("fusion", "targets")

    def status(self) -> str:
        return self._k("coordinator", "status")

    def start(self) -> str:
        return self._k("mission", "start")

    def stop(self) -> str:
        return self._k("mission", "stop")

    def health(self, role="*", ident="*") -> str:
        return self._k("health", role, ident)

    def alive(self, role="*", ident="*") -> str:
        return self._k("alive", role, ident)

    def alive_all(self) -> str:
        return self._k("alive", "**")

    def everything(self) -> str:
        return self._k("**")


def key_matches(keyexpr: str, key: str) -> bool:
    """Does a concrete key match a key expression ('*' one chunk, '**' any number)?"""
    return _match(keyexpr.split("/"), key.split("/"))


def _match(pat: list[str], key: list[str]) -> bool:
    if not pat:
        return not key
    head = pat[0]
    if head == "**":
        return any(_match(pat[1:], key[i:]) for i in range(len(key) + 1))
    if not key:
        return False
    if head == "*" or head == key[0]:
        return _match(pat[1:], key[1:])
    return False


def key_id(key: str, position: int) -> int | None:
    """The integer chunk of a key at a position (e.g. the vehicle id), or None."""
    parts = key.split("/")
    try:
        return int(parts[position])
    except (IndexError, ValueError):
        return None


def _nothing() -> None:
    pass
