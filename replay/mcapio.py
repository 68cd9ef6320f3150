"""Bounded MCAP reading: what a damaged file can make `mcap` raise, and a reader that never allocates what a
damaged length field claims.

Three guards, all before any payload is touched:
* every read of the file is clamped to the bytes left in it (`Clamped`), so a length prefix of 2**63 reads
  what is there and fails as "past the end" instead of allocating;
* the summary is read without ever decompressing a chunk (a footer pointing into the data section is an
  error, not a full read of the file);
* each chunk's header is checked against its index and the file before `mcap` decompresses it: its
  uncompressed size is capped in absolute terms (`MAX_CHUNK_BYTES`) and as a ratio to its compressed size,
  and so is the content size its zstd / lz4 frame header announces (zstd trusts that one for its output
  buffer).

`READ_ERRORS` is the one list of exceptions that damaged bytes raise inside `mcap`; every reader of logs
catches exactly these and turns them into a `LogFormatError` naming the file and the byte offset.
"""

from __future__ import annotations

import io
import os
import struct
from collections.abc import Iterator
from typing import BinaryIO

import lz4.frame
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    Footer,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import MAGIC_SIZE, StreamReader
from mcap.summary import Summary
from mcap.writer import MCAP0_MAGIC

MCAP_MAGIC = MCAP0_MAGIC  # the library's own constant: one definition of the framing

RECORD_PREFIX = 1 + 8  # opcode, u64 length
FOOTER_RECORD_SIZE = RECORD_PREFIX + 8 + 8 + 4
MAX_CHUNK_BYTES = 256 * 2**20  # uncompressed bytes of one chunk (ours are 128 KiB; foreign writers use <= 64 MiB)
MAX_CHUNK_RATIO = 1024  # uncompressed / compressed; zstd's best case on flat frames stays well below
MIN_CHUNK_ALLOWANCE = 4 * 2**20  # small chunks may claim this much whatever their ratio (harmless to allocate)
_FRAME_HEADER_PEEK = 32  # bytes of compressed data that hold any zstd / lz4 frame header

# What damaged bytes raise inside `mcap`, `zstandard`, `lz4` and `struct`: bad magic, a record past the end
# (EndOfFile), a bad CRC or UTF-8 string (ValueError), a short unpack, a corrupt zstd stream, a lz4 frame
# error (RuntimeError), and ids that point at no schema or channel (KeyError). Only ever caught around a read.
READ_ERRORS: tuple[type[BaseException], ...] = (
    McapError, ValueError, EOFError, struct.error, zstandard.ZstdError, RuntimeError, KeyError, IndexError,
    OverflowError,
)

_SUMMARY_RECORDS = (Schema, Channel, Statistics, ChunkIndex, AttachmentIndex, MetadataIndex, SummaryOffset)


def describe(exc: BaseException) -> str:
    """One line saying what a read error means."""
    if isinstance(exc, EndOfFile):
        return "a record runs past the end of the file (truncated, or a damaged length field)"
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


class Clamped:
    """A read-only view of a file whose reads never ask for more than the bytes left in it.

    Deliberately not an `io.RawIOBase`: `mcap` would wrap one in a BufferedReader, which reads ahead and
    closes the file when it is collected.
    """

    def __init__(self, raw: BinaryIO) -> None:
        self._raw = raw
        self.size = os.fstat(raw.fileno()).st_size

    def read(self, n: int | None = -1) -> bytes:
        left = max(0, self.size - self._raw.tell())
        return self._raw.read(left if n is None or n < 0 else min(n, left))

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        return self._raw.seek(offset, whence)

    def tell(self) -> int:
        return self._raw.tell()

    def close(self) -> None:
        self._raw.close()


def chunk_limit(compressed_size: int) -> int:
    """The most uncompressed bytes a chunk of `compressed_size` bytes may claim."""
    return min(MAX_CHUNK_BYTES, max(MIN_CHUNK_ALLOWANCE, MAX_CHUNK_RATIO * compressed_size))


