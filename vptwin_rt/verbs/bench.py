"""`vptwin bench`: the paper's video-prediction protocol as one resumable pipeline (vptwin_rt/bench/)."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

from vptwin_rt.cli import command, verb
from vptwin_rt.config.bench import BenchConfig, ShardConfig


@verb("bench", help="Run the paper's video-prediction protocol as one resumable pipeline: record, rollouts, "
      "failures, train, replay, ablations, eval, report", config=BenchConfig)
def bench(c: BenchConfig) -> int:
    from vptwin_rt.bench import run_bench  # lazy: torch

    return run_bench(c.scale, c.out, families=c.family_list, dry_run=c.dry_run, stream=sys.stdout,
                     threads=c.run.threads, jobs=c.run.jobs, planner_trials=c.planner_trials,
                     command_line=what_was_asked(c), device=c.run.device)


def what_was_asked(c) -> str:
    """The command of a bench or demo config without how it runs (--jobs, --threads, --device): a cached re-run
    with other jobs asks for the same results, so its shard is not packed again."""
    return " ".join(["vptwin", *command(replace(c, run=type(c.run)()))])


@verb("shard", help="Pack a bench run's results into a shard to commit: its metric tables, steps, recording "
      "hashes and code version (`vptwin report --shards` assembles shards)", config=ShardConfig)
def shard(c: ShardConfig) -> int:
    from vptwin_rt.bench.shard import pack  # lazy: torch (through the protocol), duckdb

    bench = Path(c.bench)
    out = Path(c.out) if c.out else bench / "shard"
    facts = pack(bench, out)
    print(f"shard {out}: {', '.join(facts['families'])}; code {facts['code_version']}; "
          + ", ".join(f"{n} {t}" for t, n in facts["tables"].items()) + f"; {len(facts['recordings'])} recordings")
    return 0
