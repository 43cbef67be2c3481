"""The mission log's format, its public face: the MCAP writer (`McapSink`), its reader
(`read_log`, `read_mcap`, log_reader) and the naming of its segments (`log_segments`,
`run_segments`, `next_segment`, log_format).

A log is a series of MCAP segments, LOG.mcap, LOG.1.mcap, LOG.2.mcap, ..., each never
written over: a JSON channel per key with the message type's JSON schema (`smc.<Type>`),
liveliness events on `smc/<m>/alive-events`, the scenario as the `scenario.toml`
attachment, `mission` metadata naming the mission, the segment's number and the mission
run (the announced start's wall time), and `clock` metadata: log and publish times are
wall clock (POSIX ns), which it turns back into mission time (log_format.LogClock).
Beside them, channels of any other encoding (`write_encoded`: Foxglove's well-known
schemas), which the reader leaves. Each mission run begins a segment, and so does a
recorder restarted during one, or a segment grown past its size limit; the reader takes
the segments of one mission run in order (`read_log`) and keeps every complete record of
a segment cut short by a kill. The writer can bound the whole series on disk: what would
take it past that is dropped, and counted.
"""

from __future__ import annotations

import logging
import os
import struct
import time
from pathlib import Path

import msgspec
from mcap.opcode import Opcode
from mcap.writer import CompressionType, Writer

from smc import scenario as scenarios
from smc.messages import ALL_TYPES
from smc_services.recorder import chunked
from smc_services.recorder.log_format import (
    ALIVE_SCHEMA,
    ALIVE_SCHEMA_NAME,
    ALIVE_TOPIC_SUFFIX,
    CLOCK_METADATA,
    SCHEMA_PREFIX,
    LogClock,
    channel_schema,
    log_segments,
    next_segment,
    rewrite_of,
)
from smc_services.recorder.log_reader import read_log, read_mcap, run_segments

__all__ = ["McapSink", "log_segments", "next_segment", "read_log", "read_mcap",
           "run_segments"]

log = logging.getLogger(__name__)

JSON_SCHEMA = "jsonschema"  # the schema encoding of the smc channels (messages: "json")
RECORD_OVERHEAD = 96  # bytes: a message record's fields, and a channel record at its first
# A Message record (MCAP spec): opcode, content length, channel id, sequence, log time and
# publish time, then the data; written as one pack, not through mcap's Writer (a third of
# what recording a message cost it)
_MESSAGE = struct.Struct("<BQHIQQ")
_MESSAGE_FIELDS = _MESSAGE.size - 9  # the content's fields before the data


