"""Labelling a finished log afterwards (`vptwin label`): its outcome and layout, without touching what it recorded.

An MCAP file cannot be appended to once its summary is written, so `relabel` copies every record of the log
into `<name>.partial` (header, schemas, channels, messages with their times and sequence numbers, attachments,
metadata), with the episode metadata (its `/episode/meta` message and metadata record) replaced by the new one
and the label added on `/episode/label`, then fsyncs it and moves it over the log in one rename: the log is
the old file or the new one, whole, whatever happens. A log that is damaged (a record cut short, a bad CRC) is
refused before anything is written: `vptwin log recover` it first.
"""

from __future__ import annotations

import os
from pathlib import Path

from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from recorder.recover import readable_records
from recorder.writer import CHUNK_SIZE
from schemas import messages, topics
from schemas.artifacts import partial_path
from schemas.errors import LogFormatError, VPTwinError
from schemas.records import METADATA_RECORD, EpisodeMeta, OutcomeLabel


def relabel(path: str | os.PathLike, meta: EpisodeMeta, label: OutcomeLabel | None = None) -> Path:
    """Replace `path` by a copy whose metadata is `meta`, with `label` (if any) added at the log's last time."""
    path = Path(path)
    records, damaged_at = readable_records(path.read_bytes())
    if damaged_at is not None:
        raise LogFormatError(f"{path}: damaged at byte {damaged_at}; nothing was changed (run `vptwin log recover "
                             f"{path} OUT` and label OUT)")
    tmp = partial_path(path)
    if tmp.exists():
        raise VPTwinError(f"{tmp}: exists (a writer may still be recording this log); nothing was changed")
    try:
        _write(tmp, records, meta, label)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)
    return path


def _write(tmp: Path, records: list, meta: EpisodeMeta, label: OutcomeLabel | None) -> None:
    schema_map: dict[int, int] = {}
    channel_map: dict[int, int] = {}
    meta_channels = {r.id for r in records if isinstance(r, Channel) and r.topic == topics.EPISODE_META.name}
    times = [r.log_time for r in records if isinstance(r, Message)]
    last_meta = max((i for i, r in enumerate(records) if isinstance(r, Message) and r.channel_id in meta_channels),
                    default=None)
    with open(tmp, "wb") as out:
        writer = Writer(out, compression=CompressionType.ZSTD, chunk_size=CHUNK_SIZE)
        for i, record in enumerate(records):
            if isinstance(record, Header):
                writer.start(profile=record.profile, library=record.library)
            elif isinstance(record, Schema) and record.id not in schema_map:
                schema_map[record.id] = writer.register_schema(record.name, record.encoding, record.data)
            elif isinstance(record, Channel) and record.id not in channel_map:
                channel_map[record.id] = writer.register_channel(record.topic, record.message_encoding,
                                                                 schema_map.get(record.schema_id, 0),
                                                                 dict(record.metadata))
            elif isinstance(record, Message) and record.channel_id in channel_map:
                data = record.data
                if i == last_meta:  # the metadata as the log's last word on it
                    data = meta.to_proto(record.log_time).SerializeToString(deterministic=True)
                writer.add_message(channel_map[record.channel_id], record.log_time, data, record.publish_time,
                                   record.sequence)
            elif isinstance(record, Metadata):
                value = meta.to_strings() if record.name == METADATA_RECORD else dict(record.metadata)
                writer.add_metadata(record.name, value)
            elif isinstance(record, Attachment):
                writer.add_attachment(record.create_time, record.log_time, record.name, record.media_type,
                                      record.data)
        if label is not None:
            t_ns = max(times, default=0)
            topic = topics.OUTCOME_LABEL
            existing = [r for r in records if isinstance(r, Channel) and r.topic == topic.name]
            if existing:
                channel_id = channel_map[existing[0].id]
            else:
                schema_id = writer.register_schema(topic.schema_name, SchemaEncoding.Protobuf,
                                                   messages.file_descriptor_set(topic.schema))
                channel_id = writer.register_channel(topic.name, MessageEncoding.Protobuf, schema_id, {})
            sequence = sum(isinstance(r, Message) and r.channel_id in {c.id for c in existing} for r in records)
            writer.add_message(channel_id, t_ns, label.to_proto(t_ns).SerializeToString(deterministic=True), t_ns,
                               sequence)
        writer.finish()
        out.flush()
        os.fsync(out.fileno())
