"""Replay and eval throughput on synthetic logs (printed, never asserted).

    .venv/bin/python benchmarks/bench_replay.py [--episodes 4] [--frames 60] [--size 128]

Replay frames/s for copy-last and sim-seed0 (read source + rollouts, predict, write the prediction log), against
the baseline of only reading the same episode logs in the same run; eval frames/s for the pixel metrics
(MSE/PSNR/SSIM/UIQI, no network weights) into DuckDB.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from evaluator.eval import EvalConfig, evaluate  # noqa: E402
from evaluator.metrics import WeightsConfig  # noqa: E402
from replay import open_log  # noqa: E402
from replay.runner import ReplayConfig, replay_logs  # noqa: E402
from tests.conftest import write_episode  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--size", type=int, default=128)
    args = parser.parse_args()
    torch.set_num_threads(2)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        os.environ["TORCH_HOME"] = str(root / "torch_home")  # no weights: pixel metrics only
        eps = [write_episode(root / f"ep{i}.mcap", n=args.frames, size=args.size, seeds=10, episode_id=f"ep{i}")
               for i in range(args.episodes)]
        predicted = args.episodes * (args.frames - 1)
        start = time.perf_counter()
        for ep in eps:
            with open_log(ep) as log:
                log.frames()
                log.actions()
                for k in log.seed_ids():
                    log.seed_frames(k)
        read_s = time.perf_counter() - start
        print(f"{args.episodes} episodes x {args.frames} frames at {args.size}x{args.size}, 10 seeds")
        print(f"read only (baseline): {args.episodes * args.frames / read_s:8.1f} frames/s")
        for spec in ("copy-last", "sim-seed0"):
            start = time.perf_counter()
            replay_logs(ReplayConfig(logs=tuple(eps), predictor=spec, name=spec, out=root / "pred"), progress=False)
            seconds = time.perf_counter() - start
            ratio = read_s / seconds
            print(f"replay {spec:10s}: {predicted / seconds:8.1f} frames/s  ({ratio:.2f}x the read-only rate)")
        start = time.perf_counter()
        evaluate([root / "pred"], EvalConfig(db=root / "m.duckdb", weights=WeightsConfig(), skip_unavailable=True,
                                             size=args.size, progress=False))
        seconds = time.perf_counter() - start
        print(f"eval pixel metrics : {2 * predicted / seconds:8.1f} frames/s  (2 streams x {predicted} frames)")
        start = time.perf_counter()
        evaluate([root / "pred"], EvalConfig(db=root / "m.duckdb", weights=WeightsConfig(), skip_unavailable=True,
                                             size=args.size, progress=False))
        print(f"eval re-run (unchanged, skipped): {time.perf_counter() - start:.2f} s")


if __name__ == "__main__":
    main()
