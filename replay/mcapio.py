"""Bounded MCAP reading: a reader that never allocates what a damaged length field claims.

Three guards, all before any payload is touched:
* every read of the file is clamped to the bytes left in it (`Clamped`), so a length prefix of 2**63 reads
  what is there and fails as "past the end" instead of allocating;
* the summary is read without ever decompressing a chunk (a footer pointing into the data section is an
  error, not a full read of the file);
* each chunk's header is checked against its index and the file before `mcap` decompresses it: its
  uncompressed size is capped in absolute terms (`MAX_CHUNK_BYTES`) and as a ratio to its compressed size,
  and so is the content size its zstd / lz4 frame header announces (zstd trusts that one for its output
  buffer).

The framing facts and the size guards themselves (`READ_ERRORS`, `check_chunk_sizes`, ...) are
`schemas.framing`'s, shared with recovery; they are re-exported here for the readers that import them from
this module.
"""

from __future__ import annotations

import heapq
import io
import os
import struct
import zlib
from collections.abc import Iterable, Iterator
from typing import BinaryIO

import lz4.frame
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader, _chunks_matching_topics
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    Footer,
    Message,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import MAGIC_SIZE, CRCValidationError, StreamReader, breakup_chunk
from mcap.summary import Summary

from schemas.framing import (  # noqa: F401  (re-exported: the guards, for readers of this module)
    FOOTER_RECORD_SIZE,
    FRAME_HEADER_PEEK,
    MAX_CHUNK_BYTES,
    MAX_CHUNK_RATIO,
    MCAP_MAGIC,
    MIN_CHUNK_ALLOWANCE,
    READ_ERRORS,
    RECORD_PREFIX,
    check_chunk,
    check_chunk_sizes,
    chunk_limit,
    describe,
)

_SUMMARY_RECORDS = (Schema, Channel, Statistics, ChunkIndex, AttachmentIndex, MetadataIndex, SummaryOffset)
_SMALL_READ = 64 * 1024  # reads this short need no clamp: they cannot allocate what a damaged length claims
_SUMMARY_IN_ONE_READ = 8 * 2**20  # a summary section up to this size is read at once (ours: tens of KiB)
_RECORD_HEAD = struct.Struct("<BQ")  # opcode, length
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHUNK_HEAD = struct.Struct("<QQQII")  # message start and end time, uncompressed size and crc, name length


class Clamped:
    """A read-only view of a file whose reads never ask for more than the bytes left in it.

    Deliberately not an `io.RawIOBase`: `mcap` would wrap one in a BufferedReader, which reads ahead and
    closes the file when it is collected.
    """

    def __init__(self, raw: BinaryIO) -> None:
        self._raw = raw
        self.size = os.fstat(raw.fileno()).st_size

    def read(self, n: int | None = -1) -> bytes:
        if n is not None and 0 <= n <= _SMALL_READ:
            return self._raw.read(n)
        left = max(0, self.size - self._raw.tell())
        return self._raw.read(left if n is None or n < 0 else min(n, left))

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        return self._raw.seek(offset, whence)

    def pread(self, n: int, offset: int) -> bytes:
        """Up to `n` bytes at `offset` (clamped to the file), leaving the read position where it is."""
        return os.pread(self._raw.fileno(), max(0, min(n, self.size - offset)), offset)

    def tell(self) -> int:
        return self._raw.tell()

    def close(self) -> None:
        self._raw.close()


class _Taken:
    """Successive fields of bytes read in one go, failing as `ReadDataStream` over the same bytes fails: nothing
    left is EndOfFile, a field cut short is struct's error."""

    def __init__(self, data: bytes) -> None:
        self.data, self.count = data, 0

    def take(self, n: int) -> bytes:
        out = self.data[self.count:self.count + n]
        if n and not out:
            raise EndOfFile()
        self.count += len(out)
        return out

    def u8(self) -> int:
        return struct.unpack("<Q", self.take(8))[0]

    def u4(self) -> int:
        return struct.unpack("<I", self.take(4))[0]


_CHUNK_HEAD_BYTES = RECORD_PREFIX + 8 + 8 + 8 + 4 + 4 + 16 + 8 + FRAME_HEADER_PEEK  # the most the check reads


