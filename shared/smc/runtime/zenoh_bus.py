"""The Zenoh adapter: the only module that imports zenoh (import-linter checks it). Config
files, sessions, and a `ZenohBus` over one session, whose handlers run on the service's
event loop (smc.runtime.event_loop: Zenoh callbacks only enqueue).
"""

from __future__ import annotations

import json
import logging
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
from smc.runtime.bus import AliveHandler, Answer, Bus, Handler
from smc.runtime.event_loop import EventLoop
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
POLL = 0.002  # wall s between two looks at a batched subscription's ring (a state period
# at x50)
RING = 65536  # samples a batched subscription's ring holds, of all its keys together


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
        self._boxes: list[tuple[type | None, Mailbox | _Ring]] = []
        self._sources: list[Callable[[], bool]] = []  # batched subscriptions' takes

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
                  recover: bool = False, backlog: int | None = None,
                  batched: bool = False) -> None:
        """Samples are decoded where they arrive (what fails is counted there and never
        queued), then wait in a bounded mailbox (smc.runtime.mailbox) of DEPTH[kind] per
        key, served to the loop a batch at a time, keys in turn. recover: Zenoh's advanced
        subscriber asks an advanced publisher's cache for what it missed (a gap in its
        numbers, a heartbeat ahead, its token back after a partition) and hands it on in
        the publisher's order, once each; a mailbox of RECOVER_DEPTH holds the replay.
        batched: `_batched`."""
        if batched:
            return self._batched(keyexpr, kind, handler, recover, backlog or RING)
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

        self._declared.append(self._subscriber(keyexpr, on_sample, recover))

    def _batched(self, keyexpr: str, kind: type | None, handler: Handler, recover: bool,
                 ring: int) -> None:
        """The samples wait in Zenoh's own ring of `ring` (Rust: no Python runs as each
        arrives, where a callback costs about 60 us of it, the GIL's hand-off most) and the
        loop takes them every POLL s of wall time, BATCH at a time, in the order they came,
        decoding each then. A full ring drops its oldest, uncounted by Zenoh: each run of
        as many samples as it holds, taken without finding it empty (it may have been
        full), is counted as an overflow."""
        sub = self._subscriber(keyexpr, zenoh.handlers.RingChannel(ring), recover)
        self._declared.append(sub)
        seen = _Ring()
        self._boxes.append((kind, seen))
        decode, call, recv = self.codec.decode, self.loop._call, sub.try_recv

        def take() -> bool:
            for _ in range(BATCH):
                sample = recv()
                if sample is None:
                    seen.run = 0
                    return False
                seen.run += 1
                if seen.run == ring:  # as many as it holds without a pause: maybe full
                    seen.dropped += 1
                    seen.run = 0
                key = str(sample.key_expr)
                msg = decode(sample.payload.to_bytes(), kind, where=key)
                if msg is not None:
                    call(handler, (key, msg))
            return True

        self._sources.append(take)
        self.loop.add_source(take, POLL)

    def _subscriber(self, keyexpr: str, handler, recover: bool):
        if recover:
            return zenoh.ext.declare_advanced_subscriber(
                self.session, keyexpr, handler,
                history=zenoh.ext.HistoryConfig(detect_late_publishers=True),
                recovery=zenoh.ext.RecoveryConfig(heartbeat=True))
        return self.session.declare_subscriber(keyexpr, handler)

    def newest(self, key: str, kind: type, handler: Handler) -> Callable[[], None]:
        """Zenoh keeps the newest sample of `key` (a ring channel of one), and fetch()
        decodes it, if one came since the last, and hands it to handler."""
        sub = self.session.declare_subscriber(key, zenoh.handlers.RingChannel(1))
        self._declared.append(sub)

        def fetch() -> None:
            sample = sub.try_recv()
            if sample is not None:
                self._deliver(key, sample.payload.to_bytes(), kind, handler)

        return fetch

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
        for take in self._sources:
            self.loop.remove_source(take)
        self._sources.clear()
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


class _Ring:
    """What a batched subscription's ring is known to have dropped (mailbox-like)."""

    def __init__(self) -> None:
        self.dropped = 0  # runs of a whole ring's worth without a pause
        self.superseded = 0
        self.run = 0  # samples taken since it was last found empty
