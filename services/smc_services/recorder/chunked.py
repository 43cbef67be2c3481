"""A finished journal segment rewritten as a chunked, indexed MCAP file (`compact`): what
mcap's Writer writes with its defaults (chunks of about 1 MiB, compressed, each followed
by its message indexes; a summary with the schemas, channels, statistics, chunk,
attachment and metadata indexes, and the summary offsets), from the journal's own record
bytes.

The journal is what the recorder writes while it records, unchunked and written through
so that a kill loses nothing; at a clean close it becomes this. The records are copied,
not decoded: a message's fields (channel, sequence, log and publish times) and bytes stay
as they were, and the file is byte for byte what mcap's Writer would write of them (but
for message indexes sorted by time where a channel's times go back; tests/test_mcap_log.py),
in a third of the time: a 256 MB segment in 2.6 s on an idle core (7 s on two loaded
ones), 40 % of it zstd's.
"""

from __future__ import annotations

import mmap
import struct
import zlib
from collections import defaultdict
from io import BytesIO
from pathlib import Path

from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Metadata,
    MetadataIndex,
    Statistics,
    SummaryOffset,
)

try:
    import zstandard
except ImportError:  # lz4, else none: a reader of MCAP knows both
    zstandard = None
try:
    import lz4.frame as lz4
except ImportError:
    lz4 = None

MAGIC = b"\x89MCAP0\r\n"
CHUNK_SIZE = 1 << 20  # bytes of records a chunk holds before compression (mcap's default)
COMPRESSION = "zstd" if zstandard else "lz4" if lz4 else ""

_MESSAGE, _SCHEMA, _CHANNEL = int(Opcode.MESSAGE), int(Opcode.SCHEMA), int(Opcode.CHANNEL)
_ATTACHMENT, _METADATA, _HEADER = int(Opcode.ATTACHMENT), int(Opcode.METADATA), int(Opcode.HEADER)
_DATA_END = int(Opcode.DATA_END)