class McapSink:
    """The segments of one mission run in an MCAP log: a JSON channel per key with the
    message type's JSON schema, sequence numbers from 1 per channel, log times in wall
    clock of the mission's start (`run`, wall s) and `speed`.

    Written through while it records: a journal, unchunked, every record handed to the
    kernel as it is written (the file flushed after each), so a SIGKILL loses nothing the
    recorder has handled; only the footer (the summary, an index that readers do without)
    is missing then. The journal's summary has no statistics (its messages are written as
    records of their own, not through mcap's Writer, for speed). At a clean close (and at
    each segment's end) the journal is rewritten chunked, compressed and indexed
    (chunked.compact, statistics included) beside it, and that replaces it: smaller, and
    what a viewer seeks in. Never over an existing log: if `path` exists (an
    earlier mission, or a recorder restarted during this one) it writes the next segment,
    LOG.1.mcap, LOG.2.mcap, ... (`log_segments`).

    Bounds, in bytes (None: none): past `max_segment` a segment is closed and the next one
    begun; the whole series on disk, earlier segments included, stays within `max_log`
    (each segment's closing summary aside, a few kB; while a segment is rewritten, its
    chunked copy beside it, a fraction of it): a record that would exceed it is not
    written, and write() returns False so that the caller counts it (`dropped` too).
    """

    def __init__(self, path, scenario: scenarios.Scenario, mission: str, *,
                 run: float | None = None, speed: float = 1.0, max_segment: int | None = None,
                 max_log: int | None = None):
        self._log, self._scenario, self._mission = Path(path), scenario, mission
        self.run = run
        # a mission never started has no announced start: its messages at the sink's
        self.clock = LogClock.of(time.time() if run is None else run, speed)
        self.max_segment, self.max_log = max_segment, max_log
        self.dropped = 0
        self.segments: list[Path] = []  # those this sink wrote, the last one open
        self._enc = msgspec.json.Encoder()
        for seg in log_segments(path):  # a chunked copy that a kill left half written
            rewrite_of(seg).unlink(missing_ok=True)
        self._on_disk = sum(p.stat().st_size for p in log_segments(path))  # closed segments
        self._closed = True
        self._open()

    @property
    def path(self) -> Path:
        """The segment being written."""
        return self.segments[-1]

    def write(self, t: float, key: str, msg) -> bool:
        """Record msg at mission time t; False if it was not (closed, or the log full)."""
        schema = (SCHEMA_PREFIX + type(msg).__name__, JSON_SCHEMA, b"")
        return self._add(key, schema, "json", t, self._enc.encode(msg))

    def write_alive(self, t: float, key: str, alive: bool) -> bool:
        return self._add(f"smc/{self._mission}/{ALIVE_TOPIC_SUFFIX}",
                         (ALIVE_SCHEMA_NAME, JSON_SCHEMA, b""), "json", t,
                         self._enc.encode({"key": key, "alive": alive, "t": t}))

    def write_encoded(self, topic: str, schema_name: str, schema_encoding: str,
                      schema_data: bytes, message_encoding: str, t: float,
                      data: bytes) -> bool:
        """Record `data`, already encoded, on `topic` at mission time t: a channel of any
        schema (e.g. Foxglove's well-known ones: schema and message encoding "protobuf",
        the schema a FileDescriptorSet), registered at its first message in each segment,
        within the same bounds as write(). False if it was not (closed, or the log full).
        The reader leaves such channels (their schemas are not smc.*)."""
        return self._add(topic, (schema_name, schema_encoding, bytes(schema_data)),
                         message_encoding, t, bytes(data))

    def flush(self) -> None:
        if not self._closed:
            self._w.flush()

    def close(self) -> None:
        if not self._closed:
            self._w.finish()
            self._file.close()
            self._closed = True
            self._on_disk += self._chunk(self.path)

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
        # no statistics in the journal's summary (its messages do not pass through the
        # Writer); the chunked copy that replaces it has them
        self._w = Writer(self._file, compression=CompressionType.NONE, use_chunking=False,
                         use_statistics=False)
        self._w.start(profile="", library="smc-search")
        self._schemas: dict[tuple[str, str], int] = {}  # (name, encoding) -> id
        for cls in ALL_TYPES:
            self._register((SCHEMA_PREFIX + cls.__name__, JSON_SCHEMA, channel_schema(cls)))
        self._register((ALIVE_SCHEMA_NAME, JSON_SCHEMA, msgspec.json.encode(ALIVE_SCHEMA)))
        self._channels: dict[tuple[str, int], int] = {}  # (topic, schema id) -> id
        self._sequence: dict[int, int] = {}  # channel id -> its last message's
        now = time.time_ns()
        self._w.add_attachment(create_time=now, log_time=now, name="scenario.toml",
                               media_type="application/toml",
                               data=scenarios.dumps(self._scenario))
        self._w.add_metadata("mission", {
            "mission": self._mission, "scenario": self._scenario.name,
            "segment": str(len(log_segments(self._log)) - 1),
            "run": "" if self.run is None else repr(float(self.run))})
        self._w.add_metadata(CLOCK_METADATA, self.clock.metadata())
        self._w.flush()
        self._file.flush()
        self._header = self._size = self._file.tell()  # its opening records; its summary
        # is alike. _size: the bytes written so far (tracked: tell() is a system call)
        self._closed = False

    def _register(self, schema: tuple[str, str, bytes]) -> int:
        name, encoding, data = schema
        sid = self._schemas[name, encoding] = self._w.register_schema(
            name=name, encoding=encoding, data=data)
        return sid

    def _add(self, topic: str, schema: tuple[str, str, bytes], encoding: str, t: float,
             data: bytes) -> bool:
        if self._closed:
            return False
        size, need = self._size, self._need(topic, schema, data)
        if self.max_segment is not None and size + need > self.max_segment \
                and size > self._header:  # a segment holds one message at least
            if not self._fits(need + 2 * self._header):  # this summary, the next header
                return self._drop()
            self.close()
            self._open()
            need = self._need(topic, schema, data)
        if not self._fits(need):
            return self._drop()
        sid = self._schemas.get(schema[:2]) or self._register(schema)
        ch = self._channels.get((topic, sid))
        if ch is None:
            ch = self._channels[topic, sid] = self._w.register_channel(
                topic=topic, message_encoding=encoding, schema_id=sid)
            self._w.flush()  # the channel's record (and a new schema's) before its messages
            self._size = self._file.tell()
        seq = self._sequence[ch] = self._sequence.get(ch, 0) + 1
        ns = self.clock.log_time(t)
        record = _MESSAGE.pack(int(Opcode.MESSAGE), _MESSAGE_FIELDS + len(data), ch, seq, ns,
                               ns) + data
        self._file.write(record)
        self._size += len(record)
        self._file.flush()  # written through: to the kernel now, not at a later flush
        return True

    def _need(self, topic: str, schema: tuple[str, str, bytes], data: bytes) -> int:
        """Bytes a message takes in this segment: its record, its channel's at its first,
        and a schema not yet in this segment (its record, and again in the summary)."""
        need = len(data) + len(topic) + RECORD_OVERHEAD
        if schema[:2] not in self._schemas:
            need += 2 * (len(schema[0]) + len(schema[1]) + len(schema[2]) + RECORD_OVERHEAD)
        return need

    def _fits(self, more: int) -> bool:
        """Do `more` bytes, and this segment's summary, keep the log within max_log?"""
        return self.max_log is None or \
            self._on_disk + self._size + self._header + more <= self.max_log

    def _drop(self) -> bool:
        self.dropped += 1
        return False

    def _chunk(self, journal: Path) -> int:
        """Replace a closed journal by its chunked, indexed copy (written beside it, synced,
        then renamed over it); its size on disk then. The journal stays if the copy cannot
        be written, or were larger and past max_log (a segment of a few messages)."""
        before, copy, t0 = journal.stat().st_size, rewrite_of(journal), time.perf_counter()
        try:
            fd = os.open(copy, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            with os.fdopen(fd, "wb") as out:
                chunked.compact(journal, out)
                out.flush()
                os.fsync(out.fileno())
            after = copy.stat().st_size
            if after > before and not (self.max_log is None
                                       or self._on_disk + after <= self.max_log):
                copy.unlink()
                return before
            os.replace(copy, journal)
            _sync_folder(journal.parent)
        except (OSError, ValueError) as e:
            log.warning("%s: left unchunked (%s)", journal, e)
            copy.unlink(missing_ok=True)
            return before
        log.info("%s: chunked and indexed, %.2f MB -> %.2f MB in %.2f s", journal.name,
                 before / 1e6, after / 1e6, time.perf_counter() - t0)
        return after


def _sync_folder(folder: Path) -> None:
    """The rename durable too (where the system allows a folder to be synced)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
