"""Where the recorder writes: an MCAP file, or memory (the in-process simulator)."""

from __future__ import annotations

import json
import time

import msgspec
from mcap.writer import CompressionType, Writer

from smc import records
from smc import scenario as scenarios
from smc.messages import ALL_TYPES, json_schema

ALIVE_TOPIC_SUFFIX = "alive-events"
ALIVE_SCHEMA = {"type": "object", "title": "AliveEvent",
                "properties": {"key": {"type": "string"}, "alive": {"type": "boolean"},
                               "t": {"type": "number"}}}


class MemorySink:
    """Keeps (mission time, key, message) in a list."""

    def __init__(self) -> None:
        self.messages: list[tuple[float, str, object]] = []
        self.alive: list[tuple[float, str, bool]] = []

    def write(self, t: float, key: str, msg) -> None:
        self.messages.append((t, key, msg))

    def write_alive(self, t: float, key: str, alive: bool) -> None:
        self.alive.append((t, key, alive))

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


class McapSink:
    """An MCAP log: a JSON channel per key with the message type's JSON schema.

    Written through: unchunked, every record handed to the kernel as it is written (the
    file flushed after each), so a SIGKILL loses nothing the recorder has handled; only
    the footer (the summary, an index that readers do without) is missing then. Never over
    an existing log: if `path` exists (a recorder restarted during the mission) it writes
    the next segment, LOG.1.mcap, LOG.2.mcap, ... (`records.log_segments` lists them).
    """

    def __init__(self, path, scenario: scenarios.Scenario, mission: str):
        self.path = records.next_segment(path)
        self.segment = len(records.log_segments(path))  # 0 for LOG.mcap itself
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # exclusive: never replaces a segment. Buffered, and flushed after every record
        # (mcap wraps an unbuffered file in a BufferedWriter of its own that it never
        # flushes: the footer and the last 8 KiB were lost even at a clean close)
        self._file = open(self.path, "xb")  # noqa: SIM115 (closed in close())
        self._w = Writer(self._file, compression=CompressionType.NONE, use_chunking=False)
        self._w.start(profile="", library="smc-search")
        self._enc = msgspec.json.Encoder()
        self._schemas = {
            cls.__name__: self._w.register_schema(
                name=f"smc.{cls.__name__}", encoding="jsonschema",
                data=json.dumps(json_schema(cls)).encode())
            for cls in ALL_TYPES}
        self._alive_schema = self._w.register_schema(
            name="smc.AliveEvent", encoding="jsonschema", data=json.dumps(ALIVE_SCHEMA).encode())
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
