"""`vptwin bench`: the paper's video-prediction protocol as one resumable pipeline (vptwin_rt/bench/)."""

from __future__ import annotations

import sys

from vptwin_rt.cli import verb
from vptwin_rt.config.bench import BenchConfig


@verb("bench", help="Run the paper's video-prediction protocol as one resumable pipeline: record, rollouts, "
      "failures, train, replay, ablations, eval, report", config=BenchConfig)
def bench(c: BenchConfig) -> int:
    from vptwin_rt.bench import run_bench

    return run_bench(c.scale, c.out, families=c.family_list, dry_run=c.dry_run, stream=sys.stdout,
                     threads=c.run.threads, jobs=c.run.jobs, planner_trials=c.planner_trials)
