"""`vptwin bench`: the paper's video-prediction protocol as one resumable pipeline (vptwin_rt/bench/)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from vptwin_rt.bench.plan import SCALE_NAMES
from vptwin_rt.cli import verb

# Two single-thread models at a time train 1.5-1.8x the stage-2 steps per second of one on two threads here, and
# the demo took 32.0 instead of 41.3 minutes (docs/bench.md).
DEFAULT_JOBS = min(2, os.cpu_count() or 1)


def add_jobs_args(p) -> None:
    """--jobs and --threads, shared with `vptwin demo`."""
    p.add_argument("--jobs", type=int, default=DEFAULT_JOBS, metavar="N",
                   help="run the training steps N at a time, each in its own process (its output in "
                        f"OUT/.bench/logs/), with the cores shared among them (default {DEFAULT_JOBS}: two, or "
                        "one on a one-core machine)")
    p.add_argument("--threads", type=int,
                   help="torch CPU threads of each training step (default: the cores divided by --jobs)")


def _args(p) -> None:
    p.add_argument("--scale", default="micro", choices=SCALE_NAMES,
                   help="micro: CI, one family, minutes; small: a 2-core machine, hours; paper: the published "
                        "sizes, for a GPU (default micro)")
    p.add_argument("--families", help="comma list of task families (default: the scale's)")
    p.add_argument("--out", type=Path, default=Path("bench_out"), help="output folder (default bench_out/)")
    add_jobs_args(p)
    p.add_argument("--planner-trials", type=int, default=0, metavar="N",
                   help="also run N critic-mode planning trials per planner (VPTwin with the failure-aware model, "
                        "sim-only) and N open-loop policy trials on each planning family of the scale "
                        "(tab:real_critic; default 0: none)")
    p.add_argument("--dry-run", action="store_true",
                   help="print every step's command, then check the scale's predictor config with one training "
                        "step per stage on synthetic data; records nothing")


@verb("bench", help="Run the paper's video-prediction protocol as one resumable pipeline: record, rollouts, "
      "failures, train, replay, ablations, eval, report", args=_args)
def bench(args) -> int:
    from vptwin_rt.bench import run_bench

    families = tuple(f.strip() for f in args.families.split(",") if f.strip()) if args.families else None
    return run_bench(args.scale, args.out, families=families, dry_run=args.dry_run, stream=sys.stdout,
                     threads=args.threads, jobs=args.jobs, planner_trials=args.planner_trials)
