"""The message reference, docs/messages.md, made from the messages' own metadata (the
description, unit and frame on every field, smc.messages), the mission's keys
(smc.runtime.bus.Keys) and the periodic keys' nominal rates (smc.runtime.rate_limits):

    python -m smc.app.message_docs > docs/messages.md

tests/test_message_docs.py checks that the committed file is what this makes.
"""

from __future__ import annotations

import inspect
import re
from collections.abc import Callable
from dataclasses import dataclass

import msgspec
from msgspec import inspect as mi

from smc import messages as m
from smc.app.lifecycle import RESEND
from smc.runtime.bus import Keys
from smc.runtime.rate_limits import nominal_rates
from smc.scenario import Scenario

M, ID, ROLE = "<m>", "<id>", "<role>"  # placeholders of the key expressions


@dataclass(frozen=True)
class Topic:
    """One key expression of a mission: what is said on it, by whom, how often."""

    key: Callable[[Keys, object, object], str]  # (keys, vehicle id, role) -> the key
    kind: type | None  # None: a liveliness token, no payload
    publisher: str
    when: str = ""  # how often, said in words (the periodic keys' rates come from the code)


def topics(sc: Scenario) -> list[Topic]:
    from smc_services.fusion import REPEAT_PERIOD

    s = sc.sensor
    return [
        Topic(lambda k, i, r: k.state(i), m.VehicleState,
              "vehicle-sim `<id>` (autopilot-bridge `<id>` when an autopilot flies it)"),
        Topic(lambda k, i, r: k.truth(i), m.TruePose, "vehicle-sim `<id>` (simulation only)"),
        Topic(lambda k, i, r: k.command(i), m.TrajectoryCommand, "coordinator"),
        Topic(lambda k, i, r: k.autopilot(i), m.AutopilotReport, "autopilot-bridge `<id>`",
              "1 Hz and on each MAVLink ACK"),
        Topic(lambda k, i, r: k.look(i), m.Look, "atr-sensor `<id>`",
              f"{s.look_rate:g} Hz (`[sensor] look_rate`), each look sent again with the "
              f"next {s.repeats} (`[sensor] repeats`)"),
        Topic(lambda k, i, r: k.targets(), m.TargetBeliefs, "fusion",
              f"event-driven: at start and whenever they change; the last again after "
              f"{REPEAT_PERIOD:g} s unchanged"),
        Topic(lambda k, i, r: k.status(), m.MissionStatus, "coordinator"),
        Topic(lambda k, i, r: k.health(r, i), m.Health, "every service",
              "at most: only when its counts change"),
        Topic(lambda k, i, r: k.start(), m.MissionStart, "the station (`smc run`, "
              "`smc start`)", "event-driven: once, at the start; and the answer to a query "
              "(get) on the key, until the mission stops: how a late joiner learns it"),
        Topic(lambda k, i, r: k.stop(), m.MissionStop, "the station (`smc stop`)",
              f"event-driven: every {RESEND:g} s until every service has ended the mission"),
        Topic(lambda k, i, r: k.alive(r, i), None, "every service",
              "a liveliness token (no payload), held while its process runs"),
    ]


# Which scenario field each periodic key's rate follows (rate_limits.nominal_rates).
RATE_FIELDS = {m.VehicleState: "`[vehicle_sim] state_rate`",
               m.TruePose: "`[vehicle_sim] state_rate`",
               m.TrajectoryCommand: "1 / `[mission] replan_period`",
               m.MissionStatus: "1 / `[mission] replan_period`"}


def render() -> str:
    """The whole of docs/messages.md."""
    sc = Scenario(name="defaults")
    rates = nominal_rates(sc, Keys("m"), 1)
    rows = []
    for tp in topics(sc):
        hz = rates.get(tp.key(Keys("m"), 0, "coordinator"))
        rate = "; ".join(x for x in (f"{hz:g} Hz" if hz else "", RATE_FIELDS.get(tp.kind, ""),
                                     tp.when) if x)
        payload = _link(tp.kind) if tp.kind else "(liveliness token)"
        rows.append(f"| `{tp.key(Keys(M), ID, ROLE)}` | {payload} | {tp.publisher} | {rate} |")
    infos = mi.multi_type_info(m.ALL_TYPES)
    return HEADER + "\n".join(rows) + "\n" + EXAMPLE + "\n## Messages\n" + "".join(
        _message(info) for info in _with_nested(infos))