def _check_indexed_chunk(stream: Clamped, index: ChunkIndex) -> None:
    """The chunk record an index points at: inside the file, the same sizes as its index, safe to inflate."""
    where = f"chunk at byte {index.chunk_start_offset}"
    end = index.chunk_start_offset + index.chunk_length
    if index.chunk_length < RECORD_PREFIX or end > stream.size:
        raise McapError(f"{where}: index says {index.chunk_length} bytes, past the end of the file")
    if index.chunk_start_offset + index.chunk_length + index.message_index_length > stream.size:
        raise McapError(f"{where}: its message index runs past the end of the file")
    data = _Taken(stream.pread(_CHUNK_HEAD_BYTES, index.chunk_start_offset))  # the header and the frame header
    opcode, length = data.take(1)[0], data.u8()
    if opcode != Opcode.CHUNK or length != index.chunk_length - RECORD_PREFIX:
        raise McapError(f"{where}: no chunk record there (opcode {opcode:#x}, length {length})")
    data.u8(), data.u8()  # message start / end time
    uncompressed_size = data.u8()
    data.u4()  # crc
    name_length = data.u4()
    if name_length > 16:
        raise McapError(f"{where}: compression name of {name_length} bytes")
    compression = data.take(name_length).decode("utf-8") if name_length else ""
    compressed_size = data.u8()
    if (compression, compressed_size, uncompressed_size) != (index.compression, index.compressed_size,
                                                             index.uncompressed_size):
        raise McapError(f"{where}: chunk ({compression or 'none'}, {compressed_size} -> {uncompressed_size} bytes) "
                        f"differs from its index ({index.compression or 'none'}, {index.compressed_size} -> "
                        f"{index.uncompressed_size} bytes)")
    if data.count + compressed_size > RECORD_PREFIX + length:
        raise McapError(f"{where}: {compressed_size} compressed bytes do not fit its {length}-byte record")
    head = data.data[data.count:data.count + min(FRAME_HEADER_PEEK, compressed_size)]
    check_chunk_sizes(compression, compressed_size, uncompressed_size, head, where)


def check_stream_chunks(stream: Clamped) -> None:
    """Walk an unindexed file once, checking every chunk before `mcap` would decompress it."""
    stream.seek(0)
    reader = StreamReader(stream, skip_magic=False, emit_chunks=True, record_size_limit=stream.size)
    for record in reader.records:
        if isinstance(record, Chunk):
            check_chunk(record, f"chunk ending at byte {stream.tell()}")


