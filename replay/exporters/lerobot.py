"""Export VPTwin episode logs as a LeRobot dataset (v3.0 or v2.1; layout in `recorder.lerobot_format`).

Each real episode log becomes one LeRobot episode: its rows are the camera frames, with `action` and
`observation.state` (the 14 named joints) at each frame's time. Extra camera streams join it where present:
seed clips recorded in the episode itself (`observation.images.sim_seed<k>`), those of its rollout banks
given alongside (`observation.images.sim_<setting>_seed<k>`) and the streams of prediction logs of it given
alongside (`observation.images.pred_<name>`; rows before the first predicted frame are black, since a
LeRobot video needs a frame per row). Every episode must end up with the same streams (LeRobot's features are
per dataset). Tasks are the episodes' families. Timestamps are frame_index / fps, and a log whose frames are
not at that rate (a gap) is refused. One data file and one video file per camera in v3.0 (no size-based
splitting), one of each per episode in v2.1.

The dataset is built in `<out>.partial/` and renamed to `<out>` when complete. `<out>` must be absent or
empty, or hold a previous export (`meta/vptwin_export.json`, which also records every source log and its
sha256): that is only replaced with `overwrite=True`; any other non-empty folder is never written into.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from recorder import lerobot_format as fmt
from recorder.writer import LIBRARY
from replay.log import EpisodeLog, expand_logs, open_log
from schemas import topics
from schemas.artifacts import PARTIAL_SUFFIX, classify_path
from schemas.errors import VPTwinError
from vptwin_rt.files import file_sha256

MARKER = "meta/vptwin_export.json"
ROBOT_TYPE = "vptwin_bimanual_piper"
REAL_CAMERA = fmt.IMAGE_PREFIX + "third_view"


@dataclass
class _Stream:
    key: str  # the LeRobot feature key
    path: Path  # the log holding it
    topic: str


@dataclass
class _Episode:
    path: Path
    episode_id: str
    family: str
    streams: list[_Stream] = field(default_factory=list)


@dataclass
class LeRobotExport:
    out: str
    version: str
    episodes: int
    frames: int
    cameras: list[str]
    skipped: list[str]

    def line(self) -> str:
        return (f"{self.out}: LeRobot {self.version}, {self.episodes} episode(s), {self.frames} frames, "
                f"cameras {', '.join(self.cameras)}")


def _gather(paths: list[Path]) -> tuple[list[_Episode], list[str]]:
    """Episodes with their streams, and a note for each log that is none of episode, bank or predictions."""
    episodes: dict[str, _Episode] = {}
    extras: list[tuple[Path, str, list[_Stream]]] = []  # (log, source episode id, streams)
    skipped = []
    for path in paths:
        with open_log(path) as log:
            meta, names = log.meta, log.prediction_names()
            if names:
                source = log.prediction_info(names[0]).source_episode or meta.source_episode
                extras.append((path, source, [_Stream(f"{fmt.IMAGE_PREFIX}pred_{n}", path,
                                                      topics.prediction_camera(n).name) for n in names]))
            elif classify_path(path) == "rollouts":
                extras.append((path, meta.source_episode, [
                    _Stream(f"{fmt.IMAGE_PREFIX}sim_{meta.setting}_seed{k}", path, topics.seed_camera(k).name)
                    for k in log.seed_ids()]))
            elif topics.CAMERA.name in log.channels and topics.ACTION.name in log.channels:
                if meta.episode_id in episodes:
                    raise VPTwinError(f"{path}: episode {meta.episode_id!r} is also {episodes[meta.episode_id].path}")
                streams = [_Stream(REAL_CAMERA, path, topics.CAMERA.name)]
                streams += [_Stream(f"{fmt.IMAGE_PREFIX}sim_seed{k}", path, topics.seed_camera(k).name)
                            for k in log.seed_ids()]
                episodes[meta.episode_id] = _Episode(path, meta.episode_id, meta.family, streams)
            else:
                skipped.append(f"{path}: not an episode, rollout bank or prediction log (skipped)")
    for path, source, streams in extras:
        if source not in episodes:
            raise VPTwinError(f"{path}: its source episode {source!r} is not among the logs to export (pass it too)")
        episodes[source].streams.extend(streams)
    found = list(episodes.values())
    if not found:
        raise VPTwinError("no episode logs to export (a LeRobot episode needs camera frames and actions)")
    keys = [s.key for s in found[0].streams]
    for episode in found[1:]:
        other = [s.key for s in episode.streams]
        if sorted(other) != sorted(keys):
            raise VPTwinError(f"{episode.path}: camera streams {', '.join(sorted(other))} differ from "
                              f"{found[0].path}'s {', '.join(sorted(keys))}; a LeRobot dataset has one set for "
                              f"all episodes")
        episode.streams.sort(key=lambda s: keys.index(s.key))
    return found, skipped


class _Stats:
    """Running min / max / mean / std of (N, D) values, as LeRobot's stats.json holds them."""

    def __init__(self) -> None:
        self.n, self.sum, self.sumsq, self.min, self.max = 0, 0.0, 0.0, None, None

    def add(self, values: np.ndarray) -> None:
        values = np.asarray(values, np.float64)
        self.merge_values(len(values), values.sum(0), (values**2).sum(0), values.min(0), values.max(0))

    def add_pixels(self, frames: np.ndarray) -> None:
        """uint8 (N, H, W, 3) frames as per-channel values on [0, 1], from 256-level histograms (exact, and
        far cheaper than float copies of every pixel)."""
        hist = np.stack([np.bincount(frames[..., c].ravel(), minlength=256) for c in range(3)]).astype(np.float64)
        levels = np.arange(256) / 255.0
        seen = hist > 0
        self.merge_values(int(hist[0].sum()), hist @ levels, hist @ levels**2,
                          levels[seen.argmax(1)], levels[255 - seen[:, ::-1].argmax(1)])

    def merge(self, other: _Stats) -> None:
        self.merge_values(other.n, other.sum, other.sumsq, other.min, other.max)

    def merge_values(self, n: int, total, sumsq, lo, hi) -> None:
        self.n += n
        self.sum, self.sumsq = self.sum + total, self.sumsq + sumsq
        self.min = lo if self.min is None else np.minimum(self.min, lo)
        self.max = hi if self.max is None else np.maximum(self.max, hi)

    def to_json(self, shape: tuple[int, ...]) -> dict:
        mean = self.sum / self.n
        std = np.sqrt(np.maximum(self.sumsq / self.n - mean**2, 0.0))
        out = {k: np.asarray(v, np.float64).reshape(shape).tolist()
               for k, v in (("min", self.min), ("max", self.max), ("mean", mean), ("std", std))}
        out["count"] = [self.n]
        return out


