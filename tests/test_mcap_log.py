"""The mission log's format as an outside reader sees it (mcap's own reader, jsonschema):
chunked and indexed at a clean close, log times in wall clock, sequence numbers per channel,
every message valid against its channel's JSON schema, channels of other encodings beside;
and read back by smc as before: journals cut short by a kill, logs of before."""

from __future__ import annotations

import io
import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import time
import zlib
from collections import defaultdict
from pathlib import Path

import jsonschema
import msgspec
import pytest
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    DataEnd,
    Header,
    Message,
    MessageIndex,
    Metadata,
    Schema,
    SummaryOffset,
)
from mcap.stream_reader import StreamReader, get_chunk_data_stream
from mcap.writer import CompressionType, Writer

from smc import scenario
from smc.app.simulated import build
from smc.messages import ALL_TYPES, MissionStart, json_schema
from smc.mission import Mission
from smc.runtime.bus import Keys
from smc_services.recorder import MemorySink
from smc_services.recorder.chunked import compact
from smc_services.recorder.log_format import rewrite_of
from smc_services.recorder.mcap_log import McapSink, log_segments, read_log, read_mcap

SPEED = 20.0
KEYS = Keys("sim")


@pytest.fixture(scope="module")
def flown():
    """20 s of the search mission in process (every kind a mission says, looks and beliefs
    included): (scenario, messages, alive events, the MissionStart it would have had)."""
    sm = build(Mission.from_scenario(scenario.load("search"), vehicles=2, duration=20.0))
    sm.run_until(20.0)
    start = MissionStart(mission="sim", wall_start=time.time() - 2.0, speed=SPEED,
                         duration=20.0)
    return sm.mission.scenario, sm.sink.messages, sm.sink.alive, start


def record(path: Path, flown, close: bool = True, **bounds) -> McapSink:
    sc, messages, alive, start = flown
    sink = McapSink(path, sc, "sim", run=start.wall_start, speed=start.speed, **bounds)
    sink.write(0.0, KEYS.start(), start)
    for t, key, up in alive:
        sink.write_alive(t, key, up)
    for t, key, msg in messages:
        sink.write(t, key, msg)
    if close:
        sink.close()
    return sink


# -- what an outside reader checks, here and of a real run (test_cli_run) -------------------
def check_log(path: Path, wall: tuple[float, float]) -> dict[str, int]:
    """A clean segment as a viewer reads it: chunked, with a message index of every chunk
    in its summary, statistics, summary offsets and CRCs; log times in wall clock within
    `wall` (POSIX s); sequence numbers 1..n per channel; every JSON message valid against
    its channel's schema, whose every field has a description and a unit; every protobuf
    message (Foxglove's well-known channels) decoded by the protobuf package with its
    channel's FileDescriptorSet, its own timestamp the record's log time. Returns the
    number of messages per schema."""
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary.chunk_indexes and summary.statistics.chunk_count == len(
            summary.chunk_indexes)
        for index in summary.chunk_indexes:
            assert index.compression in ("zstd", "lz4") and index.message_index_offsets
            _check_message_indexes(f, index)
        times = [m.log_time for _, _, m in reader.iter_messages(log_time_order=True)]
        assert times == sorted(times) and len(times) == summary.statistics.message_count
        assert wall[0] * 1e9 <= times[0] and times[-1] <= wall[1] * 1e9, (times[0], wall)
        validators = {sid: _validator(s) for sid, s in summary.schemas.items()
                      if s.encoding == "jsonschema"}
        decoders = {sid: _protobuf(s) for sid, s in summary.schemas.items()
                    if s.encoding == "protobuf"}
        sequences: dict[int, list[int]] = defaultdict(list)
        kinds: dict[str, int] = defaultdict(int)
        for schema, channel, m in reader.iter_messages(log_time_order=False):
            sequences[channel.id].append(m.sequence)
            kinds[schema.name] += 1
            if channel.message_encoding == "json":
                validators[schema.id].validate(json.loads(m.data))
            elif channel.message_encoding == "protobuf":
                msg = decoders[schema.id](m.data)
                if "timestamp" in msg.DESCRIPTOR.fields_by_name and msg.HasField("timestamp"):
                    assert msg.timestamp.ToNanoseconds() == m.log_time, schema.name
        assert all(s == list(range(1, len(s) + 1)) for s in sequences.values())
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert {"mission", "clock"} <= set(meta)
        assert [a.name for a in reader.iter_attachments()] == ["scenario.toml"]
        _check_summary_crc(f)
    return dict(kinds)