def compact(journal: Path, out) -> None:
    """Write the records of `journal` (an unchunked MCAP file: its data section, up to its
    DataEnd or its first incomplete record) to the binary stream `out` as a chunked,
    indexed MCAP file. ValueError if `journal` is no MCAP file."""
    with open(journal, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as m:
        if m[:8] != MAGIC:
            raise ValueError(f"{journal}: not an MCAP file")
        _Compactor(out).run(m)


class _Compactor:
    def __init__(self, out) -> None:
        self.out = out
        self.schemas: list[bytes] = []  # their records, as in the journal: the summary's
        self.channels: list[bytes] = []
        self.attachment_indexes: list[AttachmentIndex] = []
        self.metadata_indexes: list[MetadataIndex] = []
        self.chunk_indexes: list[ChunkIndex] = []
        self.counts: dict[int, int] = defaultdict(int)  # messages per channel
        self.first, self.last = None, 0  # log times of all messages
        self.chunk = bytearray()
        self.index: dict[int, list[tuple[int, int]]] = {}  # channel -> (log time, offset)
        self.chunk_first, self.chunk_last = None, 0
        self.compress = (zstandard.ZstdCompressor().compress if COMPRESSION == "zstd"
                         else lz4.compress if COMPRESSION == "lz4" else bytes)

    def run(self, m) -> None:
        out, chunk, index, counts = self.out, self.chunk, self.index, self.counts
        unpack_from = struct.unpack_from
        out.write(MAGIC)
        pos, n = 8, len(m)
        while pos + 9 <= n:
            op = m[pos]
            end = pos + 9 + unpack_from("<Q", m, pos + 1)[0]
            if end > n:
                break  # cut short by a kill: every record before it
            if op == _MESSAGE:
                channel, _seq, log_time = unpack_from("<HIQ", m, pos + 9)
                entries = index.get(channel)
                if entries is None:
                    entries = index[channel] = []
                entries.append((log_time, len(chunk)))
                counts[channel] += 1
                if self.chunk_first is None or log_time < self.chunk_first:
                    self.chunk_first = log_time
                if log_time > self.chunk_last:
                    self.chunk_last = log_time
                chunk += m[pos:end]
                if len(chunk) > CHUNK_SIZE:
                    self._end_chunk()
            elif op in (_SCHEMA, _CHANNEL):
                record = m[pos:end]
                chunk += record
                (self.schemas if op == _SCHEMA else self.channels).append(record)
                if len(chunk) > CHUNK_SIZE:
                    self._end_chunk()
            elif op in (_ATTACHMENT, _METADATA):
                self._outside_chunks(op, m[pos:end])
            elif op == _HEADER:
                out.write(m[pos:end])
            elif op == _DATA_END:
                break
            pos = end  # anything else (a journal's summary comes after its DataEnd): left
        self._end_chunk()
        self._summary()

    def _outside_chunks(self, op: int, record: bytes) -> None:
        """An attachment or a metadata record: in the data section as it was, indexed."""
        offset = self.out.tell()
        self.out.write(record)
        body = ReadDataStream(BytesIO(record[9:]))
        if op == _ATTACHMENT:
            a = Attachment.read(body)
            self.attachment_indexes.append(AttachmentIndex(
                offset=offset, length=len(record), create_time=a.create_time,
                log_time=a.log_time, data_size=len(a.data), name=a.name,
                media_type=a.media_type))
        else:
            self.metadata_indexes.append(MetadataIndex(
                offset=offset, length=len(record), name=Metadata.read(body).name))

    def _end_chunk(self) -> None:
        """The chunk so far (if it holds a message), then its message indexes."""
        if not self.index:
            return
        data = bytes(self.chunk)
        compressed = self.compress(data)
        start = self.out.tell()
        builder = RecordBuilder()
        Chunk(compression=COMPRESSION, data=compressed, message_start_time=self.chunk_first,
              message_end_time=self.chunk_last, uncompressed_crc=zlib.crc32(data),
              uncompressed_size=len(data)).write(builder)
        self.out.write(builder.end())
        indexes_start = self.out.tell()
        offsets = {}
        for channel, entries in self.index.items():
            offsets[channel] = self.out.tell()
            entries.sort()  # by log time (stable: file order among equals)
            flat = [x for entry in entries for x in entry]
            body = struct.pack(f"<HI{len(flat)}Q", channel, 8 * len(flat), *flat)
            self.out.write(struct.pack("<BQ", Opcode.MESSAGE_INDEX, len(body)) + body)
        self.chunk_indexes.append(ChunkIndex(
            message_start_time=self.chunk_first, message_end_time=self.chunk_last,
            chunk_start_offset=start, chunk_length=indexes_start - start,
            message_index_offsets=offsets, message_index_length=self.out.tell() - indexes_start,
            compression=COMPRESSION, compressed_size=len(compressed),
            uncompressed_size=len(data)))
        if self.first is None or self.chunk_first < self.first:
            self.first = self.chunk_first
        self.last = max(self.last, self.chunk_last)
        self.chunk.clear()
        self.index.clear()
        self.chunk_first, self.chunk_last = None, 0

    def _summary(self) -> None:
        """DataEnd, the summary (as mcap's Writer.finish writes it), the footer, the magic."""
        out = self.out
        builder = RecordBuilder()
        DataEnd(0).write(builder)
        out.write(builder.end())
        start = out.tell()
        summary = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: Opcode, records) -> None:
            begin = summary.count
            for r in records:
                summary.write(r) if isinstance(r, bytes) else r.write(summary)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=start + begin,
                                         group_length=summary.count - begin))

        group(Opcode.SCHEMA, self.schemas)
        group(Opcode.CHANNEL, self.channels)
        group(Opcode.STATISTICS, [Statistics(
            message_count=sum(self.counts.values()), schema_count=len(self.schemas),
            channel_count=len(self.channels), attachment_count=len(self.attachment_indexes),
            metadata_count=len(self.metadata_indexes), chunk_count=len(self.chunk_indexes),
            message_start_time=self.first or 0, message_end_time=self.last,
            channel_message_counts=dict(self.counts))])
        group(Opcode.CHUNK_INDEX, self.chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self.attachment_indexes)
        group(Opcode.METADATA_INDEX, self.metadata_indexes)
        offset_start = start + summary.count
        for o in offsets:
            o.write(summary)
        data = summary.end()
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, start, offset_start),
                         zlib.crc32(data))
        out.write(data)
        Footer(summary_start=start, summary_offset_start=offset_start,
               summary_crc=crc).write(builder)
        out.write(builder.end())
        out.write(MAGIC)
