"""Recorder and reader throughput against the bare `mcap` library, measured in the same run (printed only).

Write: EpisodeWriter (typed: builds and serialises RawImage / JointStates per step, checks times, fsyncs at
close) against two bare `mcap.writer.Writer` baselines with the same chunk size, zstd compression and fsync:
one that also builds and serialises the same protobuf messages (timed together with the write: the fair
comparison, target ratio >= 1.0), and one given the payload bytes serialised beforehand (the ceiling).
Throughput counts payload bytes.
Read: `open_log(path).frames()` (the bounded reader: checked summary and chunk headers, CRCs; decode to a
uint8 array stack) against a bare `iter_messages` over the camera topic, with and without the protobuf decode
(target ratio >= 0.95 of the bare + decode). Median of --runs runs.

    .venv/bin/python benchmarks/bench_log.py [--frames 600] [--runs 5] [--profile]

It uses only the public API, so one copy of it measures another checkout the same way:
`PYTHONPATH=OTHER .venv/bin/python benchmarks/bench_log.py` from OTHER.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from recorder import CHUNK_SIZE, EpisodeWriter
from replay import open_log
from schemas import messages as m
from schemas import topics
from schemas.records import EpisodeMeta

SIZE = 128


def camera_frames(n: int) -> np.ndarray:
    """Gradient + noise: compresses like a real camera (not like a flat synthetic render)."""
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:SIZE, 0:SIZE]
    base = np.stack([xx * 2, yy * 2, (xx + yy)], axis=-1).astype(np.int16)
    frames = np.empty((n, SIZE, SIZE, 3), np.uint8)
    for i in range(n):
        frames[i] = np.clip(np.roll(base, i, axis=1) + rng.integers(-12, 13, base.shape), 0, 255)
    return frames


def t_of(i: int) -> int:
    return round(i * 1e9 / topics.FPS)


def write_ours(path: Path, frames: np.ndarray, actions: np.ndarray) -> float:
    start = time.perf_counter()
    with EpisodeWriter(path, EpisodeMeta(episode_id="bench", family="wipe_table"), overwrite=True) as w:
        for i, (frame, action) in enumerate(zip(frames, actions)):
            w.add_frame(t_of(i), frame)
            w.add_action(t_of(i), action)
    return time.perf_counter() - start


def serialised_payload(frames: np.ndarray, actions: np.ndarray) -> list[tuple[bytes, bytes]]:
    out = []
    for i, (frame, action) in enumerate(zip(frames, actions)):
        image = m.RawImage(
            timestamp=m.timestamp(t_of(i)),
            frame_id="third_view",
            width=SIZE,
            height=SIZE,
            encoding="rgb8",
            step=SIZE * 3,
            data=frame.tobytes(),
        )
        out.append((image.SerializeToString(), _joint_states_message(t_of(i), action).SerializeToString()))
    return out


def _joint_states_message(t_ns: int, action: np.ndarray) -> m.JointStates:
    return m.JointStates(timestamp=m.timestamp(t_ns),
                         joints=[m.JointState(name=n, position=float(v)) for n, v in zip(topics.JOINT_NAMES, action)])


def write_bare(path: Path, payload: list[tuple[bytes, bytes]]) -> float:
    start = time.perf_counter()
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD, chunk_size=CHUNK_SIZE)
        w.start(profile="vptwin", library="bench")
        image_schema = w.register_schema(
            name=topics.CAMERA.schema_name, encoding=SchemaEncoding.Protobuf, data=m.file_descriptor_set(m.RawImage)
        )
        action_schema = w.register_schema(
            name=topics.ACTION.schema_name, encoding=SchemaEncoding.Protobuf, data=m.file_descriptor_set(m.JointStates)
        )
        camera = w.register_channel(topics.CAMERA.name, MessageEncoding.Protobuf, image_schema)
        action = w.register_channel(topics.ACTION.name, MessageEncoding.Protobuf, action_schema)
        for i, (image_bytes, action_bytes) in enumerate(payload):
            t = t_of(i)
            w.add_message(camera, log_time=t, data=image_bytes, publish_time=t, sequence=i)
            w.add_message(action, log_time=t, data=action_bytes, publish_time=t, sequence=i)
        w.finish()
        f.flush()
        os.fsync(f.fileno())
    return time.perf_counter() - start


def write_bare_serialising(path: Path, frames: np.ndarray, actions: np.ndarray) -> float:
    start = time.perf_counter()
    payload = serialised_payload(frames, actions)
    return time.perf_counter() - start + write_bare(path, payload)


def read_ours(path: Path) -> float:
    start = time.perf_counter()
    with open_log(path) as log:
        _, frames = log.frames()
    assert frames.shape[1:] == (SIZE, SIZE, 3)
    return time.perf_counter() - start


def read_bare(path: Path, decode: bool) -> float:
    start = time.perf_counter()
    with open(path, "rb") as f:
        kept = []
        for _, _, message in make_reader(f).iter_messages(topics=[topics.CAMERA.name]):
            if decode:
                image = m.RawImage.FromString(message.data)
                kept.append(np.frombuffer(image.data, np.uint8).reshape(image.height, image.width, 3))
            else:
                kept.append(message.data)
        if decode:
            np.stack(kept)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=600)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--profile", action="store_true",
                        help="print where EpisodeWriter and open_log().frames() spend their time")
    args = parser.parse_args()

    frames = camera_frames(args.frames)
    actions = np.random.default_rng(1).normal(size=(args.frames, topics.ACTION_DIM))
    payload = serialised_payload(frames, actions)
    payload_mb = sum(len(a) + len(b) for a, b in payload) / 1e6
    frame_mb = frames.nbytes / 1e6

    with tempfile.TemporaryDirectory() as tmp:
        ours_path, bare_path = Path(tmp) / "ours.mcap", Path(tmp) / "bare.mcap"
        write_ours(ours_path, frames[:20], actions[:20])  # warm-up: imports, descriptor pools
        ours, bare, bare_pb = [], [], []
        for _ in range(args.runs):  # interleaved so machine noise hits all alike
            bare.append(write_bare(bare_path, payload))
            bare_pb.append(write_bare_serialising(bare_path, frames, actions))
            ours.append(write_ours(ours_path, frames, actions))
        reads = {"open_log().frames()": [], "bare iter_messages + decode": [], "bare iter_messages (bytes)": []}
        readers = {
            "open_log().frames()": lambda: read_ours(ours_path),
            "bare iter_messages + decode": lambda: read_bare(ours_path, decode=True),
            "bare iter_messages (bytes)": lambda: read_bare(ours_path, decode=False),
        }
        names = list(readers)
        for name in names:  # warm-up: the first 30 MB array stack of the process pays for its memory pages
            readers[name]()
        for run in range(args.runs):  # rotate the order so no reader always goes first
            for name in names[run % 3 :] + names[: run % 3]:
                reads[name].append(readers[name]())
        sizes = ours_path.stat().st_size / 1e6, bare_path.stat().st_size / 1e6

        print(
            f"{args.frames} frames {SIZE}x{SIZE} rgb8 + 14-D actions, payload {payload_mb:.1f} MB, "
            f"zstd {CHUNK_SIZE // 1024} KiB chunks, median of {args.runs}"
        )
        print(f"file size: EpisodeWriter {sizes[0]:.2f} MB, bare Writer {sizes[1]:.2f} MB")
        t_ours, t_bare, t_pb = statistics.median(ours), statistics.median(bare), statistics.median(bare_pb)
        print(f"write  EpisodeWriter                  {payload_mb / t_ours:7.1f} MB/s  "
              f"({args.frames / t_ours:6.0f} frames/s)")
        print(f"write  bare Writer + protobuf encode  {payload_mb / t_pb:7.1f} MB/s  "
              f"({args.frames / t_pb:6.0f} frames/s)")
        print(f"write  bare Writer, bytes given       {payload_mb / t_bare:7.1f} MB/s  "
              f"({args.frames / t_bare:6.0f} frames/s)")
        print(f"write  ratio ours / (bare + encode)   {t_pb / t_ours:7.3f}   (target >= 1.0)")
        print(f"write  ratio ours / (bare, bytes)     {t_bare / t_ours:7.3f}")
        base = statistics.median(reads["bare iter_messages + decode"])
        for name, times in reads.items():
            t = statistics.median(times)
            print(f"read   {name:28s} {frame_mb / t:7.1f} MB/s of frames  (x{base / t:.3f} vs bare + decode)"
                  + ("   (target >= 0.95)" if name == "open_log().frames()" else ""))

        if args.profile:
            for what, run in (("EpisodeWriter", lambda: write_ours(ours_path, frames, actions)),
                              ("open_log().frames()", lambda: read_ours(ours_path))):
                profiler = cProfile.Profile()
                profiler.enable()
                run()
                profiler.disable()
                text = io.StringIO()
                pstats.Stats(profiler, stream=text).sort_stats("tottime").print_stats(12)
                print(f"\nprofile of {what}:\n{text.getvalue()}")


if __name__ == "__main__":
    main()
