"""The mission log's format, in one place: the MCAP writer (`McapSink`), its reader
(`read_log`, `read_mcap`) and the naming of its segments (`log_segments`, `next_segment`).

A log is one MCAP file per recorder run: a JSON channel per key with the message type's
JSON schema (`smc.<Type>`), liveliness events on `smc/<m>/alive-events`, the scenario as the
`scenario.toml` attachment and `mission` metadata. A recorder restarted during a mission
writes the next segment, LOG.1.mcap, LOG.2.mcap, ..., never over the last; the reader
takes them in order and keeps every complete record of a segment cut short by a kill.
"""

from __future__ import annotations

import glob
import json
import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path

import msgspec
from mcap.writer import CompressionType, Writer

from smc import scenario as scenarios
from smc.messages import ALL_TYPES, json_schema
from smc.messages import Message as MessageUnion

log = logging.getLogger(__name__)

SCHEMA_PREFIX = "smc."  # schema names: smc.<message type>, smc.AliveEvent
ALIVE_TOPIC_SUFFIX = "alive-events"  # liveliness events on smc/<mission>/alive-events
ALIVE_SCHEMA_NAME = SCHEMA_PREFIX + "AliveEvent"
ALIVE_SCHEMA = {"type": "object", "title": "AliveEvent",
                "properties": {"key": {"type": "string"}, "alive": {"type": "boolean"},
                               "t": {"type": "number"}}}


class McapSink:
    """An MCAP log: a JSON channel per key with the message type's JSON schema.

    Written through: unchunked, every record handed to the kernel as it is written (the
    file flushed after each), so a SIGKILL loses nothing the recorder has handled; only
    the footer (the summary, an index that readers do without) is missing then. Never over
    an existing log: if `path` exists (a recorder restarted during the mission) it writes
    the next segment, LOG.1.mcap, LOG.2.mcap, ... (`log_segments` lists them).
    """

    def __init__(self, path, scenario: scenarios.Scenario, mission: str):
        self.path = next_segment(path)
        self.segment = len(log_segments(path))  # 0 for LOG.mcap itself
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # exclusive: never replaces a segment. Buffered, and flushed after every record
        # (mcap wraps an unbuffered file in a BufferedWriter of its own that it never
        # flushes: the footer and the last 8 KiB were lost even at a clean close)
        # 0600: the log holds every position flown and the mission's scenario
        fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)  # exclusive
        self._file = os.fdopen(fd, "wb")  # noqa: SIM115 (closed in close())
        self._w = Writer(self._file, compression=CompressionType.NONE, use_chunking=False)
        self._w.start(profile="", library="smc-search")
        self._enc = msgspec.json.Encoder()
        self._schemas = {
            cls.__name__: self._w.register_schema(
                name=SCHEMA_PREFIX + cls.__name__, encoding="jsonschema",
                data=json.dumps(json_schema(cls)).encode())
            for cls in ALL_TYPES}
        self._alive_schema = self._w.register_schema(
            name=ALIVE_SCHEMA_NAME, encoding="jsonschema", data=json.dumps(ALIVE_SCHEMA).encode())
        self._channels: dict[str, int] = {}
        self._mission = mission
        now = time.time_ns()
        self._w.add_attachment(create_time=now, log_time=now, name="scenario.toml",
                               media_type="application/toml", data=scenarios.dumps(scenario))
        self._w.add_metadata("mission", {"mission": mission, "scenario": scenario.name,
                                         "segment": str(self.segment)})
        self._w.flush()
        self._closed = False

    def _channel(self, key: str, schema_id: int) -> int:
        ch = self._channels.get(key)
        if ch is None:
            ch = self._channels[key] = self._w.register_channel(
                topic=key, message_encoding="json", schema_id=schema_id)
        return ch

    def write(self, t: float, key: str, msg) -> None:
        if self._closed:
            return
        ch = self._channel(key, self._schemas[type(msg).__name__])
        ns = int(round(t * 1e9))
        self._w.add_message(channel_id=ch, log_time=ns, publish_time=ns,
                            data=self._enc.encode(msg))
        self._file.flush()  # written through: to the kernel now, not at a later flush

    def write_alive(self, t: float, key: str, alive: bool) -> None:
        if self._closed:
            return
        ch = self._channel(f"smc/{self._mission}/{ALIVE_TOPIC_SUFFIX}", self._alive_schema)
        ns = int(round(t * 1e9))
        self._w.add_message(channel_id=ch, log_time=ns, publish_time=ns,
                            data=self._enc.encode({"key": key, "alive": alive, "t": t}))
        self._file.flush()

    def flush(self) -> None:
        if not self._closed:
            self._w.flush()

    def close(self) -> None:
        if not self._closed:
            self._w.finish()
            self._file.close()
            self._closed = True