def _protobuf(schema: Schema):
    """The decoder of a protobuf channel: its FileDescriptorSet, by the protobuf package."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name)).FromString


def _validator(schema: Schema):
    doc = json.loads(schema.data)
    assert doc.get("title") and doc.get("description"), schema.name
    for d in (doc, *doc.get("$defs", {}).values()):
        for name, field in d.get("properties", {}).items():
            assert field.get("description") and field.get("unit"), (schema.name, name)
    cls = jsonschema.validators.validator_for(doc, default=jsonschema.Draft202012Validator)
    cls.check_schema(doc)
    return cls(doc)


def _check_message_indexes(f, index) -> None:
    """Each entry of the chunk's message indexes is a message of that channel and time."""
    f.seek(index.chunk_start_offset + 9)
    data = get_chunk_data_stream(Chunk.read(ReadDataStream(f)), validate_crc=True)[0]
    records = data.read(index.uncompressed_size)
    for channel, offset in index.message_index_offsets.items():
        f.seek(offset + 9)
        entries = MessageIndex.read(ReadDataStream(f))
        assert entries.channel_id == channel and entries.records
        for log_time, at in entries.records:
            opcode, _, ch, _, t = struct.unpack_from("<BQHIQ", records, at)
            assert (opcode, ch, t) == (0x05, channel, log_time)


def _check_summary_crc(f) -> None:
    f.seek(-8 - 29, os.SEEK_END)
    footer = f.read(29)
    start, offsets, crc = struct.unpack_from("<QQI", footer, 9)
    assert offsets > start > 0
    f.seek(start)
    summary = f.read(os.fstat(f.fileno()).st_size - 8 - 29 - start)
    assert zlib.crc32(footer[:25], zlib.crc32(summary)) == crc
    groups, at = set(), offsets - start
    while at < len(summary):
        opcode, length = struct.unpack_from("<BQ", summary, at)
        assert opcode == 0x0E  # summary offsets, only, to the end
        groups.add(SummaryOffset.read(ReadDataStream(io.BytesIO(summary[at + 9:]))).group_opcode)
        at += 9 + length
    assert groups == {0x03, 0x04, 0x0B, 0x08, 0x0A, 0x0D}  # schemas, channels, statistics,
    # chunk, attachment and metadata indexes


# -- a clean close -------------------------------------------------------------------------
def test_a_closed_log_is_chunked_indexed_in_wall_clock_and_valid_against_its_schemas(
        tmp_path, flown):
    sc, messages, alive, start = flown
    sink = record(tmp_path / "mission.mcap", flown)
    end = start.wall_start + max(t for t, _, _ in messages) / SPEED
    kinds = check_log(sink.path, (start.wall_start, end))
    assert kinds["smc.Look"] > 50 and kinds["smc.TargetBeliefs"] > 0
    assert kinds["smc.AliveEvent"] == len(alive) and kinds["smc.MissionStart"] == 1
    assert not rewrite_of(sink.path).exists() and sink.path.stat().st_mode & 0o777 == 0o600
    # read back in mission time as before: to SPEED ns (1 ns at x1)
    sc2, back = read_log(tmp_path)
    assert scenario.dumps(sc2) == scenario.dumps(sc)
    assert [(k, m) for _, k, m in back[1:]] == [(k, m) for _, k, m in messages]
    assert max(abs(t - t0) for (t, _, _), (t0, _, _) in zip(back[1:], messages,
                                                           strict=True)) <= SPEED * 1e-9
    slow = McapSink(tmp_path / "x1.mcap", sc, "sim", run=start.wall_start)
    for t, key, msg in messages:
        slow.write(t, key, msg)
    slow.close()
    assert [t for t, _, _ in read_mcap(slow.path)[1]] == [round(t * 1e9) / 1e9
                                                          for t, _, _ in messages]


