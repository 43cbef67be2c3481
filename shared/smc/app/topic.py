"""`smc topic`: what a live mission says on its bus, as `ros2 topic` shows a ROS graph.

    smc topic list --zenoh CONFIG [--mission NAME] [--seconds S]
    smc topic echo KEY --zenoh CONFIG [--mission NAME] [--count N] [--seconds S] [--key]
    smc topic hz KEY --zenoh CONFIG [--mission NAME] [--seconds S] [--window N]

KEY is a key expression, wildcards (`*`, `**`) allowed: whole (`smc/demo/vehicle/*/state`)
or, given --mission, under the mission's `smc/<m>/` (`vehicle/*/state`). CONFIG is a Zenoh
client config, as `smc start` takes (`smc run` writes one: OUT/zenoh-client.json5).

- list: every key heard within `--seconds` (default 2), with its message type, rate and
  samples, and the liveliness tokens present (smc/<m>/alive/<role>/<id>);
- echo: one JSON line per message (with --key: {"key": ..., "message": ...}), until
  `--count` messages, `--seconds` or Ctrl-C;
- hz: per key, as `ros2 topic hz`: the mean rate over the last `--window` periods, their
  min, max and standard deviation, and how many; every second, or once after `--seconds`.

Rates are of wall time (a mission at `--speed X` publishes X times its mission-time rate,
docs/messages.md). Samples are decoded by the project's Codec (msgpack, validated): one
that is not a valid message is counted per key (the first reason logged), never fatal.

Exit codes (smc.app.errors): 0 heard something (Ctrl-C is how echo and hz end); 1 heard
nothing on KEY; 2 a bad flag, key or Zenoh config; 3 no Zenoh session or router.
"""

from __future__ import annotations

import math
import os
import statistics
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import msgspec

from smc.app import errors
from smc.app.errors import UsageError

if TYPE_CHECKING:
    from smc.runtime.event_loop import EventLoop
    from smc.runtime.zenoh_bus import ZenohBus

LIST_SECONDS = 2.0  # default window of `smc topic list` [wall s]
WINDOW = 10_000  # default periods `smc topic hz` keeps per key (as `ros2 topic hz`)
REPORT_PERIOD = 1.0  # wall s between two reports of `smc topic hz`


def run(args) -> int:
    """`smc topic list|echo|hz`: open a session with --zenoh, listen, report."""
    from smc.app.lifecycle import interrupt_event
    from smc.runtime import zenoh_bus as zb
    from smc.runtime.event_loop import EventLoop

    keyexpr = _keyexpr(getattr(args, "key", None), args.mission)
    try:
        zb.key_expr(keyexpr)
    except ValueError as e:
        raise UsageError(f"KEY {keyexpr}: {e}") from None
    try:
        cfg = zb.load_config(args.zenoh)
    except (FileNotFoundError, ValueError) as e:
        raise UsageError(f"--zenoh: {e}") from None
    try:
        session = zb.open_session(cfg)
    except Exception as e:  # zenoh's error: no router at the configured endpoint
        why = str(e).split(" at /")[0].strip()  # not where in zenoh's Rust it was said
        print(f"smc: error: no Zenoh session with {args.zenoh}: {why}", file=sys.stderr)
        return errors.NO_ZENOH
    loop, done = EventLoop(), interrupt_event()
    bus = zb.ZenohBus(session, loop)
    try:
        tap = Tap(bus, loop, done, window=getattr(args, "window", None) or WINDOW)
        return COMMANDS[args.topic](tap, keyexpr, args)
    finally:
        bus.close()
        session.close()


