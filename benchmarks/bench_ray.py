"""The rollout bank of N recorded episodes on a local Ray against the local spawn pool, same run (printed).

Both paths get the same CPUs (--workers) and must write the same bytes (checked). Ray's start-up is timed
apart from the jobs: on a cluster it is paid once per job, not once per episode.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_ray.py [--episodes 10] [--seeds 4] [--size 64] [--workers 2]
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from vptwin_rt.twin.bank import bank_path, build_banks  # noqa: E402
from vptwin_rt.twin.demo_logs import record_demo  # noqa: E402
from vptwin_rt.world.families import FAMILIES  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    import ray

    with tempfile.TemporaryDirectory() as tmp:
        local, on_ray = Path(tmp, "local"), Path(tmp, "ray")
        local.mkdir()
        placements = FAMILIES["grasp_cup"].placements
        logs = [record_demo(local / f"ep{i}.mcap", "grasp_cup", placements[i % len(placements)], seed=i,
                            size=args.size) for i in range(args.episodes)]
        shutil.copytree(local, on_ray)
        start = time.perf_counter()
        build_banks(logs, "measured-catalog", seeds=args.seeds, workers=args.workers, progress=False)
        local_s = time.perf_counter() - start
        start = time.perf_counter()
        os.environ.setdefault("RAY_worker_niceness", "0")  # as `--ray` does: the pool's processes are not reniced
        ray.init(num_cpus=args.workers, include_dashboard=False, log_to_driver=False, configure_logging=False)
        init_s = time.perf_counter() - start
        start = time.perf_counter()
        build_banks([on_ray / p.name for p in logs], "measured-catalog", seeds=args.seeds, workers=args.workers,
                    progress=False, ray="local")
        ray_s = time.perf_counter() - start
        ray.shutdown()
        same = all(bank_path(p, "measured-catalog").read_bytes()
                   == bank_path(on_ray / p.name, "measured-catalog").read_bytes() for p in logs)
    jobs = args.episodes * args.seeds
    print(f"rollout bank, {args.episodes} episodes x {args.seeds} seeds at {args.size} px, {args.workers} workers:")
    print(f"  local spawn pool  {local_s:7.1f} s  ({jobs / local_s:5.2f} seeds/s)")
    print(f"  local Ray         {ray_s:7.1f} s  ({jobs / ray_s:5.2f} seeds/s; ray.init {init_s:.1f} s apart)")
    print(f"  ratio Ray/pool    {ray_s / local_s:7.2f}x   same bytes: {same}")


if __name__ == "__main__":
    main()