def _with_nested(infos) -> list[mi.StructType]:
    """Each message kind, followed by the structs only it contains (Detection after Look)."""
    out, seen = [], set()

    def visit(t) -> None:
        if isinstance(t, mi.StructType):
            if t.cls in seen:
                return
            seen.add(t.cls)
            out.append(t)
            for f in t.fields:
                visit(f.type)
        for attr in ("type", "item_type", "value_type"):
            if hasattr(t, attr) and not isinstance(t, mi.StructType):
                visit(getattr(t, attr))
        for sub in getattr(t, "types", ()) + getattr(t, "item_types", ()):
            visit(sub)

    for info in infos:
        visit(info)
    return out


def _message(info: mi.StructType) -> str:
    doc = " ".join(inspect.cleandoc(info.cls.__doc__ or "").split())
    lines = [f"\n### {info.cls.__name__}\n", f"`\"type\": \"{info.tag}\"`. {doc}\n",
             "| field | type | unit | frame | default | meaning |", "|---|---|---|---|---|---|"]
    for f in info.fields:
        extra = f.type.extra_json_schema if isinstance(f.type, mi.Metadata) else {}
        default = "" if f.required else msgspec.json.encode(
            f.default if f.default is not msgspec.NODEFAULT else f.default_factory()).decode()
        lines.append(f"| `{f.name}` | {_type(f.type)} | {extra.get('unit', '')} | "
                     f"{extra.get('frame', '')} | {default and f'`{default}`'} | "
                     f"{_cell(extra.get('description', ''))} |")
    return "\n".join(lines) + "\n"


def _type(t) -> str:
    """A field's type as msgpack carries it, with the bounds the decoder checks."""
    if isinstance(t, mi.Metadata):
        return _type(t.type)
    if isinstance(t, mi.FloatType | mi.IntType):
        name = "float" if isinstance(t, mi.FloatType) else "int"
        lo = ("[", t.ge) if t.ge is not None else ("(", t.gt) if t.gt is not None else None
        hi = ("]", t.le) if t.le is not None else (")", t.lt) if t.lt is not None else None
        if lo and hi:
            return f"{name} in {lo[0]}{_num(lo[1])}, {_num(hi[1])}{hi[0]}"
        if lo:
            return f"{name} {'>=' if lo[0] == '[' else '>'} {_num(lo[1])}"
        return name
    if isinstance(t, mi.StrType):
        return "str" + (f" (at most {t.max_length} chars)" if t.max_length else "")
    if isinstance(t, mi.BoolType):
        return "bool"
    if isinstance(t, mi.NoneType):
        return "nil"
    if isinstance(t, mi.LiteralType):
        return "one of " + ", ".join(f'`"{v}"`' for v in t.values)
    if isinstance(t, mi.ListType):
        return f"list of {_type(t.item_type)}{_sizes(t, 'items')}"
    if isinstance(t, mi.TupleType):
        kinds = {_type(x) for x in t.item_types}
        return f"{len(t.item_types)} x {kinds.pop()}" if len(kinds) == 1 else \
            "[" + ", ".join(_type(x) for x in t.item_types) + "]"
    if isinstance(t, mi.DictType):
        return f"map of {_type(t.key_type)} to {_type(t.value_type)}{_sizes(t, 'entries')}"
    if isinstance(t, mi.UnionType):
        return " or ".join(_type(x) for x in t.types)
    if isinstance(t, mi.StructType):
        return _link(t.cls)
    raise TypeError(f"no rendering for {t!r}")


def _sizes(t, what: str) -> str:
    lo, hi = t.min_length, t.max_length
    if lo and hi:
        return f", {lo} to {_num(hi)} {what}"
    return f", at most {_num(hi)} {what}" if hi else ""