def test_the_chunked_log_is_what_mcaps_own_writer_writes_of_the_same_records(tmp_path, flown):
    """compact copies record bytes rather than going through mcap's Writer (four times
    faster): the file is the Writer's, byte for byte."""
    sink = record(tmp_path / "mission.mcap", flown, close=False)
    sink.flush()
    journal = tmp_path / "journal.mcap"
    shutil.copyfile(sink.path, journal)  # as a kill would leave it: no footer
    ours = io.BytesIO()
    compact(journal, ours)
    theirs = io.BytesIO()
    w = Writer(theirs)
    for r in _records(journal):
        if isinstance(r, Header):
            w.start(r.profile, r.library)
        elif isinstance(r, Schema):
            w.register_schema(r.name, r.encoding, r.data)
        elif isinstance(r, Channel):
            w.register_channel(r.topic, r.message_encoding, r.schema_id, r.metadata)
        elif isinstance(r, Attachment):
            w.add_attachment(r.create_time, r.log_time, r.name, r.media_type, r.data)
        elif isinstance(r, Metadata):
            w.add_metadata(r.name, r.metadata)
        elif isinstance(r, Message):
            w.add_message(r.channel_id, r.log_time, r.data, r.publish_time, r.sequence)
    w.finish()
    assert ours.getvalue() == theirs.getvalue()
    assert len(ours.getvalue()) < journal.stat().st_size / 2  # the log shrinks
    sink.close()
    assert sink.path.read_bytes() == ours.getvalue()


def _records(path: Path) -> list:
    out = []
    with open(path, "rb") as f:
        try:
            for r in StreamReader(f).records:
                if isinstance(r, DataEnd):
                    break
                out.append(r)
        except Exception:  # noqa: BLE001 (a journal cut short: what came before)
            pass
    return out


def test_segments_rotate_and_each_is_chunked_with_its_own_sequences(tmp_path, flown):
    _, messages, _, start = flown
    sink = record(tmp_path / "mission.mcap", flown, max_segment=150_000, max_log=400_000)
    segments = log_segments(tmp_path / "mission.mcap")
    assert len(segments) >= 2 and segments == sink.segments
    assert sum(p.stat().st_size for p in segments) <= 400_000
    for p in segments:
        check_log(p, (start.wall_start, start.wall_start + 1.0 + 20.0 / SPEED))
    assert len(read_log(tmp_path)[1]) == 1 + len(messages) - sink.dropped


# -- channels of other encodings -----------------------------------------------------------
COPY_SCHEMA = json.dumps({"title": "Copy", "description": "a message copied", "type": "object",
                          "properties": {"type": {"type": "string", "unit": "-",
                                                  "description": "its tag"}}}).encode()


def test_encoded_channels_sit_beside_the_json_ones_and_smc_leaves_them(tmp_path, flown):
    from google.protobuf import descriptor_pb2, timestamp_pb2

    files = descriptor_pb2.FileDescriptorSet()
    timestamp_pb2.DESCRIPTOR.CopyToProto(files.file.add())
    sc, messages, _, start = flown
    sink = McapSink(tmp_path / "mission.mcap", sc, "sim", run=start.wall_start, speed=SPEED,
                    max_segment=60_000)
    memory = MemorySink()
    for i, (t, key, msg) in enumerate(messages):
        sink.write(t, key, msg)
        if i % 10 == 0:
            stamp = timestamp_pb2.Timestamp(seconds=int(t), nanos=i).SerializeToString()
            for s in (sink, memory):
                assert s.write_encoded("/stamp", "google.protobuf.Timestamp", "protobuf",
                                       files.SerializeToString(), "protobuf", t, stamp)
            # a JSON channel of another smc.* schema, even one holding a message: left
            assert sink.write_encoded("/copy", "smc.view.Copy", "jsonschema", COPY_SCHEMA,
                                      "json", t, msgspec.json.encode(msg))
    sink.close()
    assert memory.encoded == {"/stamp": len(range(0, len(messages), 10))}
    stamps, holding = [], 0
    for p in sink.segments:  # each segment registers the schema again, at its first
        kinds = check_log(p, (start.wall_start, start.wall_start + 20.0 / SPEED))
        holding += "google.protobuf.Timestamp" in kinds
        with open(p, "rb") as f:
            for schema, channel, m in make_reader(f).iter_messages(topics=["/stamp"]):
                assert (schema.encoding, channel.message_encoding) == ("protobuf", "protobuf")
                stamps.append(timestamp_pb2.Timestamp.FromString(m.data).nanos)
    assert holding >= 2 and stamps == list(range(0, len(messages), 10))
    assert [(k, m) for _, k, m in read_log(tmp_path)[1]] == [(k, m) for _, k, m in messages]


