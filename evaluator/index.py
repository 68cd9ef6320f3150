"""`vptwin index`: a DuckDB catalogue of logs built from MCAP summaries, never from payloads.

What is read per file: the header (library, profile), the summary (schemas, channels, statistics, chunk
indexes), the `vptwin.episode` metadata record, and the message-index records after each chunk (log times
only), which give each channel's exact first/last log time without decompressing a chunk.

Refresh is incremental: a file whose size, mtime and fingerprint match its `files` row is skipped; a changed
one has all its rows replaced; rows of files that vanished from under an indexed directory are dropped.
All changes of one run are applied in one transaction, so a reader never sees half an index.
Tables and columns are defined in `schemas/tables.py` and described in docs/data.md.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import io
import json
import os
import struct
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import duckdb
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import MessageIndex

from evaluator.sql import connect
from replay.log import EpisodeLog, expand_logs, open_log
from replay.mcapio import READ_ERRORS, describe
from schemas import topics
from schemas.records import EpisodeMeta
from schemas.tables import CHANNELS, EPISODES, FILES, INDEX_TABLES, Table
from vptwin_rt.errors import LogFormatError, VPTwinError
from vptwin_rt.progress import progress_bar

FINGERPRINT_SPAN = 64 * 1024  # bytes hashed at each end of a file (the tail holds the MCAP summary)

TABLES: tuple[str, ...] = tuple(t.name for t in INDEX_TABLES)  # their columns: schemas.tables


def registry_kind(topic: str) -> str:
    """Which registry entry a topic string is (`foreign` when the registry does not know it)."""
    entry = topics.classify(topic)
    return "foreign" if entry is None else entry.kind


def log_kind(meta: EpisodeMeta, seed_ids: list[int], predictions: list[str]) -> str:
    """episode | rollouts | failure | predictions, from the topics present (see docs/data.md)."""
    if predictions:
        return "predictions"
    if seed_ids:
        return "failure" if (meta.failure_mode or meta.outcome == "failure") else "rollouts"
    return "episode"


def fingerprint(path: Path, size: int) -> str:
    """blake2b of the size and the first and last 64 KiB: cheap, and any rewrite changes the MCAP summary."""
    digest = hashlib.blake2b(digest_size=16)
    digest.update(struct.pack("<Q", size))
    with open(path, "rb") as f:
        digest.update(f.read(FINGERPRINT_SPAN))
        if size > FINGERPRINT_SPAN:
            f.seek(max(FINGERPRINT_SPAN, size - FINGERPRINT_SPAN))
            digest.update(f.read())
    return digest.hexdigest()


@dataclass
class FileRows:
    """Everything one file contributes to the index, {column: value} per row."""

    file: dict[str, Any]
    episode: dict[str, Any] | None
    channels: list[dict[str, Any]]
    note: str = ""  # e.g. "not a VPTwin log", printed but not an error


@dataclass
class IndexReport:
    db: str
    added: list[str] = field(default_factory=list)
    updated: list[str] = field(default_factory=list)
    unchanged: list[str] = field(default_factory=list)
    removed: list[str] = field(default_factory=list)
    bad: list[tuple[str, str]] = field(default_factory=list)  # (path, one-line reason)
    notes: list[tuple[str, str]] = field(default_factory=list)

    def counts(self) -> dict[str, int]:
        return {k: len(getattr(self, k)) for k in ("added", "updated", "unchanged", "removed", "bad")}

    def summary_line(self) -> str:
        return f"{self.db}: " + ", ".join(f"{n} {k}" for k, n in self.counts().items())

    def to_json(self) -> dict[str, Any]:
        return {
            "db": self.db,
            **{k: getattr(self, k) for k in ("added", "updated", "unchanged", "removed")},
            "bad": [{"path": p, "error": e} for p, e in self.bad],
            "notes": [{"path": p, "note": n} for p, n in self.notes],
            "counts": self.counts(),
        }


def _channel_times(path: Path, chunk_indexes: list) -> dict[int, tuple[int, int, int]]:
    """channel id -> (count, first log time, last log time) from the message-index records after each chunk.

    The chunk indexes were checked against the file when it was opened, so each block lies inside the file.
    """
    times: dict[int, tuple[int, int, int]] = {}
    with open(path, "rb") as f:
        for chunk in chunk_indexes:
            if not chunk.message_index_length:
                continue
            f.seek(chunk.chunk_start_offset + chunk.chunk_length)
            block = f.read(chunk.message_index_length)
            stream = ReadDataStream(io.BytesIO(block))
            try:
                while stream.count + 9 <= len(block):
                    opcode, length = stream.read1(), stream.read8()
                    if opcode != Opcode.MESSAGE_INDEX or length > len(block) - stream.count:
                        raise LogFormatError(f"{path}: message index after the chunk at byte "
                                             f"{chunk.chunk_start_offset} is corrupt (record at byte "
                                             f"{chunk.chunk_start_offset + chunk.chunk_length + stream.count - 9})")
                    start = stream.count
                    record = MessageIndex.read(stream)
                    if stream.count - start < length:  # padding a later format version may add
                        stream.read(length - (stream.count - start))
                    log_times = [t for t, _ in record.records]
                    if not log_times:
                        continue
                    count, first, last = times.get(record.channel_id, (0, log_times[0], log_times[0]))
                    times[record.channel_id] = (count + len(log_times), min(first, min(log_times)),
                                                max(last, max(log_times)))
            except READ_ERRORS as exc:
                raise LogFormatError(f"{path}: message index after the chunk at byte {chunk.chunk_start_offset} "
                                     f"is truncated or corrupt ({describe(exc)})") from exc
    return times


def _chunk_bounds(chunk_indexes: list) -> dict[int, tuple[int, int]]:
    """Fallback when a writer skipped message indexes: the time span of the chunks holding each channel."""
    bounds: dict[int, tuple[int, int]] = {}
    for chunk in chunk_indexes:
        for channel_id in chunk.message_index_offsets:
            lo, hi = bounds.get(channel_id, (chunk.message_start_time, chunk.message_end_time))
            bounds[channel_id] = (min(lo, chunk.message_start_time), max(hi, chunk.message_end_time))
    return bounds


def read_file_rows(path: Path, size: int, mtime_ns: int, print_: str, indexed_at: dt.datetime) -> FileRows:
    """Rows for one file from its summary and metadata; raises LogFormatError for an unreadable file."""
    with open_log(path, require_meta=False) as log:
        header = log.header
        summary = log.summary
        stats = summary.statistics
        chunk_indexes = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
        times = _channel_times(path, chunk_indexes)
        bounds = {} if times else _chunk_bounds(chunk_indexes)
        channel_rows = []
        for channel in sorted(summary.channels.values(), key=lambda c: c.topic):
            schema = summary.schemas.get(channel.schema_id) if channel.schema_id else None
            if stats is not None:
                count = int(stats.channel_message_counts.get(channel.id, 0))
            else:
                count = times.get(channel.id, (0, 0, 0))[0]
            first, last = times[channel.id][1:] if channel.id in times else bounds.get(channel.id, (None, None))
            channel_rows.append({
                "path": str(path), "topic": channel.topic, "schema": schema.name if schema else "",
                "schema_encoding": schema.encoding if schema else "", "message_encoding": channel.message_encoding,
                "message_count": count, "first_ns": first, "last_ns": last,
                "metadata": json.dumps(dict(channel.metadata), sort_keys=True),
                "registry_kind": registry_kind(channel.topic), "seed": topics.seed_of(channel.topic),
                "prediction": topics.prediction_name_of(channel.topic),
            })
        message_count = int(stats.message_count) if stats is not None else sum(r["message_count"]
                                                                               for r in channel_rows)
        starts = [r["first_ns"] for r in channel_rows if r["first_ns"] is not None]
        ends = [r["last_ns"] for r in channel_rows if r["last_ns"] is not None]
        start_ns = int(stats.message_start_time) if stats is not None and message_count else min(starts, default=None)
        end_ns = int(stats.message_end_time) if stats is not None and message_count else max(ends, default=None)
        is_vptwin = log.meta_record is not None
        file_row = {
            "path": str(path), "size": size, "mtime_ns": mtime_ns, "fingerprint": print_, "indexed_at": indexed_at,
            "library": header[0], "profile": header[1], "message_count": message_count,
            "channel_count": len(channel_rows), "chunk_count": len(chunk_indexes), "start_ns": start_ns,
            "end_ns": end_ns, "is_vptwin": is_vptwin,
        }
        if not is_vptwin:
            return FileRows(
                file_row,
                None,
                channel_rows,
                note="not a VPTwin log (no 'vptwin.episode' metadata): indexed in files/channels only",
            )
        return FileRows(file_row, _episode_row(log, path, channel_rows), channel_rows)


def _episode_row(log: EpisodeLog, path: Path, channel_rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The metadata's wire fields (a prediction log's `seed` is its evaluation seed) and what the summary tells."""
    meta = log.meta  # raises LogFormatError on malformed metadata
    seed_ids = log.seed_ids()
    predictions = log.prediction_names()
    camera = {r["topic"]: r for r in channel_rows}.get(topics.CAMERA.name)
    n_frames = camera["message_count"] if camera else 0
    if camera and n_frames and camera["first_ns"] is not None:
        # first to last frame plus one frame period: n_frames / fps for a regular log
        duration_s = (camera["last_ns"] - camera["first_ns"]) / 1e9 + (1.0 / meta.fps if meta.fps > 0 else 0.0)
    else:
        duration_s = 0.0
    wire = meta.to_wire()
    return {"path": str(path), **wire, "provenance": json.dumps(wire["provenance"], sort_keys=True),
            "kind": log_kind(meta, seed_ids, predictions), "n_frames": n_frames, "n_seeds": len(seed_ids),
            "seed_ids": seed_ids, "predictions": predictions, "duration_s": duration_s}


