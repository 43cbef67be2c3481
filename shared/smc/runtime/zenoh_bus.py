"""The Zenoh adapter: the only module that imports zenoh (import-linter checks it). Config
files, sessions, a `ZenohBus` over one session, an `EventLoop` that runs all of a service's
events on one thread (Zenoh callbacks only enqueue), and a `WallClock` sped up by a factor
shared by every service of the mission.
"""

from __future__ import annotations

import heapq
import itertools
import json
import logging
import queue
import threading
import time
from collections.abc import Callable
from pathlib import Path

import zenoh
import zenoh.ext

from smc.messages import (
    ENCODING,
    Codec,
    Health,
    Look,
    MissionStart,
    MissionStatus,
    TargetBeliefs,
    TrajectoryCommand,
    TruePose,
    VehicleState,
)
from smc.runtime import config_files
from smc.runtime.bus import AliveHandler, Answer, Bus, Clock, Handler, Timer
from smc.runtime.mailbox import Mailbox

log = logging.getLogger(__name__)

# How many samples of one key wait for a service's loop, by kind: only the newest matters
# for a command, a pose, beliefs, the start; a coordinator counts every state report as
# coverage (a few may wait while it replans); fusion must not lose a look; the recorder
# (kind None: everything) keeps a deep backlog and drains it at stop.
DEPTH: dict[type | None, int] = {TrajectoryCommand: 1, TruePose: 1, TargetBeliefs: 1,
                                 MissionStart: 1, VehicleState: 8, MissionStatus: 16,
                                 Health: 4, Look: 64, None: 4096}
DEFAULT_DEPTH = 16
RECOVER_DEPTH = 4096  # a recovering subscription's replay comes in one burst: room for it
HEARTBEAT = 1.0  # s: a history keeper says its last seq if it changed (a lost last sample)
BATCH = 64  # samples a loop turn takes from one mailbox before timers get a look in


# -- configuration ----------------------------------------------------------------------
def base_config(mode: str) -> dict:
    """Settings every session of ours uses: no multicast scouting (nothing leaves the
    machine unasked), no scouting delay, short lease so a frozen node is noticed."""
    return {
        "mode": mode,
        "scouting": {"multicast": {"enabled": False}, "delay": 0},
        "transport": {"link": {"tx": {"lease": 2000}}},
    }


def client_config(endpoint: str, **extra) -> dict:
    cfg = base_config("client")
    cfg["connect"] = {"endpoints": [endpoint]}
    return _merge(cfg, extra)


def router_config(endpoint: str, **extra) -> dict:
    cfg = base_config("router")
    cfg["listen"] = {"endpoints": [endpoint]}
    return _merge(cfg, extra)


def _merge(a: dict, b: dict) -> dict:
    for k, v in b.items():
        a[k] = _merge(a.get(k, {}), v) if isinstance(v, dict) and isinstance(a.get(k), dict) \
            else v
    return a


def write_config(path: Path, cfg: dict) -> Path:
    path.write_text(json.dumps(cfg, indent=2) + "\n")
    return path


def load_config(path, extra: dict | None = None) -> zenoh.Config:
    """A Zenoh config from a JSON5 file (a clear error if it is missing or malformed, or
    if a certificate, key or password file it names is missing or damaged), with `extra`'s
    top-level entries set over it (a service's own ingress limits)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such Zenoh config file")
    try:
        cfg = zenoh.Config.from_file(str(p))
    except zenoh.ZError as e:
        raise ValueError(f"{p}: not a valid Zenoh config: {e}") from None
    config_files.check(lambda name: setting(cfg, name), p)
    for key, value in (extra or {}).items():
        cfg.insert_json5(key, json.dumps(value))
    return cfg


def open_session(cfg, log: str = "error") -> zenoh.Session:
    """A session; `log`: Zenoh's log filter (RUST_LOG syntax) unless RUST_LOG is set."""
    zenoh.init_log_from_env_or(log)
    if isinstance(cfg, dict):
        cfg = zenoh.Config.from_json5(json.dumps(cfg))
    return zenoh.open(cfg)


def key_expr(text: str) -> str:
    """`text` as a Zenoh key expression, or a ValueError saying what is wrong with it."""
    try:
        return str(zenoh.KeyExpr(text))
    except zenoh.ZError as e:
        raise ValueError(str(e).split(" at /", 1)[0]) from None


def setting(cfg, path: str):
    """The value at `path` ("a/b/c") of a config (a zenoh.Config or a dict), None if unset."""
    if isinstance(cfg, dict):
        for part in path.split("/"):
            cfg = cfg.get(part) if isinstance(cfg, dict) else None
        return cfg
    try:
        return json.loads(cfg.get_json(path))
    except zenoh.ZError:
        return None