# -- a kill, and logs of before ------------------------------------------------------------
KILLED = """
import sys, time
from smc import scenario
from smc.messages import VehicleState
from smc_services.recorder.mcap_log import McapSink
sink = McapSink(sys.argv[1], scenario.load("bimodal"), "m", run=time.time(), speed=20.0)
for i in range(int(sys.argv[2])):
    sink.write(0.05 * i, "smc/m/vehicle/0/state", VehicleState(
        vehicle=0, t=0.05 * i, x=1.0, y=2.0, z=3.0, heading=0.1, speed=5.0, turn_rate=0.0))
print("written", flush=True)
time.sleep(60)
"""


def test_a_killed_recorder_leaves_a_journal_that_is_read_whole(tmp_path):
    log = tmp_path / "mission.mcap"
    p = subprocess.Popen([sys.executable, "-c", KILLED, str(log), "300"],
                         stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline() == "written\n"
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait()
    _, messages = read_mcap(log)
    assert [round(t, 6) for t, _, _ in messages] == [round(0.05 * i, 6) for i in range(300)]
    assert [m.t for _, _, m in messages] == [0.05 * i for i in range(300)]
    data = log.read_bytes()
    log.write_bytes(data[:-100])  # cut in the middle of a record: all before it
    assert len(read_mcap(log)[1]) == 299
    # a kill while a closing segment was rewritten: its journal stands, the copy is left
    # out, and the next recorder of the log removes it
    rewrite_of(log).write_bytes(data[: len(data) // 3])
    assert len(read_log(tmp_path)[1]) == 299
    McapSink(log, scenario.load("bimodal"), "m").close()
    assert not rewrite_of(log).exists() and len(log_segments(log)) == 2


def test_a_log_of_before_is_read_as_before(tmp_path, flown):
    """Written as the recorder used to: unchunked, log times in mission seconds, sequence 0,
    no clock metadata."""
    sc, messages, _, _ = flown
    with open(tmp_path / "mission.mcap", "wb") as f:
        w = Writer(f, compression=CompressionType.NONE, use_chunking=False)
        w.start(profile="", library="smc-search")
        ids = {cls.__name__: w.register_schema(f"smc.{cls.__name__}", "jsonschema",
                                               json.dumps(json_schema(cls)).encode())
               for cls in ALL_TYPES}
        w.add_attachment(create_time=time.time_ns(), log_time=time.time_ns(),
                         name="scenario.toml", media_type="application/toml",
                         data=scenario.dumps(sc))
        w.add_metadata("mission", {"mission": "sim", "scenario": sc.name, "segment": "0",
                                   "run": "1.5"})
        channels: dict[str, int] = {}
        for t, key, msg in messages:
            if key not in channels:
                channels[key] = w.register_channel(key, "json", ids[type(msg).__name__])
            ns = int(round(t * 1e9))
            w.add_message(channels[key], ns, msgspec.json.encode(msg), ns)
        w.finish()
    sc2, back = read_log(tmp_path)
    assert scenario.dumps(sc2) == scenario.dumps(sc)
    assert back == [(round(t * 1e9) / 1e9, k, m) for t, k, m in messages]
    export = subprocess.run([sys.executable, "-m", "smc.app.cli", "export", str(tmp_path),
                             "--out", str(tmp_path / "e")], capture_output=True, text=True,
                            timeout=120)
    assert export.returncode == 0, export.stderr
    assert (tmp_path / "e" / "trajectory.csv").read_text().count("\n") > 300


def test_a_journal_left_unchunked_is_mcap_that_mcaps_own_reader_reads(tmp_path, flown,
                                                                      monkeypatch):
    """The journal's messages are records packed by McapSink, not mcap's Writer: a journal
    whose rewrite failed stays, finished, and mcap's reader takes every message on its
    channel, in order (its summary: channels and schemas, no statistics)."""
    sc, messages, _, start = flown

    def broken(journal, out):
        raise ValueError("no room")

    monkeypatch.setattr("smc_services.recorder.chunked.compact", broken)
    sink = McapSink(tmp_path / "mission.mcap", sc, "m", run=start.wall_start, speed=SPEED)
    for t, key, msg in messages[:500]:
        sink.write(t, key, msg)
    sink.close()
    with open(sink.path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        got = [(c.topic, m.sequence, json.loads(m.data)) for _, c, m in reader.iter_messages(
            log_time_order=False)]
    assert summary.statistics is None and summary.chunk_indexes == []
    assert [(k, json.loads(msgspec.json.encode(m))) for _, k, m in messages[:500]] == \
        [(topic, data) for topic, _, data in got]
    seqs = defaultdict(list)
    for topic, seq, _ in got:
        seqs[topic].append(seq)
    assert all(s == list(range(1, len(s) + 1)) for s in seqs.values())
