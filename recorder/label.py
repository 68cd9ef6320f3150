"""Labelling a finished log afterwards (`vptwin label`): its outcome and layout, without touching what it recorded.

An MCAP file cannot be appended to once its summary is written, so `relabel` copies every record of the log
into `<name>.partial` (header, schemas, channels, messages with their times and sequence numbers, attachments,
metadata), with the episode metadata (its last `/episode/meta` message and its metadata record) replaced by the
new one and the new messages (the label on `/episode/label`, the VLM exchanges that made it) added after the
rest, then fsyncs it and moves it over the log in one rename: the log is the old file or the new one, whole,
whatever happens. A log that is damaged (a record cut short, a bad CRC) is
refused before anything is written: `vptwin log recover` it first.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from google.protobuf.message import Message
from mcap import records as mr
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from recorder.recover import readable_records
from recorder.writer import CHUNK_SIZE
from schemas import messages as m
from schemas import topics
from schemas.artifacts import partial_path
from schemas.errors import LogFormatError, VPTwinError
from schemas.records import METADATA_RECORD, EpisodeMeta


def relabel(path: str | os.PathLike, meta: EpisodeMeta, messages: Sequence[tuple[topics.Topic, Message, int]] = ()
            ) -> Path:
    """Replace `path` by a copy whose metadata is `meta`, with `messages` ((topic, message, log time): a label, the
    VLM exchanges that made it) added after what it holds."""
    path = Path(path)
    records, damaged_at = readable_records(path.read_bytes())
    if damaged_at is not None:
        raise LogFormatError(f"{path}: damaged at byte {damaged_at}; nothing was changed (run `vptwin log recover "
                             f"{path} OUT` and label OUT)")
    tmp = partial_path(path)
    if tmp.exists():
        raise VPTwinError(f"{tmp}: exists (a writer may still be recording this log); nothing was changed")
    try:
        _write(tmp, records, meta, messages)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)
    return path


def _write(tmp: Path, records: list, meta: EpisodeMeta, messages) -> None:
    schema_ids: dict[int, int] = {}
    by_schema: dict[str, int] = {}  # schema name -> the copy's schema id
    channel_ids: dict[int, int] = {}
    by_topic: dict[str, int] = {}  # topic -> the copy's channel id
    sequence: dict[int, int] = {}  # the copy's channel id -> the next sequence number
    meta_channels = {r.id for r in records if isinstance(r, mr.Channel) and r.topic == topics.EPISODE_META.name}
    last_meta = max((i for i, r in enumerate(records) if isinstance(r, mr.Message) and r.channel_id in meta_channels),
                    default=None)
    with open(tmp, "wb") as out:
        writer = Writer(out, compression=CompressionType.ZSTD, chunk_size=CHUNK_SIZE)
        for i, record in enumerate(records):
            if isinstance(record, mr.Header):
                writer.start(profile=record.profile, library=record.library)
            elif isinstance(record, mr.Schema) and record.id not in schema_ids:
                schema_ids[record.id] = writer.register_schema(record.name, record.encoding, record.data)
                by_schema.setdefault(record.name, schema_ids[record.id])
            elif isinstance(record, mr.Channel) and record.id not in channel_ids:
                channel_ids[record.id] = writer.register_channel(record.topic, record.message_encoding,
                                                                 schema_ids.get(record.schema_id, 0),
                                                                 dict(record.metadata))
                by_topic[record.topic] = channel_ids[record.id]
            elif isinstance(record, mr.Message) and record.channel_id in channel_ids:
                data = record.data
                if i == last_meta:  # the metadata as the log's last word on it
                    data = meta.to_proto(record.log_time).SerializeToString(deterministic=True)
                channel = channel_ids[record.channel_id]
                writer.add_message(channel, record.log_time, data, record.publish_time, record.sequence)
                sequence[channel] = max(sequence.get(channel, 0), record.sequence + 1)
            elif isinstance(record, mr.Metadata):
                writer.add_metadata(record.name, meta.to_strings() if record.name == METADATA_RECORD
                                    else dict(record.metadata))
            elif isinstance(record, mr.Attachment):
                writer.add_attachment(record.create_time, record.log_time, record.name, record.media_type,
                                      record.data)
        for topic, msg, t_ns in messages:
            if topic.name not in by_topic:
                if topic.schema_name not in by_schema:
                    by_schema[topic.schema_name] = writer.register_schema(
                        topic.schema_name, SchemaEncoding.Protobuf, m.file_descriptor_set(topic.schema))
                by_topic[topic.name] = writer.register_channel(topic.name, MessageEncoding.Protobuf,
                                                               by_schema[topic.schema_name], {})
            channel = by_topic[topic.name]
            writer.add_message(channel, t_ns, msg.SerializeToString(deterministic=True), t_ns,
                               sequence.get(channel, 0))
            sequence[channel] = sequence.get(channel, 0) + 1
        writer.finish()
        out.flush()
        os.fsync(out.fileno())