def _ensure_tables(con: duckdb.DuckDBPyConnection) -> None:
    for table in INDEX_TABLES:
        con.execute(table.ddl())


def _delete(con: duckdb.DuckDBPyConnection, paths: Iterable[str]) -> None:
    paths = list(paths)
    if not paths:
        return
    for table in TABLES:
        con.execute(f"DELETE FROM {table} WHERE list_contains(?, path)", [paths])


def _append(con: duckdb.DuckDBPyConnection, table: Table, rows: list[dict[str, Any]]) -> None:
    if not rows:
        return
    appender = con.appender(table.name, columns=list(table.names))
    appender.append_rows([table.row(r) for r in rows])
    appender.flush()


def index_logs(inputs: Iterable[str | os.PathLike], db: str | os.PathLike, *, progress: bool = True) -> IndexReport:
    """Build or refresh the index in `db` from log files and directories (their *.mcap, recursively)."""
    inputs = [Path(p) for p in inputs]
    roots = [p.resolve() for p in inputs if p.is_dir()]
    candidates = [p.resolve() for p in expand_logs(inputs)]
    report = IndexReport(db=str(db))
    con = connect(db, read_only=False)
    try:
        _ensure_tables(con)
        known = {
            path: (size, mtime, fp)
            for path, size, mtime, fp in con.execute("SELECT path, size, mtime_ns, fingerprint FROM files").fetchall()
        }
        indexed_at = dt.datetime.now(dt.UTC).replace(tzinfo=None)
        fresh: list[FileRows] = []
        stale: list[str] = []  # paths whose rows go (changed, bad, or gone)
        for path in progress_bar(candidates, desc="index", unit="file", disable=not progress, leave=False):
            key = str(path)
            try:
                if not path.is_file():
                    raise LogFormatError(f"{path}: no such file")
                stat = path.stat()
                print_ = fingerprint(path, stat.st_size)
                if known.get(key) == (stat.st_size, stat.st_mtime_ns, print_):
                    report.unchanged.append(key)
                    continue
                rows = read_file_rows(path, stat.st_size, stat.st_mtime_ns, print_, indexed_at)
            except (VPTwinError, OSError) as exc:
                report.bad.append((key, str(exc) if isinstance(exc, VPTwinError) else f"{path}: {exc}"))
                if key in known:
                    stale.append(key)
                continue
            if rows.note:
                report.notes.append((key, rows.note))
            (report.updated if key in known else report.added).append(key)
            if key in known:
                stale.append(key)
            fresh.append(rows)
        seen = {str(p) for p in candidates}
        for key in known:
            if key not in seen and any(Path(key).is_relative_to(root) for root in roots) and not Path(key).exists():
                report.removed.append(key)
                stale.append(key)
        con.execute("BEGIN TRANSACTION")
        try:
            _delete(con, stale)
            _append(con, FILES, [r.file for r in fresh])
            _append(con, EPISODES, [r.episode for r in fresh if r.episode is not None])
            _append(con, CHANNELS, [c for r in fresh for c in r.channels])
            con.execute("COMMIT")
        except duckdb.Error as exc:
            con.execute("ROLLBACK")
            raise VPTwinError(f"{db}: index update failed and was rolled back: {exc}") from None
    finally:
        con.close()
    return report
