"""The LeRobot dataset layout (v2.1 and v3.0), as the importer reads it and the exporter writes it.

    meta/info.json                 codebase_version, fps, features {key: {dtype, shape, names, info?}},
                                   totals, chunks_size, data_path and video_path templates
    meta/stats.json                {feature: {mean, std, min, max, count}}
    v3.0  data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet        many episodes per file
          videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4   episodes one after another
          meta/episodes/chunk-{c:03d}/file-{f:03d}.parquet    one row per episode: length, tasks, row range,
                                   per camera chunk/file index and from/to timestamps
          meta/tasks.parquet       task_index, indexed by the task text (pandas index "task")
    v2.1  data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet    one file per episode
          videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4 (chunk folder first)
          meta/episodes.jsonl, meta/tasks.jsonl, meta/episodes_stats.jsonl

Every data parquet has `timestamp` (float32 s from the episode start), `frame_index`, `episode_index`,
`index` (global row), `task_index` (int64) and the vector features as fixed-size float32 lists.
pyarrow and PyAV (`av`) are imported here, so only the lerobot verbs load them.
"""

from __future__ import annotations

import json
from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from schemas.errors import VPTwinError

READABLE_VERSIONS = ("v2.0", "v2.1", "v3.0")
WRITABLE_VERSIONS = ("v3.0", "v2.1")
CHUNKS_SIZE = 1000  # episodes (v2.1) or files (v3.0) per chunk folder, LeRobot's default

INFO = "meta/info.json"
STATS = "meta/stats.json"
V3_TASKS = "meta/tasks.parquet"
V3_EPISODES = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
V21_TASKS = "meta/tasks.jsonl"
V21_EPISODES = "meta/episodes.jsonl"
V21_EPISODES_STATS = "meta/episodes_stats.jsonl"
DATA_PATH = {
    "v3.0": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
    "v2.1": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
}
VIDEO_PATH = {
    "v3.0": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
    "v2.1": "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
}

STATE_KEY = "observation.state"
ACTION_KEY = "action"
IMAGE_PREFIX = "observation.images."
INDEX_FEATURES: dict[str, str] = {  # name -> dtype, each of shape [1]
    "timestamp": "float32", "frame_index": "int64", "episode_index": "int64", "index": "int64", "task_index": "int64",
}

VIDEO_CODEC = "libx264"  # h264 in PyAV's bundled ffmpeg; LeRobot's default AV1 (libsvtav1) is far slower to encode
VIDEO_CODEC_NAME = "h264"  # as info.json's video.codec names it
PIX_FMT = "yuv420p"
VIDEO_OPTIONS = {"crf": "18", "g": "2", "preset": "fast"}  # g=2 like LeRobot: a seek decodes at most one extra frame


def read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise VPTwinError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise VPTwinError(f"{path}: not readable JSON ({exc})") from None


def read_jsonl(path: Path) -> list[dict]:
    try:
        lines = path.read_text().splitlines()
    except FileNotFoundError:
        raise VPTwinError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise VPTwinError(f"{path}: not readable ({exc})") from None
    rows = []
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError as exc:
            raise VPTwinError(f"{path}: line {n} is not JSON ({exc})") from None
        if not isinstance(row, dict):
            raise VPTwinError(f"{path}: line {n} is not a JSON object")
        rows.append(row)
    return rows


def read_table(path: Path) -> pa.Table:
    if not path.is_file():
        raise VPTwinError(f"{path}: no such file")
    try:
        return pq.read_table(path)
    except (pa.ArrowException, OSError, ValueError) as exc:
        raise VPTwinError(f"{path}: not a readable parquet file ({exc})") from None


def feature_names(spec: dict) -> list[str] | None:
    """A feature's per-dimension names: a list, or a dict holding one list ({"motors": [...]}, as v2 datasets
    write it); None when it has none."""
    names = spec.get("names")
    if isinstance(names, dict) and len(names) == 1:
        names = next(iter(names.values()))
    if isinstance(names, list) and all(isinstance(n, str) for n in names):
        return names
    return None


