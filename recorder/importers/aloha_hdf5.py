"""Import ALOHA / ACT HDF5 episodes (`episode_<i>.hdf5`) as VPTwin episode logs.

Layout read (ACT `record_sim_episodes.py`, ALOHA `record_episodes.py`):

    /observations/qpos           (T, 14) float   -> /robot/joint_state
    /action                      (T, 14) float   -> /robot/action
    /observations/images/<cam>   (T, H, W, 3) uint8, or (T, L) uint8 zero-padded JPEG bytes (attr compress=True)

ALOHA records at 50 Hz (DT = 0.02 s, sim and real). The log keeps that rate and the image size unless a
target rate (frame picking, downsampling only) or size (cv2 INTER_AREA) is asked for. Joint values are copied
as they are: ALOHA's grippers are normalised openings, not metres; provenance says so.
Frames are stored in the channel order the recorder wrote them: raw and JPEG datasets alike hold RGB when the
camera driver delivered RGB (cv2.imencode/imdecode round-trip the order unchanged), which ALOHA's do.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import h5py
import numpy as np
from tqdm import tqdm

from recorder.writer import EpisodeWriter, partial_path
from schemas import topics
from schemas.errors import VPTwinError
from schemas.records import EpisodeMeta

ALOHA_FPS = 50.0
QPOS = "/observations/qpos"
ACTION = "/action"
IMAGES = "/observations/images"


@dataclass
class AlohaImport:
    """What one imported file became."""

    source: str
    out: str
    camera: str
    frames: int
    source_frames: int
    fps: float
    source_fps: float
    width: int
    height: int
    jpeg: bool

    def line(self) -> str:
        return (
            f"{self.source} -> {self.out}: {self.frames} frames at {self.fps:g} Hz "
            f"(from {self.source_frames} at {self.source_fps:g} Hz), {self.width}x{self.height}, "
            f"camera {self.camera}{' (JPEG)' if self.jpeg else ''}"
        )


def parse_size(text: str | None) -> tuple[int, int] | None:
    """'WxH' -> (W, H); 'N' -> (N, N); None -> None (keep the native size)."""
    if text is None:
        return None
    parts = text.lower().split("x")
    try:
        values = [int(p) for p in parts]
    except ValueError:
        values = []
    if len(values) == 1:
        values = values * 2
    if len(values) != 2 or min(values) <= 0:
        raise VPTwinError(f"--size {text!r}: expected WxH (e.g. 128x96) or N for NxN, positive integers")
    return values[0], values[1]


def pick_indices(n_source: int, source_fps: float, fps: float) -> np.ndarray:
    """Source frame index nearest to each output time j / fps (downsampling by frame picking)."""
    if fps > source_fps + 1e-9:
        raise VPTwinError(
            f"--fps {fps:g} is above the source rate {source_fps:g} Hz; frame picking only lowers the rate"
        )
    n_out = int(np.floor((n_source - 1) * fps / source_fps + 1e-9)) + 1 if n_source else 0
    return np.minimum(np.rint(np.arange(n_out) * source_fps / fps).astype(np.int64), n_source - 1)


class _Episode:
    """An opened, checked ALOHA file; frames are read one at a time (real episodes are ~0.5 GB)."""

    def __init__(self, path: Path, camera: str | None) -> None:
        self.path = path
        try:
            self.h5 = h5py.File(path, "r")
        except (OSError, ValueError) as exc:
            raise VPTwinError(f"{path}: not a readable HDF5 file ({exc})") from None
        try:
            self.qpos = self._vectors(QPOS)
            self.action = self._vectors(ACTION)
            if len(self.action) != len(self.qpos):
                raise VPTwinError(f"{path}: {ACTION} has {len(self.action)} steps but {QPOS} has {len(self.qpos)}")
            self.camera, self.images = self._camera(camera)
            self.jpeg = self.images.ndim == 2
            if len(self.images) != len(self.qpos):
                raise VPTwinError(
                    f"{path}: {self.images.name} has {len(self.images)} frames but {QPOS} has {len(self.qpos)} steps"
                )
        except BaseException:
            self.h5.close()
            raise

    def _dataset(self, name: str) -> h5py.Dataset:
        node = self.h5.get(name)
        if not isinstance(node, h5py.Dataset):
            raise VPTwinError(f"{self.path}: missing dataset {name} (not an ALOHA/ACT episode file?)")
        return node

    def _vectors(self, name: str) -> np.ndarray:
        data = self._dataset(name)
        if data.ndim != 2 or data.shape[1] != topics.ACTION_DIM or data.shape[0] == 0:
            raise VPTwinError(
                f"{self.path}: {name} has shape {data.shape}, expected (T, {topics.ACTION_DIM}) with T > 0"
            )
        try:
            values = np.asarray(data[()], dtype=np.float64)
        except (TypeError, ValueError):
            raise VPTwinError(f"{self.path}: {name} holds {data.dtype}, expected numbers") from None
        bad = np.flatnonzero(~np.all(np.isfinite(values), axis=1))
        if bad.size:
            raise VPTwinError(
                f"{self.path}: {name} has non-finite values (NaN/inf) at step {int(bad[0])} ({bad.size} steps in all)"
            )
        return values

    def _camera(self, camera: str | None) -> tuple[str, h5py.Dataset]:
        group = self.h5.get(IMAGES)
        names = (
            sorted(k for k in group.keys() if isinstance(group[k], h5py.Dataset))
            if isinstance(group, h5py.Group)
            else []
        )
        if not names:
            raise VPTwinError(f"{self.path}: no camera datasets under {IMAGES}")
        if camera is None:
            camera = names[0]
        elif camera not in names:
            raise VPTwinError(f"{self.path}: no camera {camera!r} under {IMAGES}; it has {', '.join(names)}")
        images = group[camera]
        raw_ok = images.ndim == 4 and images.shape[3] == 3
        if images.dtype != np.uint8 or not (raw_ok or images.ndim == 2):
            raise VPTwinError(
                f"{self.path}: {images.name} is {images.dtype} {images.shape}, expected uint8 "
                f"(T, H, W, 3) frames or (T, L) JPEG bytes"
            )
        return camera, images

    def frame(self, i: int) -> np.ndarray:
        if not self.jpeg:
            return np.asarray(self.images[i])
        # the zero padding after the JPEG end marker is ignored by the decoder, so compress_len is not needed
        rgb = cv2.imdecode(np.asarray(self.images[i]), cv2.IMREAD_COLOR)
        if rgb is None or rgb.ndim != 3:
            raise VPTwinError(f"{self.path}: {self.images.name} frame {i} is not a decodable JPEG")
        return rgb

    def close(self) -> None:
        self.h5.close()


def import_aloha_hdf5(
    path: str | os.PathLike,
    out_dir: str | os.PathLike,
    family: str,
    *,
    camera: str | None = None,
    fps: float | None = None,
    size: tuple[int, int] | None = None,
    split: str = "",
    source_fps: float = ALOHA_FPS,
    overwrite: bool = False,
    progress: bool = True,
) -> AlohaImport:
    """Convert one ALOHA/ACT HDF5 episode to `<out_dir>/<stem>.mcap`; raises VPTwinError naming file and dataset."""
    path = Path(path)
    out = Path(out_dir) / f"{path.stem}.mcap"
    if out.exists() and not overwrite:
        raise VPTwinError(f"{out}: already exists (pass --overwrite to replace it)")
    if not source_fps > 0 or (fps is not None and not fps > 0):
        raise VPTwinError("frame rates must be positive")
    episode = _Episode(path, camera)
    try:
        picks = pick_indices(len(episode.qpos), source_fps, fps or source_fps)
        rate = fps or source_fps
        meta = EpisodeMeta(
            episode_id=f"aloha_{path.stem}",
            family=family,
            split=split,
            fps=rate,
            provenance={
                "source": "aloha-hdf5",
                "file": path.name,
                "camera": episode.camera,
                "source_fps": f"{source_fps:g}",
                "sim": str(bool(episode.h5.attrs.get("sim", False))),
                "images": "jpeg (lossy)" if episode.jpeg else "raw",
                "joints": "ALOHA qpos order; grippers are normalised openings, not metres",
            },
        )
        problems = meta.problems()
        if problems:
            raise VPTwinError(f"{path}: {'; '.join(problems)}")
        writer = EpisodeWriter(out, meta, overwrite=overwrite)
        try:
            for j, i in enumerate(tqdm(picks, desc=path.name, unit="frame", disable=not progress, leave=False)):
                rgb = episode.frame(int(i))
                if size is not None and (rgb.shape[1], rgb.shape[0]) != size:
                    rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
                t_ns = round(j * 1e9 / rate)
                writer.add_frame(t_ns, rgb)
                writer.add_action(t_ns, episode.action[i])
                writer.add_joint_state(t_ns, episode.qpos[i])
        except BaseException:
            writer.abort()
            partial_path(out).unlink(missing_ok=True)  # a failed import leaves nothing behind
            raise
        writer.close()
    finally:
        episode.close()
    return AlohaImport(
        source=str(path),
        out=str(out),
        camera=episode.camera,
        frames=len(picks),
        source_frames=len(episode.qpos),
        fps=rate,
        source_fps=source_fps,
        width=meta.width,
        height=meta.height,
        jpeg=episode.jpeg,
    )