# -- event loop and clock -----------------------------------------------------------------
class EventLoop:
    """Runs posted callbacks and due timers on the calling thread, until stopped."""

    def __init__(self) -> None:
        # queue.Queue, not SimpleQueue: a SIGTERM arriving while the main thread waits in
        # SimpleQueue.get(timeout) left it blocked (seen: 8 s, past the stop timeout).
        self._q: queue.Queue = queue.Queue()
        self._timers: list = []
        self._seq = itertools.count()
        self._lock = threading.Lock()
        self.errors = 0

    def post(self, fn: Callable, *args) -> None:
        """Thread-safe: run fn(*args) on the loop."""
        self._q.put((fn, args))

    def call_at_wall(self, wall: float, fn: Callable) -> None:
        with self._lock:
            heapq.heappush(self._timers, (wall, next(self._seq), fn))
        self._q.put(None)  # wake the loop

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            with self._lock:
                due = self._timers[0][0] if self._timers else None
            now = time.time()
            if due is not None and due <= now:
                with self._lock:
                    _, _, fn = heapq.heappop(self._timers)
                self._call(fn, ())
                continue
            timeout = 0.1 if due is None else min(0.1, due - now)
            try:
                item = self._q.get(timeout=max(timeout, 0.0))
            except queue.Empty:
                continue
            if item is not None:
                self._call(*item)

    def drain(self, timeout: float) -> int:
        """After run(): what is still queued (messages received before the stop), until
        none is left or `timeout` wall seconds pass; timers no longer fire. Returns how
        many callbacks it ran."""
        deadline, n = time.monotonic() + timeout, 0
        while time.monotonic() < deadline:
            try:
                item = self._q.get_nowait()
            except queue.Empty:
                return n
            if item is not None:
                self._call(*item)
                n += 1
        return n

    def _call(self, fn, args) -> None:
        try:
            fn(*args)
        except Exception:  # a bug in a handler must not take the service down
            self.errors += 1
            log.exception("error in an event handler (service keeps running)")


