"""Reading VPTwin logs: typed decoding to numpy, seek by time and topic, aligned training/replay windows.

`open_log(path)` checks the file is a finished VPTwin MCAP and raises `LogFormatError` with one clear line
otherwise (empty, random bytes, truncated, foreign). Decoding never needs our code to be told the schema: the
message class comes from each channel's schema name through the topic registry.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
from google.protobuf.message import Message

from replay.mcapio import MCAP_MAGIC, READ_ERRORS, BoundedReader, describe
from schemas import codec, topics
from schemas import messages as m
from schemas.codec import decode, image_array, joint_vector  # noqa: F401  (re-exported: replay.log's readers)
from schemas.errors import LogFormatError, SchemaError
from schemas.records import METADATA_RECORD, UNLABELLED, EpisodeMeta, OutcomeLabel, SeedParams, label_for


def check_mcap_file(path: Path) -> None:
    """Raise LogFormatError unless `path` looks like a finished MCAP file (cheap checks only)."""
    if not path.exists():
        raise LogFormatError(f"{path}: no such file")
    if path.is_dir():
        raise LogFormatError(f"{path}: is a directory, expected an .mcap file")
    size = path.stat().st_size
    if size == 0:
        raise LogFormatError(f"{path}: empty file, expected an MCAP log")
    with open(path, "rb") as f:
        head = f.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC:
            raise LogFormatError(f"{path}: not an MCAP file (bad magic bytes)")
        f.seek(max(0, size - len(MCAP_MAGIC)))
        if size < 2 * len(MCAP_MAGIC) or f.read() != MCAP_MAGIC:
            raise LogFormatError(f"{path}: truncated or unfinished MCAP (no footer); "
                                 f"try `vptwin log recover {path} OUT.mcap`")


@dataclass
class Window:
    """H aligned frames starting at frame index `start`: what training and replay consume."""

    start: int
    t_ns: np.ndarray  # (H,) int64
    frames: np.ndarray  # (H, h, w, 3) uint8
    actions: np.ndarray  # (H, 14) float32
    seed_frames: np.ndarray | None  # (K, H, h, w, 3) uint8, K = number of seeds, or None
    seed_ids: list[int]


class EpisodeLog:
    """One VPTwin log opened for reading. Cheap to open: payloads are decoded on demand."""

    def __init__(self, path: str | os.PathLike, *, require_meta: bool = True) -> None:
        self.path = Path(path)
        check_mcap_file(self.path)
        self._file = open(self.path, "rb")
        try:
            self._reader = BoundedReader(self._file)
            self.summary = self._reader.get_summary()
        except (*READ_ERRORS, OSError) as exc:
            self._file.close()
            raise LogFormatError(f"{self.path}: unreadable MCAP summary ({describe(exc)}); "
                                 f"try `vptwin log recover {self.path} OUT.mcap`") from exc
        if self.summary is None:
            self._file.close()
            raise LogFormatError(f"{self.path}: MCAP has no summary section; try `vptwin log recover`")
        self.meta_record: dict[str, str] | None = None
        try:
            for record in self._reader.iter_metadata():
                if record.name == METADATA_RECORD:
                    self.meta_record = dict(record.metadata)
        except READ_ERRORS as exc:
            self._file.close()
            raise LogFormatError(f"{self.path}: unreadable metadata records ({describe(exc)})") from exc
        if require_meta and self.meta_record is None:
            self._file.close()
            raise LogFormatError(f"{self.path}: no '{METADATA_RECORD}' metadata: not a VPTwin log (foreign MCAP?)")

    # -- summary-level facts (no payload decoding) ---------------------------------------------------------
    @cached_property
    def meta(self) -> EpisodeMeta:
        if self.meta_record is None:
            raise LogFormatError(f"{self.path}: no '{METADATA_RECORD}' metadata")
        try:
            return EpisodeMeta.from_strings(self.meta_record)
        except SchemaError as exc:
            raise LogFormatError(f"{self.path}: malformed episode metadata ({exc})") from exc

    @cached_property
    def channels(self) -> dict[str, Any]:
        """topic -> mcap Channel record."""
        return {ch.topic: ch for ch in self.summary.channels.values()}

    def schema_name(self, topic: str) -> str:
        ch = self.channels[topic]
        return self.summary.schemas[ch.schema_id].name if ch.schema_id else ""

    def message_count(self, topic: str) -> int:
        ch = self.channels.get(topic)
        stats = self.summary.statistics
        if ch is None or stats is None:
            return 0
        return int(stats.channel_message_counts.get(ch.id, 0))

    @property
    def topic_names(self) -> list[str]:
        return sorted(self.channels)

    def seed_ids(self) -> list[int]:
        return sorted(k for k in (topics.seed_of(t) for t in self.channels if t.endswith("/image")) if k is not None)

    def prediction_names(self) -> list[str]:
        return sorted({n for t in self.channels if (n := topics.prediction_name_of(t))})

    @cached_property
    def header(self) -> tuple[str, str]:
        """(library, profile) named in the MCAP header."""
        try:
            header = self._reader.get_header()
        except READ_ERRORS as exc:
            raise LogFormatError(f"{self.path}: unreadable MCAP header ({describe(exc)})") from exc
        return header.library, header.profile

    @property
    def library(self) -> str:
        """The writer library named in the MCAP header."""
        return self.header[0]

    def _damaged(self, exc: BaseException) -> LogFormatError:
        """A read error as one line naming the chunk (or byte) where the reader was when it failed."""
        pos = self._reader.position()
        where = next((f"in the chunk at byte {c.chunk_start_offset}" for c in self.summary.chunk_indexes
                      if c.chunk_start_offset < pos <= c.chunk_start_offset + c.chunk_length), f"near byte {pos}")
        return LogFormatError(f"{self.path}: damaged data {where}: {describe(exc)}; "
                              f"try `vptwin log recover {self.path} OUT.mcap`")

    def raw_messages(self, topic_names: Iterable[str], *, log_time_order: bool = True):
        """Undecoded (schema, channel, message) records, for tools that forward or check payloads as they are."""
        wanted = [t for t in topic_names if t in self.channels]
        if not wanted:
            return
        try:
            yield from self._reader.iter_messages(topics=wanted, log_time_order=log_time_order)
        except READ_ERRORS as exc:
            raise self._damaged(exc) from exc

    def attachments(self) -> dict[str, bytes]:
        try:
            return {a.name: a.data for a in self._reader.iter_attachments()}
        except READ_ERRORS as exc:
            raise self._damaged(exc) from exc

    # -- decoding -----------------------------------------------------------------------------------------
    def messages(self, topic_names: Iterable[str], *, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[tuple[str, int, Message]]:
        """(topic, log_time, decoded message) in log-time order; the time window is [start_ns, end_ns)."""
        try:
            for schema, channel, message in self._iter(topic_names, start_ns, end_ns):
                where = f"{self.path}: {channel.topic} message {message.sequence}"
                yield channel.topic, message.log_time, decode(schema.name if schema else "", message.data, where)
        except READ_ERRORS as exc:
            raise self._damaged(exc) from exc

    def _iter(self, topic_names: Iterable[str], start_ns: int | None = None, end_ns: int | None = None):
        """The reader's (schema, channel, message) records of the topics this log has, in log-time order; the
        time window is [start_ns, end_ns). Read errors are the caller's to turn into `_damaged`."""
        wanted = [t for t in topic_names if t in self.channels]
        if not wanted:
            return iter(())
        kwargs: dict[str, int] = {}
        if start_ns is not None:
            kwargs["starting_at"] = int(start_ns)
        if end_ns is not None:
            kwargs["ending_before"] = int(end_ns)
        return self._reader.iter_messages(topics=wanted, **kwargs)

    def _require(self, topic: str) -> None:
        if topic not in self.channels:
            raise SchemaError(f"{self.path}: missing channel {topic}")

    def images(self, topic: str) -> tuple[np.ndarray, np.ndarray]:
        """(t_ns (N,), frames (N,H,W,3) uint8) of any image topic."""
        self._require(topic)
        times, frames = [], []
        where = f"{self.path}: {topic}"
        try:  # messages() and image_array() in one loop, each payload decoded in place as it comes
            for schema, _, t, sequence, payload in self._reader.iter_payloads([topic]):
                msg = decode(schema.name if schema else "", payload, f"{where} message {sequence}")
                frames.append(image_array(msg, f"{where} at {t}"))
                times.append(t)
        except READ_ERRORS as exc:
            raise self._damaged(exc) from exc
        if not frames:
            return np.zeros(0, np.int64), np.zeros((0, self.meta.height, self.meta.width, 3), np.uint8)
        return np.asarray(times, np.int64), np.stack(frames)

    def frames(self) -> tuple[np.ndarray, np.ndarray]:
        return self.images(topics.CAMERA.name)

    def _vectors(self, topic: str) -> tuple[np.ndarray, np.ndarray]:
        self._require(topic)
        times, values = [], []
        for _, t, msg in self.messages([topic]):
            values.append(joint_vector(msg, f"{self.path}: {topic} at {t}"))
            times.append(t)
        return np.asarray(times, np.int64), np.asarray(values, np.float32).reshape(-1, topics.ACTION_DIM)

    def actions(self) -> tuple[np.ndarray, np.ndarray]:
        return self._vectors(topics.ACTION.name)

    def joint_states(self) -> tuple[np.ndarray, np.ndarray]:
        return self._vectors(topics.JOINT_STATE.name)

    def object_poses(self, seed: int | None = None) -> tuple[np.ndarray, list[str], np.ndarray, np.ndarray]:
        """(t_ns (N,), names, positions (N,n,3), quats wxyz (N,n,4))."""
        topic = topics.OBJECT_POSES.name if seed is None else topics.seed_object_poses(seed).name
        self._require(topic)
        times, names, pos, quat = [], None, [], []
        for _, t, msg in self.messages([topic]):
            step_names, step_pos, step_quat = codec.pose_lists(msg)
            names = names or step_names
            if step_names != names:
                raise SchemaError(f"{self.path}: {topic} at {t}: objects {step_names} differ from {names}")
            pos.append(step_pos)
            quat.append(step_quat)
            times.append(t)
        n = len(names or [])
        return (np.asarray(times, np.int64), list(names or []), np.asarray(pos, np.float64).reshape(-1, n, 3),
                np.asarray(quat, np.float64).reshape(-1, n, 4))

    def seed_frames(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        return self.images(topics.seed_camera(k).name)

    def seed_params(self, k: int) -> SeedParams:
        topic = topics.seed_rollout(k).name
        self._require(topic)
        for _, _, msg in self.messages([topic]):
            return SeedParams.from_proto(msg)
        raise SchemaError(f"{self.path}: {topic} has no message")

    def prediction_frames(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        return self.images(topics.prediction_camera(name).name)

    def prediction_info(self, name: str) -> m.PredictionInfo:
        topic = topics.prediction_info(name).name
        self._require(topic)
        for _, _, msg in self.messages([topic]):
            return msg
        raise SchemaError(f"{self.path}: {topic} has no message")

    def records(self, topic: topics.Topic) -> list[tuple[int, Message]]:
        """All typed records of a (non-image) topic: plans, verdicts, trial outcomes..."""
        return [(t, msg) for _, t, msg in self.messages([topic.name])]

    def labels(self) -> list[OutcomeLabel]:
        """The outcome labels of the log (`/episode/label`), in the order they were made."""
        if topics.OUTCOME_LABEL.name not in self.channels:
            return []
        return [OutcomeLabel.from_proto(msg) for _, msg in self.records(topics.OUTCOME_LABEL)]

    def trial_outcomes(self) -> list[tuple[int, m.TrialOutcome]]:
        """(t_ns, outcome) of every planning trial in the log, or SchemaError: at least one, each with its own
        non-empty trial_id. The one reader of trial outcomes (eval's critic tables, `vptwin plan --critic`). An
        outcome nobody measured (failure mode `unlabelled`: a real rig) reads as its label says, where it has
        one; without one it stays `unlabelled`, for the caller to leave out of any score."""
        labels = self.labels()
        records = [(t, _labelled(msg, labels)) for t, msg in self.records(topics.TRIAL_OUTCOME)]
        if not records:
            raise SchemaError(f"{self.path}: no {topics.TRIAL_OUTCOME.name} record (not a finished planning trial)")
        seen: set[str] = set()
        for t_ns, msg in records:
            if not msg.trial_id:
                raise SchemaError(f"{self.path}: {topics.TRIAL_OUTCOME.name} record at {t_ns} ns has no trial_id")
            if msg.trial_id in seen:
                raise SchemaError(f"{self.path}: trial {msg.trial_id!r} has more than one "
                                  f"{topics.TRIAL_OUTCOME.name} record")
            seen.add(msg.trial_id)
        return records

    def frame_at(self, t_ns: int, topic: str = topics.CAMERA.name) -> tuple[int, np.ndarray]:
        """Seek: the first frame of `topic` at or after t_ns."""
        self._require(topic)
        for _, t, msg in self.messages([topic], start_ns=t_ns):
            return t, image_array(msg, f"{self.path}: {topic} at {t}")
        raise SchemaError(f"{self.path}: {topic} has no frame at or after {t_ns} ns")

    def frames_and_actions(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t_ns (N,), frames (N,H,W,3) uint8, actions (N,14) float32): one action at each frame's time, or
        SchemaError. The one reader of aligned frames and actions (training, replay, the rollout bank)."""
        t, frames = self.frames()
        ta, actions = self.actions()
        if not np.array_equal(t, ta):
            raise SchemaError(f"{self.path}: {len(ta)} action times are not aligned with the {len(t)} camera "
                              "frames (expected one action per frame, at its time)")
        return t, frames, actions

    def windows(self, length: int, stride: int = 1, *, seeds: bool = True,
                seed_ids: list[int] | None = None) -> Iterator[Window]:
        """Aligned (frames, actions, seed frames) windows of `length` frames, every `stride` frames."""
        t, frames, actions = self.frames_and_actions()
        seed_list = (seed_ids if seed_ids is not None else self.seed_ids()) if seeds else []
        seed_stack = None
        if seed_list:
            clips = []
            for k in seed_list:
                ts, clip = self.seed_frames(k)
                if not np.array_equal(ts, t):
                    raise SchemaError(f"{self.path}: seed {k} frames are not time-aligned with camera frames")
                clips.append(clip)
            seed_stack = np.stack(clips)
        for start in range(0, len(t) - length + 1, stride):
            sl = slice(start, start + length)
            yield Window(start, t[sl], frames[sl], actions[sl],
                         None if seed_stack is None else seed_stack[:, sl], list(seed_list))

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> EpisodeLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _labelled(outcome: m.TrialOutcome, labels: list[OutcomeLabel]) -> m.TrialOutcome:
    label = label_for(labels, outcome.trial_id) if outcome.failure_mode == UNLABELLED else None
    return outcome if label is None else label.apply(outcome)


def open_log(path: str | os.PathLike, *, require_meta: bool = True) -> EpisodeLog:
    return EpisodeLog(path, require_meta=require_meta)


def expand_logs(paths: Iterable[str | os.PathLike], pattern: str = "*.mcap") -> list[Path]:
    """Files given directly plus every `pattern` file under given directories, sorted, no duplicates."""
    found: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found.extend(sorted(p.rglob(pattern)))
        else:
            found.append(p)
    seen, unique = set(), []
    for p in found:
        key = p.resolve()
        if key not in seen:
            seen.add(key)
            unique.append(p)
    return unique


def iter_episodes(paths: Iterable[str | os.PathLike]) -> Iterator[EpisodeLog]:
    for path in expand_logs(paths):
        with open_log(path) as log:
            yield log
