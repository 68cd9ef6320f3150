"""Does `vptwin bench --jobs 2` pay on this machine? Stage-2 training throughput, printed, not asserted.

Trains the same stage-2 models (tiny config, synthetic episodes, own-history batches as the bench's) two
ways, measured in the same run: one after the other on `--cores` threads each (the bench without --jobs), and
`--cores` at a time in separate processes on one thread each (`--jobs`), then prints the wall times and the
ratio. Run it with the machine otherwise idle.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_jobs.py [--steps 60] [--size 64] [--cores 2]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import shutil
import tempfile
import time
from pathlib import Path


def _train(stage1_dir: str, size: int, out: str, steps: int, threads: int, seed: int) -> float:
    import torch

    from vptwin_rt.predictor.synthetic import synthetic_episodes
    from vptwin_rt.predictor.training import train_stage2

    torch.set_num_threads(threads)
    episodes = synthetic_episodes(4, frames=30, size=size, seeds=10)
    result = train_stage2(episodes, out, steps=steps, seed=seed, stage1_from=stage1_dir, progress=False)
    return result.seconds


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=60, help="stage-2 steps per model (default 60)")
    parser.add_argument("--size", type=int, default=64, help="frame size in px (the small bench's: 64)")
    parser.add_argument("--cores", type=int, default=os.cpu_count() or 1, help="models per round (default: cores)")
    args = parser.parse_args()

    from vptwin_rt.predictor.config import make_config
    from vptwin_rt.predictor.synthetic import synthetic_episodes
    from vptwin_rt.predictor.training import train_stage1

    ctx = mp.get_context("spawn")
    with tempfile.TemporaryDirectory() as tmp:
        stage1 = Path(tmp, "stage1")
        config = make_config("tiny", image_size=args.size, checkpoint_every=10**9)
        train_stage1(synthetic_episodes(2, frames=12, size=args.size, seeds=10), stage1, config, "grasp_cup",
                     steps=1, progress=False)
        n = args.cores

        def out(tag: str, i: int) -> str:
            path = Path(tmp, f"{tag}{i}")
            shutil.rmtree(path, ignore_errors=True)
            return str(path)

        with ctx.Pool(1) as pool:  # warm-up: imports and first-step allocations out of the timings
            pool.apply(_train, (str(stage1), args.size, out("warm", 0), 3, n, 0))
        started = time.perf_counter()
        with ctx.Pool(1) as pool:
            for i in range(n):
                pool.apply(_train, (str(stage1), args.size, out("seq", i), args.steps, n, i))
        sequential = time.perf_counter() - started
        started = time.perf_counter()
        with ctx.Pool(n) as pool:
            pool.starmap(_train, [(str(stage1), args.size, out("par", i), args.steps, 1, i) for i in range(n)])
        concurrent = time.perf_counter() - started

    print(f"{n} stage-2 models x {args.steps} steps, tiny config at {args.size} px, synthetic episodes")
    print(f"  one after the other, {n} threads each (no --jobs):  {sequential:7.1f} s")
    print(f"  {n} at a time, 1 thread each (--jobs {n}):            {concurrent:7.1f} s")
    print(f"  --jobs {n} / no --jobs: {concurrent / sequential:.2f}x the wall time "
          f"({sequential / concurrent:.2f}x the throughput)")


if __name__ == "__main__":
    main()
