"""`vptwin log validate`: every message against its schema, and the log's invariants.

Each problem is one `Problem` (file, topic, message index, what was expected). Checks:
required metadata; channel schemas match the topic registry; every payload decodes; 14 finite joint values
on action/joint-state channels; per-channel monotonic log times; one frame size and rgb8 encoding across all
image channels; seed channels carry their rollout parameters and are time-aligned with the real frames;
prediction channels carry their model info; every `/bus/gap` record (messages a bus recording did not
receive, a publisher restarted mid-episode) is reported.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from replay.log import EpisodeLog
from schemas import messages as m
from schemas import topics
from schemas.codec import decode, image_array, joint_vector
from schemas.errors import LogFormatError, SchemaError

MAX_PER_CHECK = 10  # problems printed per (topic, check) before summarising the rest


@dataclass(frozen=True)
class Problem:
    path: Path
    topic: str  # "" for file-level problems
    index: int | None  # message index within the channel (its sequence), None for channel/file level
    message: str

    def __str__(self) -> str:
        where = str(self.path)
        if self.topic:
            where += f": {self.topic}"
        if self.index is not None:
            where += f" message {self.index}"
        return f"{where}: {self.message}"


class _Collector:
    def __init__(self, path: Path) -> None:
        self.path = path
        self.problems: list[Problem] = []
        self._counts: dict[tuple[str, str], int] = defaultdict(int)

    def add(self, topic: str, index: int | None, message: str, check: str = "") -> None:
        key = (topic, check or message)
        self._counts[key] += 1
        if self._counts[key] <= MAX_PER_CHECK:
            self.problems.append(Problem(self.path, topic, index, message))

    def finish(self) -> list[Problem]:
        for (topic, check), count in self._counts.items():
            if count > MAX_PER_CHECK:
                self.problems.append(Problem(self.path, topic, None,
                                             f"... and {count - MAX_PER_CHECK} more like '{check}'"))
        return self.problems


def validate(path: str | Path) -> list[Problem]:
    """All problems of one log (empty list: valid)."""
    path = Path(path)
    out = _Collector(path)
    try:
        log = EpisodeLog(path, require_meta=True)
    except LogFormatError as exc:
        return [Problem(path, "", None, str(exc).removeprefix(f"{path}: "))]
    with log:
        try:
            _check(log, out)
        except LogFormatError as exc:  # damaged bytes (the reader names the offset); a bug in a check is not one
            out.add("", None, str(exc).removeprefix(f"{path}: "))
    return out.finish()


def _check(log: EpisodeLog, out: _Collector) -> None:
    meta = log.meta
    for phrase in meta.problems():
        out.add("", None, f"metadata: {phrase}")
    if topics.EPISODE_META.name not in log.channels:
        out.add(topics.EPISODE_META.name, None, "missing channel (episode metadata message)")

    known: dict[str, topics.Topic] = {}
    for name in log.channels:
        topic = topics.classify(name)
        if topic is None:
            continue  # foreign extra channels are allowed; we do not interpret them
        schema = log.schema_name(name)
        if schema != topic.schema_name:
            out.add(name, None, f"schema {schema!r}, expected {topic.schema_name}")
            continue
        if log.channels[name].message_encoding != "protobuf":
            out.add(name, None, f"message encoding {log.channels[name].message_encoding!r}, expected protobuf")
            continue
        known[name] = topic

    if not meta.source_episode:  # derived logs (rollouts, predictions) may reference the real frames instead
        for required in (topics.CAMERA, topics.ACTION):
            if required.name not in log.channels:
                out.add(required.name, None, "missing channel (required in an episode log)")

    times: dict[str, list[int]] = defaultdict(list)
    frame_size: tuple[int, int] | None = None
    frame_size_topic = ""
    for name, topic in known.items():
        last_time = -1
        index = -1
        for schema, _channel, message in log.raw_messages([name], log_time_order=False):
            index += 1
            idx = message.sequence if message.sequence else index
            if message.log_time < last_time:
                out.add(name, idx, f"log time {message.log_time} ns goes back from {last_time} ns",
                        "log times not monotonic")
            last_time = max(last_time, message.log_time)
            times[name].append(message.log_time)
            try:
                msg = decode(topic.schema_name, message.data, name)
                if topic.schema is m.RawImage:
                    img = image_array(msg, name)
                    if frame_size is None:
                        frame_size, frame_size_topic = img.shape[:2], name
                    elif img.shape[:2] != frame_size:
                        out.add(name, idx, f"frame is {img.shape[1]}x{img.shape[0]}, expected "
                                f"{frame_size[1]}x{frame_size[0]} like {frame_size_topic}", "frame size")
                elif topic.schema is m.JointStates:
                    vec = joint_vector(msg, name)
                    if not np.all(np.isfinite(vec)):
                        out.add(name, idx, f"expected {topics.ACTION_DIM} finite values, got non-finite "
                                f"{', '.join(n for n, v in zip(topics.JOINT_NAMES, vec) if not math.isfinite(v))}",
                                "non-finite joint values")
                    names = [j.name for j in msg.joints]
                    if names != list(topics.JOINT_NAMES):
                        out.add(name, idx, f"joint names {names[:3]}..., expected {list(topics.JOINT_NAMES[:3])}...",
                                "joint names")
                elif topic.schema is m.FrameTransforms:
                    for tf in msg.transforms:
                        vals = (tf.translation.x, tf.translation.y, tf.translation.z, tf.rotation.w)
                        if not all(math.isfinite(v) for v in vals):
                            out.add(name, idx, f"non-finite pose of {tf.child_frame_id}", "non-finite pose")
            except SchemaError as exc:
                out.add(name, idx, str(exc).removeprefix(f"{name}: "), f"{schema.name} decode")

    if meta.width and meta.height and frame_size and frame_size != (meta.height, meta.width):
        out.add("", None, f"metadata says {meta.width}x{meta.height} frames, channels hold "
                f"{frame_size[1]}x{frame_size[0]}")

    real_times = times.get(topics.CAMERA.name)
    if real_times is not None and topics.ACTION.name in times and times[topics.ACTION.name] != real_times:
        out.add(topics.ACTION.name, None,
                f"{len(times[topics.ACTION.name])} actions not at the {len(real_times)} camera frame times "
                f"(expected one action per frame)")
    for k in log.seed_ids():
        cam = topics.seed_camera(k).name
        if topics.seed_rollout(k).name not in log.channels:
            out.add(cam, None, f"seed {k} has no {topics.seed_rollout(k).name} channel (its sampled parameters)")
        reference = real_times if real_times is not None else times.get(topics.seed_camera(log.seed_ids()[0]).name)
        if reference is not None and times.get(cam) != reference:
            got = times.get(cam, [])
            extra = sorted(set(got) - set(reference))[:1]
            missing = sorted(set(reference) - set(got))[:1]
            detail = f"first unmatched time {extra[0]} ns" if extra else (
                f"first missing time {missing[0]} ns" if missing else "different order")
            what = "real camera frames" if real_times is not None else "the first seed"
            out.add(cam, None, f"{len(got)} frames not time-aligned with the {len(reference)} {what} ({detail})")
    for name in log.prediction_names():
        if topics.prediction_info(name).name not in log.channels:
            out.add(topics.prediction_camera(name).name, None, "prediction has no info channel (model id, hash)")
    if topics.BUS_GAP.name in known:
        for index, (_, gap) in enumerate(log.records(topics.BUS_GAP)):
            out.add(topics.BUS_GAP.name, index, describe_gap(gap), "bus gap")


def describe_gap(gap: m.BusGap) -> str:
    """One phrase for a recorded bus gap (shared by `log validate` and `log info`)."""
    if gap.restarted:
        what = f"publisher {gap.publisher_id!r} restarted mid-episode (last seen seq {gap.last_seen_seq})"
    else:
        what = f"publisher {gap.publisher_id!r}"
    lost = (f"seq {gap.first_missing_seq}..{gap.last_missing_seq} not received ({gap.missing} message(s))"
            if gap.missing else "none of the restarted publisher's messages missing")
    return f"{gap.topic}: {what}: {lost}"


def validate_many(paths: list[Path]) -> tuple[int, list[Problem]]:
    problems: list[Problem] = []
    for path in paths:
        problems.extend(validate(path))
    return len(paths), problems