# -- reading --------------------------------------------------------------------------------
def read_log(path) -> tuple[scenarios.Scenario, list[tuple[float, str, object]]]:
    """The scenario and every message of a mission's log: all its segments in order
    (LOG.mcap, LOG.1.mcap, ...: a recorder restarted during the mission writes a new one),
    each possibly cut short by a kill. `path` is LOG.mcap or a folder holding
    mission.mcap. A segment of another mission (another name or scenario) is left out,
    with a warning."""
    p = Path(path)
    if p.is_dir():
        p = p / "mission.mcap"
    segments = log_segments(p)
    if not segments:
        raise FileNotFoundError(f"{p}: no such mission log")
    first = _read_segment(segments[0])
    messages = list(first.messages)
    for seg in segments[1:]:
        try:
            more = _read_segment(seg)
        except scenarios.ScenarioError as e:
            log.warning("%s left out: %s", seg, e)
            continue
        if (more.scenario_text, more.mission) != (first.scenario_text, first.mission):
            log.warning("%s left out: a segment of another mission than %s", seg,
                        segments[0])
            continue
        messages.extend(more.messages)
    return first.scenario(), messages


def read_mcap(path) -> tuple[scenarios.Scenario, list[tuple[float, str, object]]]:
    """The scenario and every message of one MCAP file (one segment), also of one cut
    short by a kill.

    One streaming pass over the records (chunks are opened as they come), so everything
    before a truncation is kept.
    """
    seg = _read_segment(path)
    return seg.scenario(), seg.messages


@dataclass
class _Segment:
    path: Path
    scenario_text: bytes
    mission: str | None
    messages: list[tuple[float, str, object]]

    def scenario(self) -> scenarios.Scenario:
        return scenarios.loads(self.scenario_text, source=f"{self.path}:scenario.toml")


def _read_segment(path) -> _Segment:
    from mcap.exceptions import McapError
    from mcap.records import Attachment, Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    decoder = msgspec.json.Decoder(MessageUnion)
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}  # id -> (topic, schema name)
    messages: list[tuple[float, str, object]] = []
    scenario_text = None
    mission = None
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, Message):
                    topic, schema = channels.get(rec.channel_id, ("", ""))
                    if not schema.startswith(SCHEMA_PREFIX) or schema == ALIVE_SCHEMA_NAME:
                        continue
                    try:
                        messages.append((rec.log_time / 1e9, topic, decoder.decode(rec.data)))
                    except (msgspec.ValidationError, msgspec.DecodeError):
                        continue
                elif isinstance(rec, Channel):
                    channels[rec.id] = (rec.topic, schemas.get(rec.schema_id, ""))
                elif isinstance(rec, Schema):
                    schemas[rec.id] = rec.name
                elif isinstance(rec, Attachment) and rec.name == "scenario.toml":
                    scenario_text = rec.data
                elif isinstance(rec, Metadata) and rec.name == "mission":
                    mission = rec.metadata.get("mission")
        except (McapError, EOFError, ValueError, OSError):
            pass  # a log cut short by a kill: keep every complete record before it
    if scenario_text is None:
        raise scenarios.ScenarioError(f"{path}: no scenario.toml attachment in this log")
    return _Segment(Path(path), bytes(scenario_text), mission, messages)


# -- the mission log's segments ---------------------------------------------------------------
def log_segments(path) -> list[Path]:
    """The segments of a mission log, in order: LOG.mcap, then LOG.1.mcap, LOG.2.mcap, ...
    (a recorder restarted during a mission writes a new segment, never over the last)."""
    p = Path(path)
    stem, suffix = _stem_suffix(p)
    numbered = []
    for q in p.parent.glob(f"{glob.escape(stem)}.*{glob.escape(suffix)}"):
        middle = q.name[len(stem) + 1:len(q.name) - len(suffix)]
        if middle.isdigit():
            numbered.append((int(middle), q))
    return ([p] if p.is_file() else []) + [q for _, q in sorted(numbered)]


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


def _stem_suffix(p: Path) -> tuple[str, str]:
    return (p.stem, p.suffix) if p.suffix else (p.name, "")