class BoundedReader(SeekingReader):
    """`mcap`'s SeekingReader over a clamped file, checking the summary and every chunk header at open.

    CRCs are validated, so a flipped bit inside a chunk is an error rather than a silently different frame.
    """

    def __init__(self, raw: BinaryIO) -> None:
        self._clamped = Clamped(raw)
        self._zstd = zstandard.ZstdDecompressor()  # one per reader: a decompressor is not for two threads at once
        super().__init__(self._clamped, validate_crcs=True, record_size_limit=self._clamped.size)
        summary = self.get_summary()
        if summary is None:
            return
        for channel in summary.channels.values():
            if channel.schema_id and channel.schema_id not in summary.schemas:
                raise McapError(f"channel {channel.topic[:80]!r} names schema {channel.schema_id}, not in the file")
        if summary.chunk_indexes:
            for index in summary.chunk_indexes:
                _check_indexed_chunk(self._clamped, index)
        else:  # mcap then reads the file linearly: check that walk's chunks first
            check_stream_chunks(self._clamped)

    def iter_messages(self, topics: Iterable[str] | str | None = None, start_time: int | None = None,
                      end_time: int | None = None, log_time_order: bool = True, reverse: bool = False, *,
                      starting_at: int | None = None, starting_after: int | None = None,
                      ending_at: int | None = None, ending_before: int | None = None):
        """`SeekingReader.iter_messages`: the same records in the same order, 1.3-1.6x as fast on a recorded
        episode in the case the readers of logs use (an indexed file, forward in log time, a window
        [starting_at, ending_before)); any other call is mcap's own. The merge of chunks and messages runs on
        plain tuples (mcap orders objects with a Python `__lt__`), a chunk is read in one go and decompressed by
        this reader's one zstd decompressor, and a chunk of whole message records is split with `struct`
        (anything else in a chunk: mcap's own split)."""
        summary = self.get_summary()
        if (not log_time_order or reverse or summary is None or not summary.chunk_indexes
                or (start_time, end_time, starting_after, ending_at) != (None, None, None, None)):
            yield from super().iter_messages(topics, start_time, end_time, log_time_order, reverse,
                                             starting_at=starting_at, starting_after=starting_after,
                                             ending_at=ending_at, ending_before=ending_before)
            return
        yield from self._merged(summary, topics, starting_at, ending_before, views=False)

    def iter_payloads(self, topics: Iterable[str] | str | None = None, *, starting_at: int | None = None,
                      ending_before: int | None = None) -> Iterator[tuple]:
        """`iter_messages`' records as (schema, channel, log time, sequence, payload), the payload a view into
        its decompressed chunk (no copy of it: a reader that decodes each payload at once needs no bytes
        object of its own)."""
        summary = self.get_summary()
        if summary is None or not summary.chunk_indexes:
            for schema, channel, message in super().iter_messages(topics, starting_at=starting_at,
                                                                  ending_before=ending_before):
                yield schema, channel, message.log_time, message.sequence, message.data
            return
        for schema, channel, (_, log_time, sequence, payload) in self._merged(
                summary, topics, starting_at, ending_before, views=True):
            yield schema, channel, log_time, sequence, payload

    def _merged(self, summary: Summary, topics, starting_at: int | None, ending_before: int | None, views: bool):
        if isinstance(topics, str):
            topics = [topics]
        wanted = None if topics is None else set(topics)
        channels, schemas = summary.channels, summary.schemas
        # mcap's order: (log time, chunk offset, place in the chunk) for messages; a chunk by (its first log time,
        # its offset), ahead of a message of the same time from a later chunk. The counter only keeps equal keys
        # (a summary listing a chunk twice) from comparing the records.
        queue = [(index.message_start_time, index.chunk_start_offset, 0, n, index)
                 for n, index in enumerate(_chunks_matching_topics(summary, topics, starting_at, ending_before))]
        heapq.heapify(queue)
        while queue:
            item = heapq.heappop(queue)
            if item[2]:
                yield item[4]
                continue
            index = item[4]
            for place, message in enumerate(self._chunk_messages(self._read_chunk(index), channels, wanted,
                                                                 starting_at, ending_before, views)):
                channel = channels[message[0] if views else message.channel_id]
                schema = None if channel.schema_id == 0 else schemas[channel.schema_id]
                heapq.heappush(queue, (message[1] if views else message.log_time, index.chunk_start_offset, 1,
                                       place, (schema, channel, message)))

    def _read_chunk(self, index: ChunkIndex) -> Chunk:
        """The chunk record an index points at, read in one go (the record was checked against its index at
        open); `Chunk.read`'s own field-by-field reading where the bytes do not frame one chunk."""
        self._stream.seek(index.chunk_start_offset + RECORD_PREFIX)
        body = self._stream.read(index.chunk_length - RECORD_PREFIX)
        if len(body) >= _CHUNK_HEAD.size:
            start, end, uncompressed_size, crc, name_length = _CHUNK_HEAD.unpack_from(body)
            data_at = _CHUNK_HEAD.size + name_length + 8
            if data_at <= len(body):
                (data_length,) = struct.unpack_from("<Q", body, data_at - 8)
                if data_at + data_length == len(body):
                    compression = str(body[_CHUNK_HEAD.size:data_at - 8], "utf-8")
                    # the compressed bytes as a view (no copy); uncompressed ones are sliced into messages: bytes
                    data = memoryview(body)[data_at:] if compression in ("zstd", "lz4") else body[data_at:]
                    return Chunk(compression=compression, data=data, message_start_time=start,
                                 message_end_time=end, uncompressed_crc=crc, uncompressed_size=uncompressed_size)
        self._stream.seek(index.chunk_start_offset + RECORD_PREFIX)
        return Chunk.read(ReadDataStream(self._stream))

    def _chunk_messages(self, chunk: Chunk, channels: dict[int, Channel], wanted: set[str] | None,
                        starting_at: int | None, ending_before: int | None, views: bool = False) -> list:
        """The chunk's messages on `wanted` topics in [starting_at, ending_before), in chunk order, as mcap finds
        them: `breakup_chunk` splits any chunk that holds more than whole message records, or a damaged one (its
        records, or its error, are mcap's); a message of a channel the summary lacks is mcap's KeyError. With
        `views`, each is (channel id, log time, sequence, payload view) instead of a `Message`."""
        if chunk.compression == "zstd":  # as `zstandard.decompress`, with this reader's one decompressor
            data = self._zstd.decompress(chunk.data, max_output_size=chunk.uncompressed_size)
        elif chunk.compression == "lz4":
            data = lz4.frame.decompress(chunk.data)
        else:
            data = chunk.data
        if self._validate_crcs and chunk.uncompressed_crc != 0:
            crc = zlib.crc32(data)
            if crc != chunk.uncompressed_crc:
                raise CRCValidationError(expected=chunk.uncompressed_crc, actual=crc, record=chunk)
        bodies = []
        pos, end = 0, len(data)
        while pos < end:  # the framing first: whole message records, and nothing else, up to the end
            body = pos + RECORD_PREFIX
            if body > end:
                break
            opcode, length = _RECORD_HEAD.unpack_from(data, pos)
            if opcode != Opcode.MESSAGE or length < _MESSAGE_HEAD.size or body + length > end:
                break
            bodies.append((body, body + length))
            pos = body + length
        else:
            out = []
            view = memoryview(data)
            for body, stop in bodies:
                channel_id, sequence, log_time, publish_time = _MESSAGE_HEAD.unpack_from(data, body)
                channel = channels[channel_id]
                if ((wanted is None or channel.topic in wanted) and (starting_at is None or log_time >= starting_at)
                        and (ending_before is None or log_time < ending_before)):
                    if views:
                        out.append((channel_id, log_time, sequence, view[body + _MESSAGE_HEAD.size:stop]))
                    else:
                        out.append(Message(channel_id=channel_id, log_time=log_time, publish_time=publish_time,
                                           sequence=sequence, data=data[body + _MESSAGE_HEAD.size:stop]))
            return out
        out = []
        for record in breakup_chunk(chunk, validate_crc=self._validate_crcs):
            if isinstance(record, Message):
                channel = channels[record.channel_id]
                if ((wanted is None or channel.topic in wanted)
                        and (starting_at is None or record.log_time >= starting_at)
                        and (ending_before is None or record.log_time < ending_before)):
                    out.append((record.channel_id, record.log_time, record.sequence, record.data) if views
                               else record)
        return out

    @property
    def size(self) -> int:
        return self._clamped.size

    def position(self) -> int:
        """Where the reader is in the file (named in error messages)."""
        return self._clamped.tell()

    def get_summary(self) -> Summary | None:
        """The summary section, read record by record without decompressing anything."""
        if self._summary is not None:
            return self._summary
        stream = self._clamped
        if stream.size < 2 * MAGIC_SIZE + FOOTER_RECORD_SIZE:
            raise EndOfFile()
        stream.seek(stream.size - MAGIC_SIZE - FOOTER_RECORD_SIZE)
        data = ReadDataStream(stream)
        if data.read1() != Opcode.FOOTER or data.read8() != FOOTER_RECORD_SIZE - RECORD_PREFIX:
            raise McapError("no footer record before the closing magic bytes")
        footer = Footer.read(data)
        if footer.summary_start == 0:
            return None
        if not MAGIC_SIZE <= footer.summary_start < stream.size - MAGIC_SIZE - FOOTER_RECORD_SIZE + 1:
            raise McapError(f"footer says the summary starts at byte {footer.summary_start}, outside the file")
        stream.seek(footer.summary_start)
        summary = Summary()
        section = stream
        if stream.size - footer.summary_start <= _SUMMARY_IN_ONE_READ:  # the same bytes, read in one go
            section = io.BytesIO(stream.read(stream.size - footer.summary_start))
        for record in StreamReader(section, skip_magic=True, emit_chunks=True, record_size_limit=stream.size).records:
            if isinstance(record, Footer):
                break
            if not isinstance(record, _SUMMARY_RECORDS):
                raise McapError(f"summary section (from byte {footer.summary_start}) holds a "
                                f"{type(record).__name__} record: the footer points into the data section")
            if isinstance(record, Statistics):
                summary.statistics = record
            elif isinstance(record, Schema):
                summary.schemas[record.id] = record
            elif isinstance(record, Channel):
                summary.channels[record.id] = record
            elif isinstance(record, ChunkIndex):
                summary.chunk_indexes.append(record)
            elif isinstance(record, AttachmentIndex):
                summary.attachment_indexes.append(record)
            elif isinstance(record, MetadataIndex):
                summary.metadata_indexes.append(record)
        self._summary = summary
        return summary

    def _record_at(self, offset: int, kind: type):
        """The record at `offset`, which must be a `kind` (never a chunk that would be decompressed unchecked)."""
        if not MAGIC_SIZE <= offset < self._clamped.size:
            raise McapError(f"index points at byte {offset}, outside the file")
        self._clamped.seek(offset)
        reader = StreamReader(self._clamped, skip_magic=True, emit_chunks=True, record_size_limit=self._clamped.size)
        record = next(iter(reader.records))
        if not isinstance(record, kind):
            raise McapError(f"expected a {kind.__name__} record at byte {offset}, found {type(record).__name__}")
        return record

    def iter_attachments(self) -> Iterator[Attachment]:
        summary = self.get_summary()
        if summary is None:
            raise McapError("no summary section: attachments are not indexed")
        for index in summary.attachment_indexes:
            yield self._record_at(index.offset, Attachment)

    def iter_metadata(self) -> Iterator[Metadata]:
        summary = self.get_summary()
        if summary is None:
            raise McapError("no summary section: metadata is not indexed")
        for index in summary.metadata_indexes:
            yield self._record_at(index.offset, Metadata)