def _num(v) -> str:
    """1e9 rather than 1000000000.0; small numbers as they are."""
    text = f"{v:g}"
    return re.sub(r"e\+0*", "e", text)


def _link(cls) -> str:
    return f"[{cls.__name__}](#{cls.__name__.lower()})"


def _cell(text: str) -> str:
    """Plain text in a table cell: no column break, no HTML tag (`<m>`)."""
    return text.replace("|", "\\|").replace("<", "&lt;")


HEADER = """\
# Message reference

<!-- Made by `python -m smc.app.message_docs > docs/messages.md` from the metadata on the
fields of shared/smc/messages.py: edit there, then make this again
(tests/test_message_docs.py checks that they agree). -->

What the services of a mission say to each other over [Eclipse Zenoh](https://zenoh.io),
enough to read it from any Zenoh client without this project. `smc topic list`, `smc topic
echo KEY` and `smc topic hz KEY` show it live; the recorder writes it to `mission.mcap`
(JSON channels whose JSON schemas carry the same descriptions and units).

## Wire encoding

- Each sample's payload is one **MessagePack** map; the sample's encoding is
  `application/x-msgpack`. Its `"type"` entry names the kind and its schema version
  (`"vehicle_state/1"`), the other entries are the fields below, by name. A field with a
  default may be left out; a field not listed, a kind or version the receiver does not
  know, a NaN or infinity, or a value out of its bounds makes the whole message invalid:
  services count and drop it (msgspec tagged structs, validated in C on decoding).
- Maps keyed by a vehicle id (`MissionStatus.autopilots`) have **integer keys**.
- Nested structs (a `Look`'s detections, the tracks of `TargetBeliefs`) are maps with a
  `"type"` of their own.
- **Liveliness tokens** `smc/<m>/alive/<role>/<id>` carry no payload: a token is present
  while its process runs (Zenoh's liveliness, 2 s lease) and vanishes when it ends or dies.
- **Units.** Lengths are in the scenario's `[region] units`, feet or metres ("ft or m"
  below), and so are speeds and covariances. Angles are in radians, headings
  counter-clockwise from +x. Times are mission seconds: a mission's time 0 is its
  `MissionStart.wall_start` (POSIX seconds) and it runs `MissionStart.speed` mission
  seconds per wall second. A unit of "-" marks an id, a name, a flag or a choice; "1" a
  count or a ratio.
- **Frames.** "mission": the scenario's frame, x and y in the region's coordinates, z up;
  where it lies on the earth is the scenario's `[region] origin` and `rotation`
  (`smc/frames.py` turns it into ENU, NED and geodetic coordinates).

## Keys

`<m>` is the mission's name (`smc run --mission`, by default `<scenario>-<POSIX time>`;
`smc start --mission`), `<id>` a vehicle's id (0 .. N-1) or 0 for a service of the whole
mission, `<role>` a service's role (`vehicle-sim`, `coordinator`, ...: the `role` of its
Health). Rates are nominal, in Hz of mission time, for the scenario's defaults: a mission
flown at `--speed X` publishes X times as many per wall second.

| key expression | message | published by | rate |
|---|---|---|---|
"""

EXAMPLE = '''
## Reading it from any Zenoh client

With only `pip install eclipse-zenoh msgpack` (the endpoint is the mission's router: `smc
run` writes its client config to `OUT/zenoh-client.json5`, whose `connect` names it):

```python
import time

import msgpack
import zenoh

ENDPOINT, MISSION = "tcp/127.0.0.1:7447", "demo"


def on_sample(sample):
    msg = msgpack.unpackb(sample.payload.to_bytes(), strict_map_key=False)
    print(sample.key_expr, msg["type"], msg.get("t"))


config = zenoh.Config.from_json5(f'{{mode: "client", connect: {{endpoints: ["{ENDPOINT}"]}}}}')
with zenoh.open(config) as session:
    session.declare_subscriber(f"smc/{MISSION}/**", on_sample)
    time.sleep(10)
```
'''

if __name__ == "__main__":
    print(render(), end="")