def column_vectors(table: pa.Table, key: str, where: Path) -> np.ndarray:
    """(rows, D) float64 of a list column; VPTwinError naming the file when it is not one."""
    if key not in table.column_names:
        raise VPTwinError(f"{where}: no column {key!r} (it has {', '.join(table.column_names)})")
    column = table.column(key).combine_chunks()
    if not (pa.types.is_list(column.type) or pa.types.is_fixed_size_list(column.type)
            or pa.types.is_large_list(column.type)):
        raise VPTwinError(f"{where}: column {key!r} is {column.type}, expected a list of numbers per row")
    lengths = set(column.value_lengths().to_pylist()) if len(column) else {0}
    if len(lengths) != 1 or None in lengths:
        raise VPTwinError(f"{where}: column {key!r} has rows of different lengths or nulls")
    try:
        flat = column.flatten().to_numpy(zero_copy_only=False).astype(np.float64)
    except (pa.ArrowException, TypeError, ValueError) as exc:
        raise VPTwinError(f"{where}: column {key!r} does not hold numbers ({exc})") from None
    return flat.reshape(len(column), lengths.pop())


def column_ints(table: pa.Table, key: str, where: Path) -> np.ndarray:
    if key not in table.column_names:
        raise VPTwinError(f"{where}: no column {key!r} (it has {', '.join(table.column_names)})")
    values = table.column(key).to_numpy()
    if not np.issubdtype(values.dtype, np.integer):
        raise VPTwinError(f"{where}: column {key!r} is {values.dtype}, expected integers")
    return values.astype(np.int64)


def decode_video(path: Path, start_s: float, end_s: float, fps: float) -> np.ndarray:
    """RGB frames (N, H, W, 3) uint8 whose time lies in [start_s, end_s), each within half a frame period;
    VPTwinError naming the file when it is missing, truncated or not a video."""
    if not path.is_file():
        raise VPTwinError(f"{path}: no such file")
    half = 0.5 / fps
    frames = []
    try:
        with av.open(str(path)) as container:
            if not container.streams.video:
                raise VPTwinError(f"{path}: holds no video stream")
            stream = container.streams.video[0]
            if start_s > half:  # episodes further into a v3.0 file: start at the keyframe before them
                container.seek(int((start_s - half) / stream.time_base), stream=stream, backward=True)
            for frame in container.decode(stream):
                t = float(frame.pts * stream.time_base) if frame.pts is not None else None
                if t is None:
                    raise VPTwinError(f"{path}: frame without a timestamp")
                if t < start_s - half:
                    continue
                if t >= end_s - half:
                    break
                frames.append(frame.to_ndarray(format="rgb24"))
    except av.FFmpegError as exc:
        raise VPTwinError(f"{path}: not a decodable video (truncated or damaged: {exc})") from None
    if not frames:
        return np.zeros((0, 0, 0, 3), np.uint8)
    return np.stack(frames)


class VideoWriter:
    """An h264 / yuv420p mp4 at `fps`, frames appended in order (frame i shown at i / fps)."""

    def __init__(self, path: Path, width: int, height: int, fps: float) -> None:
        if height % 2 or width % 2:
            raise VPTwinError(f"{path}: frames are {width}x{height}; {PIX_FMT} video needs even sizes")
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path, self.count = path, 0
        self._container = av.open(str(path), "w")
        self._stream = self._container.add_stream(VIDEO_CODEC, rate=Fraction(fps).limit_denominator(1001),
                                                  options=dict(VIDEO_OPTIONS))
        self._stream.width, self._stream.height, self._stream.pix_fmt = width, height, PIX_FMT
        self._stream.codec_context.thread_count = 1  # one core, and the same bytes on every run

    def add(self, frames: np.ndarray) -> None:
        for rgb in frames:
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
            frame.pts = self.count
            self.count += 1
            self._container.mux(self._stream.encode(frame))

    def close(self) -> None:
        self._container.mux(self._stream.encode())
        self._container.close()


def encode_video(path: Path, frames: np.ndarray, fps: float) -> None:
    """Write (N, H, W, 3) uint8 RGB frames as one mp4 (see VideoWriter)."""
    writer = VideoWriter(path, frames.shape[2], frames.shape[1], fps)
    writer.add(frames)
    writer.close()


def video_info(height: int, width: int, fps: float) -> dict[str, Any]:
    return {"video.height": height, "video.width": width, "video.codec": VIDEO_CODEC_NAME, "video.pix_fmt": PIX_FMT,
            "video.is_depth_map": False, "video.fps": fps, "video.channels": 3, "has_audio": False}