def check_chunk_sizes(compression: str, compressed_size: int, uncompressed_size: int, head: bytes,
                      where: str) -> None:
    """Raise McapError unless a chunk's claimed sizes are safe to decompress (`head`: its first data bytes)."""
    limit = chunk_limit(compressed_size)
    if compression == "":
        if uncompressed_size != compressed_size:
            raise McapError(f"{where}: uncompressed chunk of {compressed_size} bytes claims {uncompressed_size}")
        return
    if compression not in ("zstd", "lz4"):
        raise McapError(f"{where}: unknown chunk compression {compression[:40]!r}")
    if uncompressed_size > limit:
        raise McapError(f"{where}: chunk claims {uncompressed_size} uncompressed bytes from {compressed_size} "
                        f"(limit {limit})")
    if compression == "zstd":
        try:
            announced = zstandard.frame_content_size(head)
        except zstandard.ZstdError as exc:
            raise McapError(f"{where}: not a zstd frame ({exc})") from exc
        if announced != -1 and announced != uncompressed_size:
            raise McapError(f"{where}: zstd frame announces {announced} bytes, chunk says {uncompressed_size}")
    else:
        try:
            announced = int(lz4.frame.get_frame_info(head).get("content_size", 0))
        except RuntimeError as exc:
            raise McapError(f"{where}: not a lz4 frame ({exc})") from exc
        if announced and announced != uncompressed_size:
            raise McapError(f"{where}: lz4 frame announces {announced} bytes, chunk says {uncompressed_size}")


def check_chunk(chunk: Chunk, where: str) -> None:
    """The checks of `check_chunk_sizes` on a chunk record already read (stream readers, recovery)."""
    check_chunk_sizes(chunk.compression, len(chunk.data), chunk.uncompressed_size,
                      chunk.data[:_FRAME_HEADER_PEEK], where)


def _check_indexed_chunk(stream: Clamped, index: ChunkIndex) -> None:
    """The chunk record an index points at: inside the file, the same sizes as its index, safe to inflate."""
    where = f"chunk at byte {index.chunk_start_offset}"
    end = index.chunk_start_offset + index.chunk_length
    if index.chunk_length < RECORD_PREFIX or end > stream.size:
        raise McapError(f"{where}: index says {index.chunk_length} bytes, past the end of the file")
    if index.chunk_start_offset + index.chunk_length + index.message_index_length > stream.size:
        raise McapError(f"{where}: its message index runs past the end of the file")
    stream.seek(index.chunk_start_offset)
    data = ReadDataStream(stream)
    opcode, length = data.read1(), data.read8()
    if opcode != Opcode.CHUNK or length != index.chunk_length - RECORD_PREFIX:
        raise McapError(f"{where}: no chunk record there (opcode {opcode:#x}, length {length})")
    data.read8(), data.read8()  # message start / end time
    uncompressed_size = data.read8()
    data.read4()  # crc
    name_length = data.read4()
    if name_length > 16:
        raise McapError(f"{where}: compression name of {name_length} bytes")
    compression = data.read(name_length).decode("utf-8") if name_length else ""
    compressed_size = data.read8()
    if (compression, compressed_size, uncompressed_size) != (index.compression, index.compressed_size,
                                                             index.uncompressed_size):
        raise McapError(f"{where}: chunk ({compression or 'none'}, {compressed_size} -> {uncompressed_size} bytes) "
                        f"differs from its index ({index.compression or 'none'}, {index.compressed_size} -> "
                        f"{index.uncompressed_size} bytes)")
    if data.count + compressed_size > RECORD_PREFIX + length:
        raise McapError(f"{where}: {compressed_size} compressed bytes do not fit its {length}-byte record")
    head = stream.read(min(_FRAME_HEADER_PEEK, compressed_size))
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
        for record in StreamReader(stream, skip_magic=True, emit_chunks=True, record_size_limit=stream.size).records:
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
