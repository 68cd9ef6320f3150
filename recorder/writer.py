"""Crash-safe episode writer: one typed MCAP log per episode.

* zstd chunks of 128 KiB, so a random frame lookup decompresses little and a crash loses at most one chunk;
* per-channel sequence numbers and per-channel monotonic log times (checked on write);
* written under `<name>.partial` and renamed when finished; SIGINT/SIGTERM (see `recorder.signals`) unwind
  through `close()`, so an interrupted live recording is still a valid file holding what was recorded;
  a derived log (`derived=True`: predictions, rollout banks, failure episodes) is only complete when its job
  finished, so an interrupt leaves it as `<name>.partial` and a resumed job redoes it;
* the episode metadata is written at close (outcome is often known only then) both as a typed message on
  `/episode/meta` and as an MCAP metadata record, so `vptwin index` can read it from the summary alone.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
from google.protobuf.message import Message
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from recorder.signals import critical
from schemas import codec, topics
from schemas import messages as m
from schemas.artifacts import PARTIAL_SUFFIX, partial_path  # noqa: F401  (re-exported: recorder.partial_path)
from schemas.codec import encode_joint_states  # noqa: F401  (re-exported: recorder.writer.encode_joint_states)
from schemas.errors import SchemaError, VPTwinError
from schemas.records import INTERRUPTED_KEY, METADATA_RECORD, START_METADATA_RECORD, EpisodeMeta, SeedParams

CHUNK_SIZE = 128 * 1024
LIBRARY = "vptwin-rt/0.1"
PROFILE = "vptwin"


class EpisodeWriter:
    """Write one episode. Use as a context manager; `meta` may be edited until `close()`."""

    def __init__(self, path: str | os.PathLike, meta: EpisodeMeta, *, chunk_size: int = CHUNK_SIZE,
                 overwrite: bool = False, derived: bool = False) -> None:
        self.path = Path(path)
        self.meta = meta
        self.derived = derived  # published only by a clean exit (an interrupt leaves it .partial)
        if self.path.exists() and not overwrite:
            raise VPTwinError(f"{self.path}: already exists (pass overwrite=True / --overwrite to replace it)")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = partial_path(self.path)
        self._file = open(self._tmp, "wb")
        self._writer = Writer(self._file, compression=CompressionType.ZSTD, chunk_size=chunk_size)
        self._writer.start(profile=PROFILE, library=LIBRARY)
        # What is known at the start, so `vptwin log recover` can rebuild the metadata after a crash.
        self._writer.add_metadata(START_METADATA_RECORD, meta.to_strings())
        self._schema_ids: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: dict[str, int] = {}
        self._last_time: dict[str, int] = {}
        self._frame_shape: tuple[int, int] | None = None
        self._first_time: int | None = None
        self._closed = False

    # -- typed helpers -------------------------------------------------------------------------------------
    def add_step(self, t_ns: int, *, frame: np.ndarray, action: np.ndarray, joint_state: np.ndarray | None = None,
                 object_poses: tuple[list[str], np.ndarray, np.ndarray] | None = None) -> None:
        """One control step: everything recorded at frame time t_ns, written as a unit (an interrupt never
        leaves a frame without its action)."""
        with critical():
            self.add_frame(t_ns, frame)
            self.add_action(t_ns, action)
            if joint_state is not None:
                self.add_joint_state(t_ns, joint_state)
            if object_poses is not None:
                self.add_object_poses(t_ns, *object_poses)

    def add_frame(self, t_ns: int, rgb: np.ndarray) -> None:
        """A real camera frame (HxWx3 uint8)."""
        self.add_image(topics.CAMERA, t_ns, rgb)

    def add_action(self, t_ns: int, action: np.ndarray) -> None:
        self._write_bytes(topics.ACTION, t_ns, codec.encode_joint_states(t_ns, action, topics.ACTION.name))

    def add_joint_state(self, t_ns: int, q: np.ndarray) -> None:
        self._write_bytes(topics.JOINT_STATE, t_ns, codec.encode_joint_states(t_ns, q, topics.JOINT_STATE.name))

    def add_object_poses(self, t_ns: int, names: list[str], positions: np.ndarray, quats_wxyz: np.ndarray,
                         *, seed: int | None = None) -> None:
        topic = topics.OBJECT_POSES if seed is None else topics.seed_object_poses(seed)
        self._write(topic, t_ns, codec.frame_transforms(t_ns, names, positions, quats_wxyz, topic.name))

    def add_seed_frame(self, k: int, t_ns: int, rgb: np.ndarray, params: SeedParams | None = None) -> None:
        """A frame of simulation rollout seed k; pass `params` with the seed's first frame."""
        topic = topics.seed_camera(k)
        if topic.name not in self._channels:
            if params is None:
                raise SchemaError(f"{topic.name}: the first frame of seed {k} must carry its SeedParams")
            if params.seed != k:
                raise SchemaError(f"{topic.name}: SeedParams.seed is {params.seed}, expected {k}")
            info = json.dumps({"physics": params.physics, "perturbation_axis": params.perturbation_axis,
                               "perturbation_mm": params.perturbation_mm, "setting": params.setting},
                              sort_keys=True)
            self._channel(topic, {"seed": str(k), "params": info})
            self._write(topics.seed_rollout(k), t_ns, params.to_proto(t_ns))
        self.add_image(topic, t_ns, rgb)

    def add_prediction_frame(self, name: str, t_ns: int, rgb: np.ndarray,
                             info: m.PredictionInfo | None = None) -> None:
        """A frame predicted by model run `name`; pass `info` with the first frame."""
        topic = topics.prediction_camera(name)
        if topic.name not in self._channels:
            if info is None:
                raise SchemaError(f"{topic.name}: the first predicted frame must carry its PredictionInfo")
            self._channel(topic, {"model_id": info.model_id, "checkpoint_hash": info.checkpoint_hash})
            info.timestamp.FromNanoseconds(int(t_ns))
            self._write(topics.prediction_info(name), t_ns, info)
        self.add_image(topic, t_ns, rgb)

    def add_image(self, topic: topics.Topic, t_ns: int, rgb: np.ndarray, frame_id: str = "third_view") -> None:
        rgb = codec.check_rgb8(rgb, topic.name)
        if self._frame_shape is None:
            self._frame_shape = rgb.shape[:2]
        elif rgb.shape[:2] != self._frame_shape:
            raise SchemaError(f"{topic.name}: frame size {rgb.shape[1]}x{rgb.shape[0]} differs from the log's "
                              f"{self._frame_shape[1]}x{self._frame_shape[0]}")
        self._write_bytes(topic, t_ns, codec.encode_image(t_ns, rgb, frame_id))

    def add_message(self, topic: topics.Topic, t_ns: int, msg: Message) -> None:
        """Any registered typed record (plans, verdicts, trial outcomes...)."""
        if not isinstance(msg, topic.schema):
            raise SchemaError(f"{topic.name}: expected {topic.schema_name}, got {type(msg).__name__}")
        self._write(topic, t_ns, msg)

    def attach(self, name: str, media_type: str, data: bytes, t_ns: int = 0) -> None:
        with critical():
            self._writer.add_attachment(create_time=t_ns, log_time=t_ns, name=name, media_type=media_type, data=data)

    # -- lifecycle -----------------------------------------------------------------------------------------
    def close(self, *, interrupted: str = "") -> Path:
        """Finish the file (summary, footer) and move it to its final name."""
        if self._closed:
            return self.path
        if self._frame_shape is not None and not (self.meta.width and self.meta.height):
            self.meta.height, self.meta.width = self._frame_shape
        if interrupted:
            self.meta.provenance[INTERRUPTED_KEY] = interrupted
        t_meta = self._first_time or 0
        with critical():
            self._write(topics.EPISODE_META, t_meta, self.meta.to_proto(t_meta), check_order=False)
            self._writer.add_metadata(METADATA_RECORD, self.meta.to_strings())
            self._closed = True
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()
            os.replace(self._tmp, self.path)
        return self.path

    def abort(self) -> None:
        """Finish the partial file without publishing it (it stays as `<name>.partial` for inspection)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        finally:
            self._file.close()

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        elif issubclass(exc_type, KeyboardInterrupt) and not self.derived:
            self.close(interrupted="SIGINT/SIGTERM")  # a live recording keeps what was recorded
        else:
            self.abort()

    # -- internals -----------------------------------------------------------------------------------------
    def _channel(self, topic: topics.Topic, extra: dict[str, str] | None = None) -> int:
        if topic.name in self._channels:
            return self._channels[topic.name]
        schema_name = topic.schema_name
        if schema_name not in self._schema_ids:
            self._schema_ids[schema_name] = self._writer.register_schema(
                name=schema_name, encoding=SchemaEncoding.Protobuf, data=m.file_descriptor_set(topic.schema))
        metadata = {"units": topic.units} if topic.units else {}
        if topic.rate_hz:
            metadata["rate_hz"] = f"{topic.rate_hz:g}"
        metadata.update(extra or {})
        channel_id = self._writer.register_channel(topic=topic.name, message_encoding=MessageEncoding.Protobuf,
                                                   schema_id=self._schema_ids[schema_name], metadata=metadata)
        self._channels[topic.name] = channel_id
        self._sequence[topic.name] = 0
        return channel_id

    def _write(self, topic: topics.Topic, t_ns: int, msg: Message, *, check_order: bool = True) -> None:
        self._write_bytes(topic, t_ns, codec.encode_message(msg), check_order=check_order)

    def _write_bytes(self, topic: topics.Topic, t_ns: int, data: bytes, *, check_order: bool = True) -> None:
        if self._closed:
            raise VPTwinError(f"{self.path}: writer is closed")
        t_ns = int(t_ns)
        if t_ns < 0:
            raise SchemaError(f"{topic.name}: log time {t_ns} is negative")
        last = self._last_time.get(topic.name)
        if check_order and last is not None and t_ns < last:
            raise SchemaError(f"{topic.name}: log time {t_ns} goes back from {last}")
        with critical():
            channel_id = self._channel(topic)
            self._writer.add_message(channel_id, log_time=t_ns, data=data, publish_time=t_ns,
                                     sequence=self._sequence[topic.name])
        self._sequence[topic.name] += 1
        self._last_time[topic.name] = t_ns
        if self._first_time is None or t_ns < self._first_time:
            self._first_time = t_ns