def list_keys(tap: Tap, keyexpr: str, args) -> int:
    tap.bus.watch_alive(keyexpr, tap.on_alive)
    tap.listen(keyexpr, args.seconds or LIST_SECONDS)
    rows = [(key, h.kind or "(undecodable)", _rate(h), f"{h.count}{h.failed()}")
            for key, h in tap.heard.items()]
    rows += [(key, "(liveliness token)", "", "") for key in tap.alive]
    if not rows:
        return _nothing(keyexpr, args.seconds or LIST_SECONDS)
    rows = [("KEY", "TYPE", "RATE", "SAMPLES"), *sorted(rows)]
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    for row in rows:
        print("  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip())
    return errors.OK


def echo(tap: Tap, keyexpr: str, args) -> int:
    printed = 0

    def show(key: str, msg) -> None:
        nonlocal printed
        if printed == args.count:
            return
        line = msgspec.json.encode({"key": key, "message": msg} if args.with_key else msg)
        try:
            print(line.decode(), flush=True)
        except BrokenPipeError:  # `| head`: the reader has gone
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            tap.done.set()
        printed += 1
        if printed == args.count:
            tap.done.set()

    tap.on_message = show
    tap.listen(keyexpr, args.seconds)
    tap.say_failures()
    return errors.OK if printed else _nothing(keyexpr, args.seconds, "no valid message")


def hz(tap: Tap, keyexpr: str, args) -> int:
    if args.seconds is None:  # a report every second until Ctrl-C
        def report() -> None:
            _report(tap)
            tap.loop.call_at_wall(time.time() + REPORT_PERIOD, report)

        tap.loop.call_at_wall(time.time() + REPORT_PERIOD, report)
    tap.listen(keyexpr, args.seconds)
    if args.seconds is not None:
        _report(tap)
    return errors.OK if tap.heard else _nothing(keyexpr, args.seconds)


COMMANDS = {"list": list_keys, "echo": echo, "hz": hz}


@dataclass
class Heard:
    """What arrived on one key: wall times of arrival (the newest), counts, its kind."""

    arrivals: deque
    kind: str = ""  # the type tag of its last valid message ("vehicle_state/1")
    count: int = 0
    errors: int = 0  # samples that were not a valid message

    def failed(self) -> str:
        return f" ({self.errors} undecodable)" if self.errors else ""


@dataclass
class Tap:
    """A subscriber on the mission's keys; its handlers run on `loop`, which the main
    thread runs until `done` (the window's end, --count, or Ctrl-C)."""

    bus: ZenohBus
    loop: EventLoop
    done: threading.Event
    window: int = WINDOW
    heard: dict[str, Heard] = field(default_factory=dict)
    alive: set[str] = field(default_factory=set)
    on_message: Callable[[str, Any], None] | None = None  # (key, message) of each valid one

    def listen(self, keyexpr: str, seconds: float | None) -> None:
        self.bus.subscribe_raw(keyexpr, self.on_sample)
        if seconds is not None:
            self.loop.call_at_wall(time.time() + seconds, self.done.set)
        self.loop.run(self.done)

    def on_sample(self, key: str, data: bytes, wall: float) -> None:
        h = self.heard.get(key)
        if h is None:
            h = self.heard[key] = Heard(deque(maxlen=self.window + 1))
        h.count += 1
        h.arrivals.append(wall)
        msg = self.bus.codec.decode(data, where=key)
        if msg is None:
            h.errors += 1
            return
        h.kind = msg.__struct_config__.tag
        if self.on_message is not None:
            self.on_message(key, msg)

    def on_alive(self, key: str, alive: bool) -> None:
        (self.alive.add if alive else self.alive.discard)(key)

    def say_failures(self) -> None:
        bad = {k: h.errors for k, h in self.heard.items() if h.errors}
        if bad:
            print(f"smc topic: {sum(bad.values())} undecodable sample(s) skipped: "
                  + ", ".join(f"{k} {n}" for k, n in sorted(bad.items())), file=sys.stderr)


def period_stats(arrivals) -> tuple[float, float, float, float, int] | None:
    """(mean rate [Hz], min, max and std dev of the periods [s], periods), as ros2 topic hz
    gives them; None with fewer than two arrivals."""
    t = list(arrivals)
    periods = [b - a for a, b in zip(t, t[1:], strict=False)]
    if not periods:
        return None
    mean = statistics.fmean(periods)
    rate = 1.0 / mean if mean > 0 else math.inf
    return rate, min(periods), max(periods), statistics.pstdev(periods), len(periods)


def _report(tap: Tap) -> None:
    for key, h in sorted(tap.heard.items()):
        stats = period_stats(h.arrivals)
        if stats is None:
            print(f"{key}: {h.count} sample(s) so far{h.failed()}", flush=True)
            continue
        rate, lo, hi, std, n = stats
        print(f"{key}: average rate: {rate:.3f} Hz  min: {lo:.4f}s max: {hi:.4f}s "
              f"std dev: {std:.5f}s window: {n}{h.failed()}", flush=True)
    if len(tap.heard) > 1:
        print(flush=True)


def _rate(h: Heard) -> str:
    stats = period_stats(h.arrivals)
    return "once" if stats is None else f"{stats[0]:.1f} Hz"


def _nothing(keyexpr: str, seconds: float | None, what: str = "nothing heard") -> int:
    within = f" within {seconds:g} s" if seconds is not None else ""
    print(f"smc topic: {what} on {keyexpr}{within}", file=sys.stderr)
    return errors.MISSION_FAILED


def _keyexpr(key: str | None, mission: str | None) -> str:
    """The key expression to listen on: KEY whole, or under smc/<mission>/; without KEY
    every key of the mission (or of every mission)."""
    if key is None:
        return f"smc/{mission}/**" if mission else "smc/**"
    if key.startswith("smc/") or key == "smc":
        return key
    if mission is None:
        raise UsageError(f"KEY {key}: expected a whole key (smc/<mission>/...), or "
                         "--mission NAME for a key under it")
    return f"smc/{mission}/{key}"