class WallClock(Clock):
    """Mission time = (wall time - wall_start) * speed, once the mission has started."""

    def __init__(self, loop: EventLoop):
        self.loop = loop
        self.wall_start: float | None = None
        self.speed = 1.0

    def start(self, wall_start: float, speed: float) -> None:
        self.wall_start, self.speed = wall_start, speed

    def running(self) -> bool:
        return self.wall_start is not None

    def now(self) -> float:
        if self.wall_start is None:
            return 0.0
        return max(0.0, (time.time() - self.wall_start) * self.speed)

    def wall_of(self, t: float) -> float | None:
        return None if self.wall_start is None else self.wall_start + t / self.speed

    def every(self, period: float, callback, *, first: float | None = None) -> Timer:
        if not period > 0:
            raise ValueError("timer period must be positive")
        timer = Timer()
        t0 = self.now() + period if first is None else first

        def fire(k: int) -> None:
            if timer.cancelled:
                return
            callback()
            # skip ticks missed under overload instead of bursting to catch up
            k_next = max(k + 1, int((self.now() - t0) // period) + 1)
            self.loop.call_at_wall(self.wall_of(t0 + k_next * period), lambda: fire(k_next))

        self.loop.call_at_wall(self.wall_of(t0), lambda: fire(0))
        return timer

    def call_at(self, t: float, callback) -> Timer:
        timer = Timer()
        self.loop.call_at_wall(self.wall_of(t),
                               lambda: None if timer.cancelled else callback())
        return timer


# -- bus ------------------------------------------------------------------------------------
class ZenohBus(Bus):
    """Typed pub/sub and liveliness over one Zenoh session; handlers run on the loop."""

    def __init__(self, session: zenoh.Session, loop: EventLoop, *, express: bool = True):
        self.session = session
        self.express = express  # each sample sent at once; False: batched (throughput)
        self.loop = loop
        self.codec = Codec()
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._declared: list = []
        self._boxes: list[tuple[type | None, Mailbox]] = []

    def publish(self, key: str, msg) -> None:
        self.publish_raw(key, self.codec.encode(msg))

    def publish_raw(self, key: str, data: bytes) -> None:
        pub = self._pubs.get(key)
        if pub is None:
            pub = self._pubs[key] = self.session.declare_publisher(
                key, encoding=zenoh.Encoding(ENCODING),
                congestion_control=zenoh.CongestionControl.BLOCK, express=self.express)
        pub.put(data)

    def declare_publisher(self, key: str, *, history: int) -> None:
        """Zenoh's advanced publisher (zenoh-ext): its last `history` samples cached and
        answered from this process, each numbered (sample miss detection, a sporadic
        HEARTBEAT), its presence a liveliness token under `key/@adv/pub/...`, so that a
        recovering subscriber asks it for what it missed once a link returns."""
        if history < 1:
            raise ValueError(f"history of {key}: expected at least 1 sample, got {history}")
        if key in self._pubs:
            raise ValueError(f"{key}: already declared (declare it before publishing)")
        self._pubs[key] = zenoh.ext.declare_advanced_publisher(
            self.session, key, encoding=zenoh.Encoding(ENCODING),
            congestion_control=zenoh.CongestionControl.BLOCK, express=self.express,
            cache=zenoh.ext.CacheConfig(max_samples=history),
            sample_miss_detection=zenoh.ext.MissDetectionConfig(sporadic_heartbeat=HEARTBEAT),
            publisher_detection=True)

    def subscribe(self, keyexpr: str, kind: type | None, handler: Handler, *,
                  recover: bool = False, backlog: int | None = None) -> None:
        """Samples are decoded where they arrive (what fails is counted there and never
        queued), then wait in a bounded mailbox (smc.runtime.mailbox) of DEPTH[kind] per
        key, served to the loop a batch at a time, keys in turn. recover: Zenoh's advanced
        subscriber asks an advanced publisher's cache for what it missed (a gap in its
        numbers, a heartbeat ahead, its token back after a partition) and hands it on in
        the publisher's order, once each; a mailbox of RECOVER_DEPTH holds the replay."""
        box = Mailbox(backlog or (RECOVER_DEPTH if recover else DEPTH.get(kind, DEFAULT_DEPTH)))
        self._boxes.append((kind, box))
        post, decode, call = self.loop.post, self.codec.decode, self.loop._call

        def drain() -> None:
            batch, more = box.take(BATCH)
            if more:
                post(drain)  # after what else is waiting: timers and other keys get a turn
            for key, msg in batch:
                call(handler, (key, msg))  # a handler's bug costs that message alone

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            msg = decode(sample.payload.to_bytes(), kind, where=key)
            if msg is not None and box.put(key, msg):
                post(drain)

        if recover:
            self._declared.append(zenoh.ext.declare_advanced_subscriber(
                self.session, keyexpr, on_sample,
                history=zenoh.ext.HistoryConfig(detect_late_publishers=True),
                recovery=zenoh.ext.RecoveryConfig(heartbeat=True)))
        else:
            self._declared.append(self.session.declare_subscriber(keyexpr, on_sample))

    def subscribe_raw(self, keyexpr: str, handler: Callable[[str, bytes, float], None]) \
            -> None:
        """handler(key, payload, wall time of arrival) for every sample, undecoded, on the
        loop: for tools that show the bus as it is (`smc topic`)."""
        post = self.loop.post

        def on_sample(sample: zenoh.Sample) -> None:
            post(handler, str(sample.key_expr), sample.payload.to_bytes(), time.time())

        self._declared.append(self.session.declare_subscriber(key_expr(keyexpr), on_sample))

    @property
    def overflow(self) -> dict[str, int]:
        """Samples each kind's mailboxes dropped for want of room (a flood, or a loop
        behind)."""
        return self._per_kind("dropped")

    @property
    def superseded(self) -> dict[str, int]:
        """Samples replaced by a newer one of their key before the loop took them."""
        return self._per_kind("superseded")

    def _per_kind(self, what: str) -> dict[str, int]:
        out: dict[str, int] = {}
        for kind, box in self._boxes:
            name = kind.__name__ if kind is not None else "message"
            out[name] = out.get(name, 0) + getattr(box, what)
        return {k: v for k, v in out.items() if v}

    def _deliver(self, key: str, data: bytes, kind, handler: Handler) -> None:
        msg = self.codec.decode(data, kind, where=key)
        if msg is not None:
            handler(key, msg)

    def declare_queryable(self, key: str, answer: Answer) -> None:
        post, encoding = self.loop.post, zenoh.Encoding(ENCODING)

        def reply(query: zenoh.Query) -> None:  # on the loop; the query lives until then
            msg = answer(str(query.key_expr))
            if msg is not None:
                query.reply(key, self.codec.encode(msg), encoding=encoding)
            query.drop()

        self._declared.append(self.session.declare_queryable(key, lambda q: post(reply, q)))

    def query(self, keyexpr: str, kind: type, handler: Handler, timeout: float = 2.0) -> None:
        post, deliver = self.loop.post, self._deliver

        def on_reply(reply: zenoh.Reply) -> None:
            try:
                ok = reply.ok
                key, data = str(ok.key_expr), ok.payload.to_bytes()
            except Exception:  # an error reply, or none
                return
            post(deliver, key, data, kind, handler)

        self.session.get(keyexpr, on_reply, timeout=timeout)

    def declare_alive(self, key: str) -> None:
        self._declared.append(self.session.liveliness().declare_token(key))

    def watch_alive(self, keyexpr: str, handler: AliveHandler) -> None:
        post = self.loop.post

        def on_sample(sample: zenoh.Sample) -> None:
            post(handler, str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        self._declared.append(self.session.liveliness().declare_subscriber(
            keyexpr, on_sample, history=True))

    def close(self) -> None:
        """Undeclare everything (a callback subscriber left declared hangs the exit)."""
        for obj in reversed(self._declared):
            try:
                obj.undeclare()
            except zenoh.ZError:
                pass
        self._declared.clear()
        for pub in self._pubs.values():
            try:
                pub.undeclare()
            except zenoh.ZError:
                pass
        self._pubs.clear()
