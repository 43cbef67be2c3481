"""What a mission log says beyond MCAP itself: the names of its schemas and channels, the
JSON schema of each channel, its clock (`LogClock`: mission time <-> log_time) and the
naming of its segments (`log_segments`, `next_segment`, `series`)."""

from __future__ import annotations

import glob
import json
from dataclasses import dataclass
from pathlib import Path

from smc.messages import json_schema

SCHEMA_PREFIX = "smc."  # schema names: smc.<message type>, smc.AliveEvent
ALIVE_TOPIC_SUFFIX = "alive-events"  # liveliness events on smc/<mission>/alive-events
ALIVE_SCHEMA_NAME = SCHEMA_PREFIX + "AliveEvent"
ALIVE_SCHEMA = {
    "title": "AliveEvent",
    "description": "A service's liveliness token appeared or went (a join or a leave), as "
                   "the recorder heard it.",
    "type": "object",
    "properties": {
        "key": {"type": "string", "unit": "-",
                "description": "the liveliness key: smc/<mission>/alive/<role>/<id>"},
        "alive": {"type": "boolean", "unit": "-",
                  "description": "true: the token appeared (joined); false: it went"},
        "t": {"type": "number", "unit": "s",
              "description": "mission time at which the recorder heard it"}},
    "required": ["key", "alive", "t"]}
TAG_FIELD = {"description": "the message's type and version (the tag of the wire encoding)",
             "unit": "-"}
CLOCK_METADATA = "clock"  # the metadata record of a segment's LogClock


def channel_schema(kind: type) -> bytes:
    """The JSON schema of a channel of `kind` (smc.messages.json_schema), its message at the
    root (title, description) rather than behind a $ref, so that every viewer reads it."""
    schema = json_schema(kind)
    defs = dict(schema.get("$defs", {}))
    name = schema.get("$ref", "").rpartition("/")[2]
    if name in defs and f'"#/$defs/{name}"' not in json.dumps(
            {k: v for k, v in defs.items() if k != name}):
        root = defs.pop(name)
        schema = {**root, "$defs": defs} if defs else dict(root)
    schema.setdefault("title", kind.__name__)
    schema.setdefault("description", (kind.__doc__ or kind.__name__).strip().split("\n\n")[0])
    for d in (schema, *schema.get("$defs", {}).values()):
        tag = d.get("properties", {}).get("type")
        if tag is not None and "description" not in tag:
            tag.update(TAG_FIELD)
    return json.dumps(schema).encode()


@dataclass(frozen=True)
class LogClock:
    """A segment's log_time and publish_time are wall clock, POSIX nanoseconds: mission time
    t was wall_start + t / speed (the announced MissionStart). Kept as the segment's `clock`
    metadata, so the reader turns them back into mission time; a log without it (written
    before) has mission seconds there: LogClock(0, 1.0)."""

    wall_start_ns: int
    speed: float = 1.0

    @classmethod
    def of(cls, wall_start: float, speed: float = 1.0) -> LogClock:
        return cls(int(round(wall_start * 1e9)), float(speed))

    def log_time(self, t: float) -> int:
        return max(0, self.wall_start_ns + int(round(t * 1e9 / self.speed)))

    def mission_time(self, log_time: int) -> float:
        """Mission seconds, to the nanosecond (to `speed` ns at a speed above 1)."""
        return round((log_time - self.wall_start_ns) * self.speed) / 1e9

    def metadata(self) -> dict[str, str]:
        return {"wall_start_ns": str(self.wall_start_ns), "speed": repr(self.speed),
                "log_time": "POSIX ns = wall_start_ns + mission time (s) * 1e9 / speed"}

    @classmethod
    def from_metadata(cls, m: dict[str, str]) -> LogClock:
        """ValueError if `m` is no clock."""
        try:
            clock = cls(int(m["wall_start_ns"]), float(m["speed"]))
        except (KeyError, ValueError):
            raise ValueError(f"not a clock: {m}") from None
        if not 0 < clock.speed < float("inf"):
            raise ValueError(f"not a clock's speed: {clock.speed}")
        return clock


OLD_CLOCK = LogClock(0, 1.0)  # logs written before: log_time was mission time


# -- the segments of a log ----------------------------------------------------------------------
def log_segments(path) -> list[Path]:
    """The segments of a log, in order: LOG.mcap, then LOG.1.mcap, LOG.2.mcap, ... (each
    mission run, recorder restart or full segment begins a new one, never over the last)."""
    p = Path(path)
    stem, suffix = _stem_suffix(p)
    numbered = []
    for q in p.parent.glob(f"{glob.escape(stem)}.*{glob.escape(suffix)}"):
        middle = q.name[len(stem) + 1:len(q.name) - len(suffix)]
        if middle.isdigit():
            numbered.append((int(middle), q))
    return ([p] if p.is_file() else []) + [q for _, q in sorted(numbered)]


def series(p: Path) -> Path:
    """The log a segment belongs to: LOG.mcap for LOG.3.mcap (if that is one of its)."""
    stem, suffix = _stem_suffix(p)
    head, _, number = stem.rpartition(".")
    if head and number.isdigit():
        base = p.with_name(head + suffix)
        if p in log_segments(base):
            return base
    return p


def next_segment(path) -> Path:
    """Where a recorder asked to write `path` writes: `path` if no segment of it exists,
    else the segment after the last one."""
    p = Path(path)
    segments = log_segments(p)
    if not segments:
        return p
    stem, suffix = _stem_suffix(p)
    last = segments[-1].name[len(stem) + 1:len(segments[-1].name) - len(suffix)]
    return p.with_name(f"{stem}.{int(last) + 1 if last.isdigit() else 1}{suffix}")


def rewrite_of(segment: Path) -> Path:
    """Where a closing segment's chunked copy is written before it replaces the segment:
    LOG.rewrite.mcap, LOG.3.rewrite.mcap (never a segment's name: not a number)."""
    stem, suffix = _stem_suffix(segment)
    return segment.with_name(f"{stem}.rewrite{suffix}")


def _stem_suffix(p: Path) -> tuple[str, str]:
    return (p.stem, p.suffix) if p.suffix else (p.name, "")
