"""Salvage an unfinished log (SIGKILL, power loss): copy every complete record into a new, indexed MCAP.

The writer flushes whole chunks, so a killed recording loses at most the chunk it held in memory plus any
chunk record cut short on disk. Messages inside a cut-short chunk are counted (when its header says how
long it should have been, its readable prefix is decompressed and the complete messages counted) and reported
as lost; nothing is guessed.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass, field
from pathlib import Path

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from recorder.writer import CHUNK_SIZE
from schemas import messages, topics
from schemas.artifacts import partial_path
from schemas.errors import LogFormatError, SchemaError, VPTwinError
from schemas.framing import MCAP_MAGIC, READ_ERRORS, RECORD_PREFIX, check_chunk, chunk_limit
from schemas.records import METADATA_RECORD, START_METADATA_RECORD, EpisodeMeta


@dataclass
class RecoveryReport:
    kept: int = 0
    lost: int = 0
    lost_unknown_bytes: int = 0  # damaged bytes whose message count could not be read
    per_topic: dict[str, int] = field(default_factory=dict)
    had_final_metadata: bool = False

    def summary_line(self, src: Path, dst: Path) -> str:
        lost = f"could not recover {self.lost} message(s)"
        if self.lost_unknown_bytes:
            lost += f" and {self.lost_unknown_bytes} damaged byte(s) of unknown content"
        return f"{src} -> {dst}: kept {self.kept} message(s), {lost}"


def recover(src: str | os.PathLike, dst: str | os.PathLike, *, overwrite: bool = False) -> RecoveryReport:
    src, dst = Path(src), Path(dst)
    if not src.exists():
        raise LogFormatError(f"{src}: no such file")
    if not src.is_file():
        raise LogFormatError(f"{src}: not a file (give one .mcap or .mcap.partial to recover)")
    data = src.read_bytes()
    if not data:
        raise LogFormatError(f"{src}: empty file, nothing to recover")
    if not data.startswith(MCAP_MAGIC):
        raise LogFormatError(f"{src}: not an MCAP file (bad magic bytes), nothing to recover")
    if dst.exists() and not overwrite:
        raise VPTwinError(f"{dst}: already exists (pass --overwrite to replace it)")
    if dst.resolve() == src.resolve():
        raise VPTwinError(f"{dst}: output must differ from the input")

    report = RecoveryReport()
    records, damaged_at = readable_records(data)
    if damaged_at is not None:
        _count_damaged_tail(data, damaged_at, report)
    cutoff = _last_complete_step(records)
    tmp = partial_path(dst)
    try:
        _write_recovered(tmp, records, cutoff, report)
    except SchemaError as exc:  # a damaged metadata record: nothing sensible to publish
        tmp.unlink(missing_ok=True)
        raise LogFormatError(f"{src}: {exc}") from exc
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, dst)
    return report


def _write_recovered(tmp: Path, records: list, cutoff: int | None, report: RecoveryReport) -> None:
    schema_map: dict[int, int] = {}
    channel_map: dict[int, int] = {}
    topic_of: dict[int, str] = {}
    metadata: list[Metadata] = []
    with open(tmp, "wb") as out:
        writer = Writer(out, compression=CompressionType.ZSTD, chunk_size=CHUNK_SIZE)
        started = False
        for record in records:
            if isinstance(record, Header):
                writer.start(profile=record.profile, library=record.library)
                started = True
            elif isinstance(record, Schema) and record.id not in schema_map:
                schema_map[record.id] = writer.register_schema(record.name, record.encoding, record.data)
            elif isinstance(record, Channel) and record.id not in channel_map:
                channel_map[record.id] = writer.register_channel(
                    record.topic, record.message_encoding, schema_map.get(record.schema_id, 0),
                    dict(record.metadata))
                topic_of[record.id] = record.topic
            elif isinstance(record, Message) and record.channel_id in channel_map:
                topic = topic_of[record.channel_id]
                if cutoff is not None and _per_frame(topic) and record.log_time > cutoff:
                    report.lost += 1  # part of the last, incomplete step (e.g. a frame without its action)
                    continue
                writer.add_message(channel_map[record.channel_id], record.log_time, record.data,
                                   record.publish_time, record.sequence)
                report.kept += 1
                report.per_topic[topic] = report.per_topic.get(topic, 0) + 1
            elif isinstance(record, Metadata):
                metadata.append(record)
            elif isinstance(record, Attachment):
                writer.add_attachment(record.create_time, record.log_time, record.name, record.media_type,
                                      record.data)
        if not started:
            writer.start()
        meta = _write_metadata(writer, metadata, report)
        if meta is not None and topics.EPISODE_META.name not in report.per_topic:
            _write_meta_message(writer, meta, min((r.log_time for r in records if isinstance(r, Message)),
                                                  default=0))
        writer.finish()
        out.flush()
        os.fsync(out.fileno())


def readable_records(data: bytes) -> tuple[list, int | None]:
    """Every record up to the first damage, and the byte offset of that damage (None if the file is whole)."""
    stream = io.BytesIO(data)
    records: list = []
    consumed = 0
    try:
        # Chunks come out whole and are checked before they are decompressed (a damaged size never allocates).
        for record in StreamReader(stream, skip_magic=False, emit_chunks=True, record_size_limit=len(data)).records:
            if isinstance(record, Chunk):
                check_chunk(record, f"chunk at byte {consumed}")
                records.extend(breakup_chunk(record, validate_crc=True))
            else:
                records.append(record)
            consumed = stream.tell()
    except READ_ERRORS:
        return records, consumed
    return records, None


def _per_frame(topic: str) -> bool:
    entry = topics.classify(topic)
    return entry is not None and entry.rate_hz is not None


def _last_complete_step(records: list) -> int | None:
    """The latest log time at which every per-frame channel still has its message."""
    channel_topic = {r.id: r.topic for r in records if isinstance(r, Channel)}
    last: dict[str, int] = {}
    for r in records:
        if isinstance(r, Message) and _per_frame(channel_topic.get(r.channel_id, "")):
            topic = channel_topic[r.channel_id]
            last[topic] = max(last.get(topic, r.log_time), r.log_time)
    return min(last.values()) if last else None


def _write_meta_message(writer: Writer, meta: EpisodeMeta, t_ns: int) -> None:
    topic = topics.EPISODE_META
    schema_id = writer.register_schema(topic.schema_name, SchemaEncoding.Protobuf,
                                       messages.file_descriptor_set(topic.schema))
    channel_id = writer.register_channel(topic.name, MessageEncoding.Protobuf, schema_id, {})
    writer.add_message(channel_id, t_ns, meta.to_proto(t_ns).SerializeToString(deterministic=True), t_ns, 0)


def _write_metadata(writer: Writer, metadata: list[Metadata], report: RecoveryReport) -> EpisodeMeta | None:
    final = [r for r in metadata if r.name == METADATA_RECORD]
    start = [r for r in metadata if r.name == START_METADATA_RECORD]
    for record in metadata:
        if record.name not in (METADATA_RECORD, START_METADATA_RECORD):
            writer.add_metadata(record.name, dict(record.metadata))
    report.had_final_metadata = bool(final)
    if final:
        writer.add_metadata(METADATA_RECORD, dict(final[-1].metadata))
        return EpisodeMeta.from_strings(dict(final[-1].metadata))
    if start:
        meta = EpisodeMeta.from_strings(dict(start[-1].metadata))
        meta.provenance["recovered"] = "unfinished recording; outcome unknown"
        writer.add_metadata(METADATA_RECORD, meta.to_strings())
        return meta
    return None


def _count_damaged_tail(data: bytes, offset: int, report: RecoveryReport) -> None:
    """Count messages in a cut-short chunk starting at `offset`: its readable prefix, decompressed no further
    than its (checked) uncompressed size."""
    tail = data[offset:]
    if len(tail) <= len(MCAP_MAGIC) and MCAP_MAGIC.startswith(tail):
        return
    if len(tail) < RECORD_PREFIX or tail[0] != Opcode.CHUNK:
        report.lost_unknown_bytes += len(tail)
        return
    try:
        chunk = Chunk.read(ReadDataStream(io.BytesIO(tail[RECORD_PREFIX:])))  # data: what is left of it
        limit = min(chunk.uncompressed_size, chunk_limit(len(chunk.data)))
        if chunk.compression == "zstd":
            with zstandard.ZstdDecompressor().stream_reader(io.BytesIO(chunk.data)) as reader:
                records = reader.read(limit)
        elif chunk.compression == "":
            records = chunk.data
        else:
            raise ValueError(f"compression {chunk.compression!r}")
    except READ_ERRORS:
        report.lost_unknown_bytes += len(tail)
        return
    report.lost += _count_messages(records)


def _count_messages(records: bytes) -> int:
    """Message records (complete or cut) in an uncompressed record stream prefix."""
    count = 0
    stream = ReadDataStream(io.BytesIO(records))
    while stream.count + RECORD_PREFIX <= len(records):
        opcode, length = stream.read1(), stream.read8()
        count += opcode == Opcode.MESSAGE
        if length > len(records) - stream.count:
            break
        stream.read(length)
    return count
