"""LeRobot export and import throughput (frames/s), against bare PyAV measured in the same run (printed only).

Synthetic episode logs (smooth 128x128 frames, 14-D actions and joint states) are exported as a LeRobot
dataset (`export_lerobot`: read the log, h264 encode, parquet, stats, info) and imported back
(`import_lerobot`: parquet, h264 decode, EpisodeWriter). Baselines: PyAV alone encoding the same frames with
the same codec settings into one mp4, and decoding that mp4 to RGB arrays. One camera, one thread.

    .venv/bin/python benchmarks/bench_lerobot.py [--episodes 4] [--frames 150] [--format v3.0]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from recorder import EpisodeWriter
from recorder import lerobot_format as fmt
from recorder.importers.lerobot import import_lerobot
from replay.exporters.lerobot import export_lerobot
from schemas.records import EpisodeMeta

SIZE = 128
FPS = 15.0


def frame(i: int, episode: int) -> np.ndarray:
    yy, xx = np.mgrid[0:SIZE, 0:SIZE] / SIZE
    r = 128 + 80 * np.sin(2 * np.pi * (xx + i / 40 + episode / 7))
    g = 128 + 80 * np.cos(2 * np.pi * (yy * 0.7 + i / 60))
    b = 100 + 60 * xx * yy + (i % 50)
    return np.stack([r, g, b], -1).round().astype(np.uint8)


def write_logs(root: Path, episodes: int, frames: int) -> tuple[list[Path], np.ndarray]:
    paths, all_frames = [], []
    for e in range(episodes):
        path = root / f"ep{e}.mcap"
        with EpisodeWriter(path, EpisodeMeta(f"ep{e}", "grasp_cup")) as w:
            for i in range(frames):
                rgb = frame(i, e)
                all_frames.append(rgb)
                t = round(i * 1e9 / FPS)
                w.add_step(t, frame=rgb, action=np.full(14, i * 0.01), joint_state=np.full(14, i * 0.01 - 0.5))
        paths.append(path)
    return paths, np.stack(all_frames)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--frames", type=int, default=150, help="frames per episode")
    parser.add_argument("--format", default="v3.0", choices=fmt.WRITABLE_VERSIONS)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        logs, frames = write_logs(root, args.episodes, args.frames)
        n = len(frames)

        started = time.perf_counter()
        fmt.encode_video(root / "bare.mp4", frames, FPS)
        bare_encode = n / (time.perf_counter() - started)
        started = time.perf_counter()
        decoded = fmt.decode_video(root / "bare.mp4", 0.0, float("inf"), FPS)
        bare_decode = n / (time.perf_counter() - started)
        assert len(decoded) == n

        started = time.perf_counter()
        export_lerobot(logs, root / "ds", version=args.format, progress=False)
        export_fps = n / (time.perf_counter() - started)
        started = time.perf_counter()
        results = import_lerobot(root / "ds", root / "back", "grasp_cup", progress=False)
        import_fps = n / (time.perf_counter() - started)
        assert sum(r.frames for r in results) == n

    print(f"LeRobot {args.format}: {args.episodes} episodes x {args.frames} frames, {SIZE}x{SIZE}, "
          f"{fmt.VIDEO_CODEC} {fmt.VIDEO_OPTIONS}, one camera")
    print(f"export  {export_fps:8.0f} frames/s   bare PyAV encode {bare_encode:8.0f} frames/s   "
          f"ratio {export_fps / bare_encode:.2f}")
    print(f"import  {import_fps:8.0f} frames/s   bare PyAV decode {bare_decode:8.0f} frames/s   "
          f"ratio {import_fps / bare_decode:.2f}")


if __name__ == "__main__":
    main()
