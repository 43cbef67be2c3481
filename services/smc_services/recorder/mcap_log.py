"""The mission log's format, in one place: the MCAP writer (`McapSink`), its reader
(`read_log`, `read_mcap`) and the naming of its segments (`log_segments`, `run_segments`,
`next_segment`).

A log is a series of MCAP segments, LOG.mcap, LOG.1.mcap, LOG.2.mcap, ..., each never
written over: a JSON channel per key with the message type's JSON schema (`smc.<Type>`),
liveliness events on `smc/<m>/alive-events`, the scenario as the `scenario.toml`
attachment and `mission` metadata naming the mission, the segment's number and the
mission run (the announced start's wall time). Each mission run begins a segment, and so
does a recorder restarted during one, or a segment grown past its size limit; the reader
takes the segments of one mission run in order (`read_log`) and keeps every complete
record of a segment cut short by a kill. The writer can bound the whole series on disk:
what would take it past that is dropped, and counted.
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
    """The segments of one mission run in an MCAP log: a JSON channel per key with the
    message type's JSON schema.

    Written through: unchunked, every record handed to the kernel as it is written (the
    file flushed after each), so a SIGKILL loses nothing the recorder has handled; only
    the footer (the summary, an index that readers do without) is missing then. Never over
    an existing log: if `path` exists (an earlier mission, or a recorder restarted during
    this one) it writes the next segment, LOG.1.mcap, LOG.2.mcap, ... (`log_segments`).

    Bounds, in bytes (None: none): past `max_segment` a segment is closed and the next one
    begun; the whole series on disk, earlier segments included, stays within `max_log`
    (each segment's closing summary aside, a few kB): a record that would exceed it is not
    written, and write() returns False so that the caller counts it (`dropped` too).
    """

    def __init__(self, path, scenario: scenarios.Scenario, mission: str, *,
                 run: float | None = None, max_segment: int | None = None,
                 max_log: int | None = None):
        self._log, self._scenario, self._mission = Path(path), scenario, mission
        self.run = run
        self.max_segment, self.max_log = max_segment, max_log
        self.dropped = 0
        self.segments: list[Path] = []  # those this sink wrote, the last one open
        self._enc = msgspec.json.Encoder()
        self._on_disk = sum(p.stat().st_size for p in log_segments(path))  # closed segments
        self._closed = True
        self._open()

    @property
    def path(self) -> Path:
        """The segment being written."""
        return self.segments[-1]

    def write(self, t: float, key: str, msg) -> bool:
        """Record msg at mission time t; False if it was not (closed, or the log full)."""
        return self._add(key, type(msg).__name__, t, self._enc.encode(msg))

    def write_alive(self, t: float, key: str, alive: bool) -> bool:
        return self._add(f"smc/{self._mission}/{ALIVE_TOPIC_SUFFIX}", ALIVE_SCHEMA_NAME, t,
                         self._enc.encode({"key": key, "alive": alive, "t": t}))

    def flush(self) -> None:
        if not self._closed:
            self._w.flush()

    def close(self) -> None:
        if not self._closed:
            self._w.finish()
            self._file.close()
            self._on_disk += self.path.stat().st_size
            self._closed = True

    # -- segments ------------------------------------------------------------------------
    def _open(self) -> None:
        path = next_segment(self._log)
        path.parent.mkdir(parents=True, exist_ok=True)
        # exclusive: never replaces a segment. Buffered, and flushed after every record
        # (mcap wraps an unbuffered file in a BufferedWriter of its own that it never
        # flushes: the footer and the last 8 KiB were lost even at a clean close)
        # 0600: the log holds every position flown and the mission's scenario
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)  # exclusive
        self._file = os.fdopen(fd, "wb")  # noqa: SIM115 (closed in close())
        self.segments.append(path)
        self._w = Writer(self._file, compression=CompressionType.NONE, use_chunking=False)
        self._w.start(profile="", library="smc-search")
        self._schemas = {
            cls.__name__: self._w.register_schema(
                name=SCHEMA_PREFIX + cls.__name__, encoding="jsonschema",
                data=json.dumps(json_schema(cls)).encode())
            for cls in ALL_TYPES}
        self._schemas[ALIVE_SCHEMA_NAME] = self._w.register_schema(
            name=ALIVE_SCHEMA_NAME, encoding="jsonschema", data=json.dumps(ALIVE_SCHEMA).encode())
        self._channels: dict[str, int] = {}
        now = time.time_ns()
        self._w.add_attachment(create_time=now, log_time=now, name="scenario.toml",
                               media_type="application/toml",
                               data=scenarios.dumps(self._scenario))
        self._w.add_metadata("mission", {
            "mission": self._mission, "scenario": self._scenario.name,
            "segment": str(len(log_segments(self._log)) - 1),
            "run": "" if self.run is None else repr(float(self.run))})
        self._w.flush()
        self._file.flush()
        self._header = self._file.tell()  # a segment's opening records; its summary is alike
        self._closed = False

    def _add(self, topic: str, schema: str, t: float, data: bytes) -> bool:
        if self._closed:
            return False
        need = len(data) + len(topic) + RECORD_OVERHEAD
        size = self._file.tell()
        if self.max_segment is not None and size + need > self.max_segment \
                and size > self._header:  # a segment holds one message at least
            if not self._fits(need + 2 * self._header):  # this summary, the next header
                return self._drop()
            self.close()
            self._open()
        if not self._fits(need):
            return self._drop()
        ch = self._channels.get(topic)
        if ch is None:
            ch = self._channels[topic] = self._w.register_channel(
                topic=topic, message_encoding="json", schema_id=self._schemas[schema])
        ns = int(round(t * 1e9))
        self._w.add_message(channel_id=ch, log_time=ns, publish_time=ns, data=data)
        self._file.flush()  # written through: to the kernel now, not at a later flush
        return True

    def _fits(self, more: int) -> bool:
        """Do `more` bytes, and this segment's summary, keep the log within max_log?"""
        return self.max_log is None or \
            self._on_disk + self._file.tell() + self._header + more <= self.max_log

    def _drop(self) -> bool:
        self.dropped += 1
        return False


RECORD_OVERHEAD = 96  # bytes: a message record's fields, and a channel record at its first


# -- reading --------------------------------------------------------------------------------
def read_log(path) -> tuple[scenarios.Scenario, list[tuple[float, str, object]]]:
    """The scenario and every message of one mission run in a log: that run's segments in
    order (`run_segments`), each possibly cut short by a kill. `path` is a segment of the
    run (LOG.mcap, or the LOG.N.mcap a later mission began with) or a folder holding
    mission.mcap (its first run)."""
    p = _named(path)
    named = _read_segment(p)
    messages: list[tuple[float, str, object]] = []
    for seg in run_segments(p):
        messages.extend(named.messages if seg == p else _read_segment(seg).messages)
    return named.scenario(), messages


def run_segments(path) -> list[Path]:
    """The segments of the mission run that segment `path` (or a folder's mission.mcap)
    is of, in order: a recorder restarted during the run, or a segment grown past its
    size, began the next. Segments of other runs of the mission are left out (said in the
    log); of another mission (name or scenario), with a warning."""
    p = _named(path)
    named = _read_segment(p, head_only=True)
    keep, other_runs = [], []
    for seg in log_segments(_series(p)):
        try:
            head = named if seg == p else _read_segment(seg, head_only=True)
        except scenarios.ScenarioError as e:
            log.warning("%s left out: %s", seg, e)
            continue
        if (head.scenario_text, head.mission) != (named.scenario_text, named.mission):
            log.warning("%s left out: a segment of another mission than %s", seg, p)
        elif head.run != named.run:
            other_runs.append(seg.name)
        else:
            keep.append(seg)
    if other_runs:
        log.info("%s: left out %d segment(s) of other runs of the mission: %s", p,
                 len(other_runs), ", ".join(other_runs))
    return keep


def _named(path) -> Path:
    p = Path(path)
    if p.is_dir():
        p = p / "mission.mcap"
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such mission log")
    return p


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
    run: str  # the announced start of its mission run ("" if not known)
    messages: list[tuple[float, str, object]]

    def scenario(self) -> scenarios.Scenario:
        return scenarios.loads(self.scenario_text, source=f"{self.path}:scenario.toml")


def _read_segment(path, head_only: bool = False) -> _Segment:
    """A segment's scenario, mission, run and messages (head_only: no messages, read no
    further than its `mission` metadata, at its start)."""
    from mcap.exceptions import McapError
    from mcap.records import Attachment, Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    decoder = msgspec.json.Decoder(MessageUnion)
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}  # id -> (topic, schema name)
    messages: list[tuple[float, str, object]] = []
    scenario_text = None
    mission, run = None, ""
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
                    mission, run = rec.metadata.get("mission"), rec.metadata.get("run", "")
                    if head_only:
                        break
        except (McapError, EOFError, ValueError, OSError):
            pass  # a log cut short by a kill: keep every complete record before it
    if scenario_text is None:
        raise scenarios.ScenarioError(f"{path}: no scenario.toml attachment in this log")
    return _Segment(Path(path), bytes(scenario_text), mission, run, messages)


# -- the mission log's segments ---------------------------------------------------------------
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


def _series(p: Path) -> Path:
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


def _stem_suffix(p: Path) -> tuple[str, str]:
    return (p.stem, p.suffix) if p.suffix else (p.name, "")
