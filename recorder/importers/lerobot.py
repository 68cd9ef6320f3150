"""Import a local LeRobot dataset (v2.0, v2.1, v3.0; see `recorder.lerobot_format`) as VPTwin episode logs.

One `.mcap` per episode: the chosen camera's mp4 frames decoded at the dataset's rate (PyAV), the action and
state vectors of each parquet row at frame_index / fps. Vectors are mapped by name: when a feature names its
14 dimensions with our joint names (in any order) they are reordered to ours; other 14-D vectors (ALOHA's
`left_waist, ...`) are copied in their order and provenance keeps their names. Anything else is refused with
the keys that would fit. Frames are lossy (the dataset's codec), which provenance says. Nothing is fetched
from a hub: the dataset must be on disk.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from recorder import lerobot_format as fmt
from recorder.writer import EpisodeWriter, partial_path
from schemas import topics
from schemas.errors import VPTwinError
from schemas.records import EpisodeMeta
from vptwin_rt.progress import progress_bar

_HUB_ID = re.compile(r"^[A-Za-z0-9][\w.\-]*/[\w.\-]+$")


@dataclass
class LeRobotImport:
    """What one imported episode became."""

    episode_index: int
    out: str
    frames: int
    fps: float
    width: int
    height: int
    camera: str

    def line(self) -> str:
        return (f"episode {self.episode_index} -> {self.out}: {self.frames} frames at {self.fps:g} Hz, "
                f"{self.width}x{self.height}, camera {self.camera}")


@dataclass
class _Episode:
    index: int
    length: int
    tasks: list[str]
    data_path: Path
    video_path: Path
    from_s: float  # the episode's span in its video file (v2.1: the whole file)
    to_s: float


class LeRobotDataset:
    """An opened, checked local dataset: info, features, the chosen keys and the episode table."""

    def __init__(self, root: str | os.PathLike, *, camera: str | None = None, action_key: str | None = None,
                 state_key: str | None = None) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            if _HUB_ID.match(str(root)) and not self.root.exists():
                raise VPTwinError(f"{root}: not a local directory; nothing is fetched from a hub, so download the "
                                  f"dataset first (e.g. `huggingface-cli download --repo-type dataset {root} "
                                  f"--local-dir DIR`) and pass DIR")
            raise VPTwinError(f"{root}: not a directory (expected a LeRobot dataset with {fmt.INFO})")
        info_path = self.root / fmt.INFO
        if not info_path.is_file():
            raise VPTwinError(f"{info_path}: missing (not a LeRobot dataset?)")
        self.info = fmt.read_json(info_path)
        if not isinstance(self.info, dict):
            raise VPTwinError(f"{info_path}: expected a JSON object")
        self.version = str(self.info.get("codebase_version", ""))
        if self.version not in fmt.READABLE_VERSIONS:
            raise VPTwinError(f"{info_path}: codebase_version {self.version!r} is not one of "
                              f"{', '.join(fmt.READABLE_VERSIONS)}")
        self.features = self.info.get("features")
        fps = self.info.get("fps")
        if not isinstance(self.features, dict) or not isinstance(fps, int | float) or not fps > 0:
            raise VPTwinError(f"{info_path}: needs a features object and a positive fps")
        self.fps = float(fps)
        for key in ("data_path", "video_path"):
            if not isinstance(self.info.get(key), str):
                raise VPTwinError(f"{info_path}: no {key} template")
        self.camera = self._camera(camera, info_path)
        self.action_key, self.action_order = self._vector_key(action_key or fmt.ACTION_KEY, "--action-key", info_path)
        self.state_key, self.state_order = self._vector_key(state_key or fmt.STATE_KEY, "--state-key", info_path)
        self.tasks = self._tasks()
        self.episodes = self._episodes()

    # -- info.json ---------------------------------------------------------------------------------------
    def _camera(self, camera: str | None, where: Path) -> str:
        videos = [k for k, v in self.features.items() if isinstance(v, dict) and v.get("dtype") == "video"]
        if not videos:
            images = sorted(k for k, v in self.features.items() if isinstance(v, dict) and v.get("dtype") == "image")
            extra = f" (image features {', '.join(images)} are stored in parquet, not read here)" if images else ""
            raise VPTwinError(f"{where}: no video features{extra}")
        if camera is None:
            return videos[0]  # info.json lists cameras in the recording config's order: the main view first
        for key in (camera, fmt.IMAGE_PREFIX + camera):  # `--camera top` means observation.images.top
            if key in videos:
                return key
        raise VPTwinError(f"{where}: no camera {camera!r}; the video features are {', '.join(videos)}")

    def _vector_key(self, key: str, option: str, where: Path) -> tuple[str, np.ndarray | None]:
        """(key, permutation to our joint order or None for positional)."""
        spec = self.features.get(key)
        shape = spec.get("shape") if isinstance(spec, dict) else None
        if not (isinstance(shape, list | tuple) and list(shape) == [topics.ACTION_DIM]):
            fits = [f"{k} {list(v.get('shape', []))}" for k, v in sorted(self.features.items())
                    if isinstance(v, dict) and v.get("dtype") in ("float32", "float64")]
            found = f"has shape {list(shape)}" if shape is not None else "is not a feature"
            raise VPTwinError(f"{where}: {key!r} {found}, expected [{topics.ACTION_DIM}] (14 joint values); "
                              f"pick another with {option}; the float features are {', '.join(fits) or 'none'}")
        names = fmt.feature_names(spec)
        if names and sorted(names) == sorted(topics.JOINT_NAMES):
            return key, np.array([names.index(n) for n in topics.JOINT_NAMES])
        return key, None

    def names_note(self, key: str) -> str:
        names = fmt.feature_names(self.features[key])
        order = self.action_order if key == self.action_key else self.state_order
        if order is not None:
            return "mapped by name to vptwin joint order"
        return f"copied in order from: {', '.join(names)}" if names else "copied in order (no names in info.json)"

    # -- meta/ ---------------------------------------------------------------------------------------------
    def _tasks(self) -> dict[int, str]:
        if self.version == "v3.0":
            path = self.root / fmt.V3_TASKS
            if not path.exists():
                return {}
            table = fmt.read_table(path)
            text_column = "task" if "task" in table.column_names else "__index_level_0__"
            if text_column not in table.column_names:
                raise VPTwinError(f"{path}: no task column (it has {', '.join(table.column_names)})")
            return dict(zip(fmt.column_ints(table, "task_index", path).tolist(),
                            map(str, table.column(text_column).to_pylist())))
        path = self.root / fmt.V21_TASKS
        if not path.exists():
            return {}
        return {int(row.get("task_index", -1)): str(row.get("task", "")) for row in fmt.read_jsonl(path)}

    def _episodes(self) -> list[_Episode]:
        return self._episodes_v3() if self.version == "v3.0" else self._episodes_v2()

    def _episodes_v2(self) -> list[_Episode]:
        path = self.root / fmt.V21_EPISODES
        chunks_size = int(self.info.get("chunks_size", fmt.CHUNKS_SIZE))
        out = []
        for row in fmt.read_jsonl(path):
            try:
                index, length = int(row["episode_index"]), int(row["length"])
            except (KeyError, TypeError, ValueError):
                raise VPTwinError(f"{path}: a row lacks an integer episode_index or length: {row}") from None
            keys = {"episode_chunk": index // chunks_size, "episode_index": index, "video_key": self.camera}
            out.append(_Episode(index, length, list(row.get("tasks") or []), self._path("data_path", keys),
                                self._path("video_path", keys), 0.0, float("inf")))
        return out

    def _episodes_v3(self) -> list[_Episode]:
        files = sorted((self.root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
        if not files:
            raise VPTwinError(f"{self.root / 'meta' / 'episodes'}: no episode metadata parquet files")
        out = []
        video = f"videos/{self.camera}/"
        for path in files:
            table = fmt.read_table(path)
            needed = ["episode_index", "length", "data/chunk_index", "data/file_index", f"{video}chunk_index",
                      f"{video}file_index", f"{video}from_timestamp", f"{video}to_timestamp"]
            missing = [c for c in needed if c not in table.column_names]
            if missing:
                raise VPTwinError(f"{path}: missing column(s) {', '.join(missing)}")
            rows = table.select(needed + (["tasks"] if "tasks" in table.column_names else [])).to_pylist()
            for row in rows:
                data_keys = {"chunk_index": row["data/chunk_index"], "file_index": row["data/file_index"]}
                video_keys = {"chunk_index": row[f"{video}chunk_index"], "file_index": row[f"{video}file_index"],
                              "video_key": self.camera}
                out.append(_Episode(int(row["episode_index"]), int(row["length"]), list(row.get("tasks") or []),
                                    self._path("data_path", data_keys), self._path("video_path", video_keys),
                                    float(row[f"{video}from_timestamp"]), float(row[f"{video}to_timestamp"])))
        return sorted(out, key=lambda e: e.index)

    def _path(self, template: str, keys: dict) -> Path:
        try:
            return self.root / self.info[template].format(**keys)
        except (KeyError, IndexError, ValueError) as exc:
            raise VPTwinError(f"{self.root / fmt.INFO}: {template} {self.info[template]!r} does not format "
                              f"({exc})") from None

    # -- one episode ---------------------------------------------------------------------------------------
    def read(self, episode: _Episode) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[str]]:
        """(frame_index (T,), frames (T,H,W,3) uint8, actions (T,14), states (T,14), tasks), checked."""
        table = fmt.read_table(episode.data_path)
        ep = fmt.column_ints(table, "episode_index", episode.data_path)
        rows = np.flatnonzero(ep == episode.index)
        if len(rows) == 0:
            raise VPTwinError(f"{episode.data_path}: no rows of episode {episode.index}")
        table = table.take(rows)
        frame_index = fmt.column_ints(table, "frame_index", episode.data_path)
        order = np.argsort(frame_index, kind="stable")
        frame_index = frame_index[order]
        if not np.array_equal(frame_index, np.arange(len(frame_index))):
            raise VPTwinError(f"{episode.data_path}: episode {episode.index} frame_index is not 0..{len(rows) - 1}")
        if len(rows) != episode.length:
            raise VPTwinError(f"{episode.data_path}: episode {episode.index} has {len(rows)} rows but the episode "
                              f"metadata says length {episode.length}")
        vectors = []
        for key, perm in ((self.action_key, self.action_order), (self.state_key, self.state_order)):
            values = fmt.column_vectors(table, key, episode.data_path)[order]
            if values.shape[1] != topics.ACTION_DIM:
                raise VPTwinError(f"{episode.data_path}: column {key!r} has {values.shape[1]} values per row, "
                                  f"expected {topics.ACTION_DIM}")
            bad = np.flatnonzero(~np.all(np.isfinite(values), axis=1))
            if bad.size:
                raise VPTwinError(f"{episode.data_path}: column {key!r} is not finite at frame {int(bad[0])} of "
                                  f"episode {episode.index}")
            vectors.append(values if perm is None else values[:, perm])
        frames = fmt.decode_video(episode.video_path, episode.from_s, episode.to_s, self.fps)
        if len(frames) != len(rows):
            span = f" in [{episode.from_s:g}, {episode.to_s:g}) s" if np.isfinite(episode.to_s) else ""
            raise VPTwinError(f"{episode.video_path}: {len(frames)} frames of episode {episode.index}{span}, but "
                              f"{episode.data_path.name} has {len(rows)} rows for it")
        task_index = table.column("task_index").to_pylist() if "task_index" in table.column_names else []
        tasks = episode.tasks or sorted({self.tasks[t] for t in task_index if t in self.tasks})
        return frame_index, frames, vectors[0], vectors[1], tasks


def _episode_id(root: Path, index: int) -> str:
    return f"lerobot_{re.sub(r'[^A-Za-z0-9_.-]', '_', root.resolve().name)}_{index:06d}"


def import_lerobot(
    root: str | os.PathLike,
    out_dir: str | os.PathLike,
    family: str,
    *,
    camera: str | None = None,
    action_key: str | None = None,
    state_key: str | None = None,
    split: str = "",
    overwrite: bool = False,
    progress: bool = True,
) -> list[LeRobotImport]:
    """Convert every episode of a local LeRobot dataset to `<out_dir>/<episode id>.mcap`.

    Info, features, keys and the episode table are checked before anything is written; an episode found
    damaged while converting raises VPTwinError, and the logs this call already wrote are removed with it,
    so a failed import leaves nothing behind."""
    dataset = LeRobotDataset(root, camera=camera, action_key=action_key, state_key=state_key)
    out_dir = Path(out_dir)
    outs = [out_dir / f"{_episode_id(dataset.root, e.index)}.mcap" for e in dataset.episodes]
    existing = [p for p in outs if p.exists()]
    if existing and not overwrite:
        raise VPTwinError(f"{existing[0]}: already exists (pass --overwrite to replace it)")
    results: list[LeRobotImport] = []
    try:
        for episode, out in zip(progress_bar(dataset.episodes, desc=dataset.root.name, unit="episode",
                                             disable=not progress), outs):
            results.append(_import_episode(dataset, episode, out, family, split, overwrite))
    except BaseException:
        for done in results:
            Path(done.out).unlink(missing_ok=True)
        raise
    return results


def _import_episode(dataset: LeRobotDataset, episode: _Episode, out: Path, family: str, split: str,
                    overwrite: bool) -> LeRobotImport:
    frame_index, frames, actions, states, tasks = dataset.read(episode)
    meta = EpisodeMeta(
        episode_id=out.stem, family=family, split=split, fps=dataset.fps,
        provenance={
            "source": f"lerobot-{dataset.version}", "dataset": str(dataset.root.resolve()),
            "episode_index": str(episode.index), "camera": dataset.camera, "task": " | ".join(tasks),
            "images": f"decoded from {episode.video_path.relative_to(dataset.root)} (lossy video)",
            "action": f"{dataset.action_key}: {dataset.names_note(dataset.action_key)}",
            "joint_state": f"{dataset.state_key}: {dataset.names_note(dataset.state_key)}",
        },
    )
    problems = meta.problems()
    if problems:
        raise VPTwinError(f"{dataset.root}: {'; '.join(problems)}")
    writer = EpisodeWriter(out, meta, overwrite=overwrite)
    try:
        for i, frame, action, state in zip(frame_index, frames, actions, states):
            t_ns = round(int(i) * 1e9 / dataset.fps)
            writer.add_step(t_ns, frame=frame, action=action, joint_state=state)
    except BaseException:
        writer.abort()
        partial_path(out).unlink(missing_ok=True)  # a failed import leaves nothing behind
        raise
    writer.close()
    return LeRobotImport(episode.index, str(out), len(frames), dataset.fps, frames.shape[2], frames.shape[1],
                         dataset.camera)