def _check_out(out: Path, overwrite: bool) -> None:
    if out.exists() and not out.is_dir():
        raise VPTwinError(f"{out}: exists and is not a directory")
    if out.is_dir() and any(out.iterdir()):
        if not (out / MARKER).is_file():
            raise VPTwinError(f"{out}: not empty and not a previous `vptwin export lerobot`; refusing to write into it")
        if not overwrite:
            raise VPTwinError(f"{out}: holds a previous export (pass --overwrite to replace it)")


def _publish(tmp: Path, out: Path) -> None:
    """Move the finished dataset into place; a previous export there goes only once the new one is in."""
    if out.is_dir() and any(out.iterdir()):
        old = out.with_name(f"{out.name}.old{PARTIAL_SUFFIX}")
        shutil.rmtree(old, ignore_errors=True)
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old)
    else:
        if out.is_dir():
            out.rmdir()
        os.replace(tmp, out)


def _write_json(path: Path, data) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=4) + "\n")


def _write_jsonl(path: Path, rows: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))


def _vector_array(values: np.ndarray) -> pa.FixedSizeListArray:
    return pa.FixedSizeListArray.from_arrays(pa.array(np.asarray(values, np.float32).reshape(-1)), values.shape[1])


class _Writer:
    """Writes one dataset into `root` as the episodes come (videos stream into open files)."""

    def __init__(self, root: Path, version: str, fps: float) -> None:
        self.root, self.version, self.fps = root, version, fps
        self.frames_written = 0
        self.tables: list[pa.Table] = []  # v3.0: every episode's rows, written as one data file at the end
        self.videos: dict[str, fmt.VideoWriter] = {}  # v3.0: one open file per camera
        self.episode_rows: list[dict] = []
        self.episode_stats: list[dict] = []
        self.stats: dict[str, _Stats] = {}
        self.tasks: dict[str, int] = {}
        self.shapes: dict[str, tuple[int, int]] = {}
        self.stat_shapes: dict[str, tuple[int, ...]] = {}

    def add(self, index: int, episode: _Episode, actions: np.ndarray, states: np.ndarray,
            cameras: dict[str, np.ndarray]) -> None:
        n = len(actions)
        task_index = self.tasks.setdefault(episode.family, len(self.tasks))
        frame_index = np.arange(n, dtype=np.int64)
        columns = {
            fmt.STATE_KEY: _vector_array(states), fmt.ACTION_KEY: _vector_array(actions),
            "timestamp": pa.array((frame_index / self.fps).astype(np.float32)),
            "frame_index": pa.array(frame_index), "episode_index": pa.array(np.full(n, index, np.int64)),
            "index": pa.array(frame_index + self.frames_written), "task_index": pa.array(np.full(n, task_index)),
        }
        table = pa.table(columns)
        chunk = index // fmt.CHUNKS_SIZE
        row: dict = {"episode_index": index, "tasks": [episode.family], "length": n}
        if self.version == "v3.0":
            self.tables.append(table)
            row.update({"data/chunk_index": 0, "data/file_index": 0, "dataset_from_index": self.frames_written,
                        "dataset_to_index": self.frames_written + n})
        else:
            path = self.root / fmt.DATA_PATH["v2.1"].format(episode_chunk=chunk, episode_index=index)
            path.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(table, path)
        for key, frames in cameras.items():
            height, width = frames.shape[1:3]
            if self.shapes.setdefault(key, (height, width)) != (height, width):
                raise VPTwinError(f"{episode.path}: {key} frames are {width}x{height}, other episodes' are "
                                  f"{self.shapes[key][1]}x{self.shapes[key][0]}")
            if self.version == "v3.0":
                if key not in self.videos:
                    path = self.root / fmt.VIDEO_PATH["v3.0"].format(video_key=key, chunk_index=0, file_index=0)
                    self.videos[key] = fmt.VideoWriter(path, width, height, self.fps)
                writer = self.videos[key]
                start = writer.count
                writer.add(frames)
                row.update({f"videos/{key}/chunk_index": 0, f"videos/{key}/file_index": 0,
                            f"videos/{key}/from_timestamp": start / self.fps,
                            f"videos/{key}/to_timestamp": writer.count / self.fps})
            else:
                path = self.root / fmt.VIDEO_PATH["v2.1"].format(episode_chunk=chunk, video_key=key,
                                                                episode_index=index)
                fmt.encode_video(path, frames, self.fps)
        if self.version == "v3.0":
            row.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
        self.episode_rows.append(row)
        self.frames_written += n
        self._add_stats(index, columns, cameras)

    def _add_stats(self, index: int, columns: dict, cameras: dict[str, np.ndarray]) -> None:
        per_episode = {}
        for key, values in columns.items():
            array = (np.asarray(values.flatten()).reshape(len(values), -1) if isinstance(values, pa.FixedSizeListArray)
                     else np.asarray(values).reshape(-1, 1))
            per_episode[key] = (_Stats(), (array.shape[1],))
            per_episode[key][0].add(array)
        for key, frames in cameras.items():
            per_episode[key] = (_Stats(), (3, 1, 1))  # LeRobot's image stats: per channel, on [0, 1]
            per_episode[key][0].add_pixels(frames)
        self.episode_stats.append({"episode_index": index,
                                   "stats": {k: s.to_json(shape) for k, (s, shape) in per_episode.items()}})
        for key, (stats, shape) in per_episode.items():
            self.stats.setdefault(key, _Stats()).merge(stats)
            self.stat_shapes[key] = shape

    def finish(self, sources: list[dict]) -> None:
        for writer in self.videos.values():
            writer.close()
        n_episodes = len(self.episode_rows)
        if self.version == "v3.0":
            path = self.root / fmt.DATA_PATH["v3.0"].format(chunk_index=0, file_index=0)
            path.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(pa.concat_tables(self.tables), path)
            episodes = self.root / fmt.V3_EPISODES.format(chunk_index=0, file_index=0)
            episodes.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(pa.Table.from_pylist(self.episode_rows), episodes)
            self._write_tasks_v3()
        else:
            _write_jsonl(self.root / fmt.V21_EPISODES, self.episode_rows)
            _write_jsonl(self.root / fmt.V21_TASKS, [{"task_index": i, "task": t} for t, i in self.tasks.items()])
            _write_jsonl(self.root / fmt.V21_EPISODES_STATS, self.episode_stats)
        _write_json(self.root / fmt.STATS, {k: s.to_json(self.stat_shapes[k]) for k, s in self.stats.items()})
        _write_json(self.root / fmt.INFO, self._info(n_episodes))
        _write_json(self.root / MARKER, {"exported_by": LIBRARY, "codebase_version": self.version,
                                          "episodes": sources})

    def _write_tasks_v3(self) -> None:
        # LeRobot reads this with pandas and looks tasks up by the index, so the task text is the pandas index.
        table = pa.table({"task_index": pa.array(list(self.tasks.values()), pa.int64()),
                          "task": pa.array(list(self.tasks), pa.string())})
        pandas = {"index_columns": ["task"], "column_indexes": [], "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64",
             "metadata": None},
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
        ], "creator": {"library": "pyarrow", "version": pa.__version__}, "pandas_version": "2.2.0"}
        pq.write_table(table.replace_schema_metadata({"pandas": json.dumps(pandas)}), self.root / fmt.V3_TASKS)

    def _info(self, n_episodes: int) -> dict:
        vector = {"dtype": "float32", "shape": [topics.ACTION_DIM], "names": list(topics.JOINT_NAMES)}
        features: dict = {fmt.ACTION_KEY: dict(vector), fmt.STATE_KEY: dict(vector)}
        for key, (height, width) in self.shapes.items():
            features[key] = {"dtype": "video", "shape": [height, width, 3], "names": ["height", "width", "channels"],
                             "info": fmt.video_info(height, width, self.fps)}
        features.update({k: {"dtype": d, "shape": [1], "names": None} for k, d in fmt.INDEX_FEATURES.items()})
        fps = int(self.fps) if float(self.fps).is_integer() else self.fps
        info = {"codebase_version": self.version, "robot_type": ROBOT_TYPE, "total_episodes": n_episodes,
                "total_frames": self.frames_written, "total_tasks": len(self.tasks)}
        if self.version == "v3.0":
            info.update({"chunks_size": fmt.CHUNKS_SIZE, "data_files_size_in_mb": 100, "video_files_size_in_mb": 200})
        else:
            info.update({"total_videos": n_episodes * len(self.shapes),
                         "total_chunks": (n_episodes - 1) // fmt.CHUNKS_SIZE + 1, "chunks_size": fmt.CHUNKS_SIZE})
        info.update({"fps": fps, "splits": {"train": f"0:{n_episodes}"}, "data_path": fmt.DATA_PATH[self.version],
                     "video_path": fmt.VIDEO_PATH[self.version], "features": features})
        return info


def _aligned(log: EpisodeLog, topic: str, t_ns: np.ndarray, fill_before: bool) -> np.ndarray:
    """Frames of `topic` at the episode's frame times; a prediction stream starts late (black before)."""
    times, frames = log.images(topic)
    index = np.searchsorted(t_ns, times)
    ok = len(times) > 0 and np.all(index < len(t_ns)) and np.array_equal(t_ns[np.minimum(index, len(t_ns) - 1)],
                                                                          times)
    if not ok or (not fill_before and len(times) != len(t_ns)):
        raise VPTwinError(f"{log.path}: {topic} frames are not at the episode's {len(t_ns)} frame times")
    out = np.zeros((len(t_ns), *frames.shape[1:]), np.uint8)
    out[index] = frames
    return out


def _read_episode(episode: _Episode) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray], dict]:
    with open_log(episode.path) as log:
        t_ns, real, actions = log.frames_and_actions()
        ts, states = log.joint_states() if topics.JOINT_STATE.name in log.channels else (None, None)
        if ts is None or not np.array_equal(ts, t_ns):
            raise VPTwinError(f"{episode.path}: needs one {topics.JOINT_STATE.name} message at each frame time "
                              f"(observation.state)")
        fps = log.meta.fps
    if len(t_ns) == 0:
        raise VPTwinError(f"{episode.path}: no camera frames")
    drift = np.abs((t_ns - t_ns[0]) / 1e9 - np.arange(len(t_ns)) / fps)
    if drift.max() > 0.5 / fps:
        raise VPTwinError(f"{episode.path}: frame {int(np.argmax(drift))} is off the {fps:g} Hz grid (a gap?); a "
                          f"LeRobot episode has one frame every 1/fps")
    cameras, source = {}, {"episode_id": episode.episode_id, "path": str(episode.path.resolve()),
                           "sha256": file_sha256(episode.path), "streams": {}}
    for stream in episode.streams:
        if stream.path == episode.path and stream.topic == topics.CAMERA.name:
            cameras[stream.key] = real
        else:
            with open_log(stream.path) as log:
                cameras[stream.key] = _aligned(log, stream.topic, t_ns, fill_before="pred_" in stream.key)
        source["streams"][stream.key] = {"path": str(stream.path.resolve()), "topic": stream.topic}
    return actions, states, cameras, {**source, "fps": fps}


def export_lerobot(logs: Iterable[str | os.PathLike], out: str | os.PathLike, *, version: str = "v3.0",
                   overwrite: bool = False, progress: bool = True) -> LeRobotExport:
    """Write the episodes of `logs` (with their banks and predictions) as a LeRobot dataset at `out`."""
    if version not in fmt.WRITABLE_VERSIONS:
        raise VPTwinError(f"format {version!r} is not one of {', '.join(fmt.WRITABLE_VERSIONS)}")
    out = Path(out)
    _check_out(out, overwrite)
    paths = expand_logs(logs)
    if not paths:
        raise VPTwinError(f"no .mcap files in {' '.join(map(str, logs))}")
    episodes, skipped = _gather(paths)
    tmp = out.with_name(out.name + PARTIAL_SUFFIX)
    shutil.rmtree(tmp, ignore_errors=True)  # left by an interrupted export of this very folder
    tmp.mkdir(parents=True)
    try:
        writer, sources = None, []
        for index, episode in enumerate(tqdm(episodes, desc="export lerobot", unit="episode", disable=not progress)):
            actions, states, cameras, source = _read_episode(episode)
            fps = source.pop("fps")
            if writer is None:
                writer = _Writer(tmp, version, fps)
            elif fps != writer.fps:
                raise VPTwinError(f"{episode.path}: recorded at {fps:g} Hz, the first episode at {writer.fps:g} Hz")
            writer.add(index, episode, actions, states, cameras)
            sources.append({"episode_index": index, **source})
        writer.finish(sources)
        _publish(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return LeRobotExport(str(out), version, len(episodes), writer.frames_written, list(writer.shapes), skipped)
